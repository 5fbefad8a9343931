"""The world model: encoder, a dynamics core, decoder, reward and continue heads, and its loss.

    encoder      e_t = enc(x_t)                         frames (conv) or vectors (MLP on symlog)
    dynamics     (h_t, z_t) from (h_{t-1}, z_{t-1}, a_{t-1}, e_t)    the RSSM, or a transformer
    decoder      x_hat_t = dec(h_t, z_t)                reconstruct what was seen
    reward       r_hat_t ~ twohot(rew(h_t, z_t))        over symlog values
    continue     c_hat_t ~ Bernoulli(cont(h_t, z_t))    0 after a terminal step

The dynamics core is chosen by ``WorldModelConfig.dynamics``: ``"gru"`` (the RSSM, the default)
or ``"transformer"`` (``transformer/core.py``, notebook 04). Anything with the RSSM's ``observe`` /
``img_step`` / ``imagine`` / ``initial`` and states with ``features()`` and ``logits`` fits, and
can also be passed in as ``dynamics``.

The loss [DV3 Eq. 4-5], each term averaged over the batch and the sequence:

    L = beta_pred L_pred + beta_dyn L_dyn + beta_rep L_rep
    L_pred = image NLL (squared error summed over pixels) + reward two-hot CE + continue BCE
    L_dyn  = max(1, KL[sg(q) || p]),   L_rep = max(1, KL[q || sg(p)])

References:
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1.
    [Pacman] Worajitwannakul, Prajapati, Worajitwannakul and Hossain, "RL Project Group 5:
             Pacman", University of Bath: the decoder ablation.
    [DwT] Zeng et al., "Dreaming with Transformers", AAAI 2022 workshop.

Introduced in: notebooks/02_rssm.ipynb
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from minidreamer.blocks.categorical import kl_balance
from minidreamer.blocks.distributions import symexp, symlog, twohot_bins, twohot_loss, twohot_mean
from minidreamer.blocks.nn import MLP, ConvDecoder, ConvEncoder
from minidreamer.dreamer.rssm import RSSM, RSSMConfig
from minidreamer.transformer.core import TransformerConfig, TransformerDynamics

DYNAMICS = ("gru", "transformer")


@dataclasses.dataclass(frozen=True)
class WorldModelConfig:
    """Sizes, loss scales and optimiser of the world model ([DV3] Table of hyperparameters).

    The defaults are the default agent's (the one ``train`` trains); the sizes are [DV3]'s S and
    the presets shrink them. Where it departs from [DV3] the line says so; the measurements
    behind each departure are in ``docs/studies/default_agent.md``.

    Introduced in: notebooks/02_rssm.ipynb
    """

    cnn_depth: int = 32  # channels of the first conv layer; [DV3] 32 for size S
    conv_norm: bool = True  # a channel LayerNorm after each conv layer; [DV3] yes (see WorldModel)
    mlp_units: int = 512  # width of the heads (and of the vector encoder); [DV3] 512 (S)
    mlp_layers: int = 2  # hidden layers per head; [DV3] 2 for size S
    num_bins: int = 255  # N, two-hot bins of the reward head; [DV3] 255
    beta_pred: float = 1.0  # [DV3] 1
    beta_dyn: float = 0.5  # [DV3] 0.5
    beta_rep: float = 0.1  # [DV3] 0.1
    free_nats: float = 1.0  # free bits, clipped after summing over the S variables; [DV3] 1
    decoder: bool = True  # False: pixels stop shaping the latent (the [Pacman] ablation), see below
    lr: float = 3e-3  # Adam; [DV3] 1e-4: the decoder draws Catch's ball ~3x sooner at 3e-3
    grad_clip: float = 1000.0  # global norm; [DV3] 1000
    pixel_offset: float = 0.0  # pixels x / 255 - offset; [DV3] 0.5 (see WorldModel)
    decoder_zero_init: bool = True  # the image decoder starts flat; [DV3] no (see WorldModel)
    vector_scale: bool = True  # vectors' error per coordinate variance; [DV3] no (see below)
    dynamics: str = "gru"  # the core: "gru" (RSSM, [DV3]) or "transformer" ([DwT], notebook 04)
    prior_heads: float = 1.0  # reward/continue also from the prior; [DV3] 0 (world_model_loss)

    def __post_init__(self):
        if self.dynamics not in DYNAMICS:
            raise ValueError(f"WorldModelConfig.dynamics must be one of 'gru', 'transformer'; "
                             f"got {self.dynamics!r}")
        if not 2 <= self.num_bins <= 4096:
            raise ValueError(f"WorldModelConfig.num_bins must be in 2..4096, got {self.num_bins}")
        if not 0.0 <= self.pixel_offset <= 1.0:
            raise ValueError(f"WorldModelConfig.pixel_offset must be in [0, 1] (pixels are "
                             f"x / 255 - offset), got {self.pixel_offset}")
        if not 0.0 <= self.prior_heads <= 10.0:
            raise ValueError(f"WorldModelConfig.prior_heads must be in [0, 10] (0: [DV3], the "
                             f"heads learn from the posterior only), got {self.prior_heads}")


class WorldModel(nn.Module):
    """Encoder + dynamics + decoder + reward and continue heads for one observation space.

    ``obs_shape`` is ``(C, H, W)`` for images (uint8) or ``(n,)`` for vectors (float).

    Introduced in: notebooks/02_rssm.ipynb
    """

    def __init__(self, config: WorldModelConfig, obs_shape: tuple[int, ...], action_size: int,
                 rssm: RSSMConfig = RSSMConfig(), dynamics: nn.Module | None = None,
                 transformer: TransformerConfig = TransformerConfig()):
        super().__init__()
        self.config, self.obs_shape, self.action_size = config, tuple(obs_shape), action_size
        c = config
        self.image = len(self.obs_shape) == 3
        if self.image:
            channels, size, _ = self.obs_shape
            # conv_norm: [DV3] normalises every conv layer over its channels. On GoalGrid (a grey
            # floor, two small coloured squares) the small preset's model with the norm drew
            # neither square at any seed; without it, it drew them in part
            # (docs/studies/wider_suite.md). The default keeps [DV3]'s until the whole suite says.
            self.encoder = ConvEncoder(channels, size, c.cnn_depth, c.conv_norm)
        else:
            self.encoder = MLP(self.obs_shape[0], None, c.mlp_units, c.mlp_layers)
        if dynamics is None and c.dynamics == "transformer":
            dynamics = TransformerDynamics(transformer, self.encoder.out_size, action_size)
        self.dynamics = dynamics or RSSM(rssm, self.encoder.out_size, action_size)
        feat = self.dynamics.config.feature_size
        if self.image:
            self.decoder = ConvDecoder(feat, channels, size, c.cnn_depth, c.conv_norm)
            # NOTE(vs paper): [DV3] centres pixels at 0 (offset 0.5) and draws the decoder at
            # random. On mostly black frames that left an autoencoder at the mean image for
            # hundreds of updates; black at 0 and a flat first image drew Catch's ball ~3x
            # sooner (docs/studies/default_agent.md).
            if c.decoder_zero_init:
                nn.init.zeros_(self.decoder.net[-1].weight)
        else:
            self.decoder = MLP(feat, self.obs_shape[0], c.mlp_units, c.mlp_layers)
        self.reward_head = MLP(feat, c.num_bins, c.mlp_units, c.mlp_layers)
        self.cont_head = MLP(feat, 1, c.mlp_units, c.mlp_layers)
        # [DV3] zero-initialised output layers: the first predictions are 0 reward, p(cont)=0.5.
        nn.init.zeros_(self.reward_head.net[-1].weight)
        nn.init.zeros_(self.reward_head.net[-1].bias)
        self.register_buffer("bins", twohot_bins(c.num_bins), persistent=False)

    def preprocess(self, obs: torch.Tensor) -> torch.Tensor:
        """uint8 frames to floats in [-0.5, 0.5] (``pixel_offset`` 0.5); vectors through symlog
        [DV3].

        Shapes: ``(B, T, *obs_shape)`` -> same.
        """
        if tuple(obs.shape[2:]) != self.obs_shape:
            raise ValueError(f"observations of shape {tuple(obs.shape)} do not match the "
                             f"encoder's (B, T, {self.obs_shape}); make the env with the size "
                             f"the world model was built for")
        if self.image:
            return obs.float() / 255.0 - self.config.pixel_offset
        return symlog(obs.float())

    def reward(self, features: torch.Tensor) -> torch.Tensor:
        """The predicted reward: the mean of the two-hot head, back in raw units."""
        return twohot_mean(self.reward_head(features), self.bins)

    def cont(self, features: torch.Tensor) -> torch.Tensor:
        """The predicted probability that the episode continues after this step."""
        return torch.sigmoid(self.cont_head(features).squeeze(-1).float())

    def decode(self, features: torch.Tensor) -> torch.Tensor:
        """Reconstructed observations in the encoder's input units."""
        return self.decoder(features)

    def check_action(self, action: torch.Tensor):
        if action.shape[-1] != self.action_size:
            raise ValueError(f"actions must have size {self.action_size} in the last dimension "
                             f"(one-hot for discrete actions), got shape {tuple(action.shape)}")


def world_model_loss(model: WorldModel, obs, action, reward, is_first, is_terminal,
                     observed=None):
    """The world-model loss of one replayed batch, its terms, and the posterior states.

    Shapes: obs ``(B, T, *obs_shape)``, action ``(B, T, A)``, reward / is_first / is_terminal
    ``(B, T)``; ``observed`` ``(B, T)`` bool, optional: False on blanked frames (the
    ``envs.Blackout`` flags), for the transformer's blackout strategies (the GRU ignores it).
    Returns ``(loss, terms, post)``: the scalar loss, each term as a scalar tensor
    (still in the graph, so a test can ask which parameters a term reaches), the posteriors.

    Introduced in: notebooks/02_rssm.ipynb
    """
    c = model.config
    model.check_action(action)
    x = model.preprocess(obs)
    embed = model.encoder(x)  # (B, T, *obs) -> (B, T, E)
    post, prior = model.dynamics.observe(embed, action, is_first, observed=observed)
    feat = post.features()  # (B, T, F)
    terms = {}
    # [DV3] L_image = -ln N(x; x_hat, 1) = 1/2 sum (x - x_hat)^2 + const, summed over pixels.
    # With decoder=False the decoder reads detached features: it still learns, as a probe that
    # shows what the latent holds, but no pixel gradient reaches the encoder or the dynamics.
    recon = model.decode(feat if c.decoder else feat.detach())
    seen = evidence_weights(model, observed, is_first)  # (B, T): 0 on blank frames, see below
    terms["loss_image"] = weighted_mean(reconstruction_error(model, recon, x), seen)
    # [DV3 Eq. 9] reward: cross-entropy of the two-hot of symlog(r) under the predicted bins
    # [DV3 Eq. 9] reward: two-hot cross-entropy of symlog(r); continue: Bernoulli, 1 - terminal
    terms["loss_reward"], terms["loss_cont"] = head_losses(model, feat, reward, is_terminal)
    if c.prior_heads > 0:  # the same heads on the prior's features: see prior_features
        reward_p, cont_p = head_losses(model, prior_features(prior), reward, is_terminal)
        terms["loss_reward"] = terms["loss_reward"] + c.prior_heads * reward_p
        terms["loss_cont"] = terms["loss_cont"] + c.prior_heads * cont_p
    # [DV3 Eq. 5] KL balancing with free bits
    loss_dyn, loss_rep = kl_balance(post.logits, prior.logits, c.free_nats)
    terms["loss_dyn"], terms["loss_rep"] = weighted_mean(loss_dyn, seen), weighted_mean(loss_rep,
                                                                                       seen)
    loss_pred = terms["loss_image"] + terms["loss_reward"] + terms["loss_cont"]
    loss = c.beta_pred * loss_pred + c.beta_dyn * terms["loss_dyn"] + c.beta_rep * terms["loss_rep"]
    return loss, {**terms, "loss": loss}, post


def head_losses(model: WorldModel, feat: torch.Tensor, reward: torch.Tensor,
                is_terminal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The reward head's two-hot loss and the continue head's Bernoulli loss, batch means.

    Shapes: feat ``(B, T, F)``, reward and is_terminal ``(B, T)`` -> two scalars.

    Introduced in: notebooks/02_rssm.ipynb
    """
    loss_reward = twohot_loss(model.reward_head(feat), symlog(reward), model.bins).mean()
    cont_logit = model.cont_head(feat).squeeze(-1).float()  # (B, T)
    loss_cont = F.binary_cross_entropy_with_logits(cont_logit, 1.0 - is_terminal.float())
    return loss_reward, loss_cont


def prior_features(prior) -> torch.Tensor:
    """The features the dream feeds the heads, ``(h_t, z_hat_t ~ p)``, with z_hat detached.

    NOTE(vs paper): [DV3] trains the heads on the posterior's features only, so nothing but the
    prior's KL asks h for what the next frame will show, and a reward the frame reveals needs no
    memory in h. ``prior_heads`` adds the head losses on these features, as the transformer
    world models (STORM, IRIS) train heads that read the history alone; z_hat is detached, so the
    prior still learns from the KL terms only (docs/studies/default_agent.md).

    Shapes: a prior state of ``(B, T, ...)`` -> ``(B, T, F)``.

    Introduced in: notebooks/04_transformer.ipynb
    """
    return torch.cat([prior.deter, prior.stoch.detach().flatten(-2)], -1)  # (B, T, D + S*V)


def reconstruction_error(model: WorldModel, recon: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """[DV3] -ln N(x; x_hat, 1) + const = 1/2 sum (x - x_hat)^2 over pixels or coordinates.

    With ``vector_scale`` (vectors only) each coordinate's squared error is divided by the
    variance of that coordinate in the batch, at least 0.01 (a standard deviation of 0.1 symlog
    units): a Gaussian whose spread is the data's, not 1. NOTE(vs paper): [DV3] uses the unit
    Gaussian, under which a coordinate of small spread (CartPole's pole angle) costs almost
    nothing to get wrong (docs/studies/default_agent.md).

    Shapes: ``(B, T, *obs_shape)`` twice -> ``(B, T)``.

    Introduced in: notebooks/02_rssm.ipynb
    """
    dims = tuple(range(2, x.dim()))
    error = (recon - x).pow(2)
    if model.config.vector_scale and not model.image:
        error = error / x.detach().flatten(0, 1).var(0, correction=0).clamp(min=0.01)  # (n,)
    return 0.5 * error.sum(dims)


def evidence_weights(model: WorldModel, observed, is_first: torch.Tensor) -> torch.Tensor | None:
    """Which frames count as evidence about the world: None (all do), or ``(B, T)`` 0/1 weights.

    NOTE: our choice, not [DwT]'s (whose set-up is "raw": a blank frame is a frame like any other,
    so the decoder learns to draw blanks and the prior to predict them). With the transformer's
    "prior" and "mask" strategies a frame flagged blank is *no* evidence: its image and KL terms
    are left out, so nothing trains the model to expect blanks, and what the model imagines
    during a blackout stays the world behind it (notebook 04 draws it). Reward and continue are
    real even in a blackout and keep every step.

    Introduced in: notebooks/04_transformer.ipynb
    """
    if observed is None or getattr(model.dynamics.config, "blackout", "raw") == "raw":
        return None
    return (observed.bool() | is_first.bool()).float()  # the reset frame is always observed


def weighted_mean(values: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``values`` over the entries with weight 1 (all, if ``weights`` is None).

    Introduced in: notebooks/04_transformer.ipynb
    """
    if weights is None:
        return values.mean()
    return (values * weights).sum() / weights.sum().clamp(min=1.0)


def to_observation(model: WorldModel, x: torch.Tensor) -> torch.Tensor:
    """Undo ``preprocess``: decoded frames back to uint8 pixels, vectors back through symexp.

    Introduced in: notebooks/02_rssm.ipynb
    """
    if model.image:
        return ((x + model.config.pixel_offset) * 255).round().clamp(0, 255).to(torch.uint8)
    return symexp(x)


def batch_to_torch(batch: dict[str, np.ndarray], device="cpu") -> dict[str, torch.Tensor]:
    """The replay's numpy batch as tensors (frames stay uint8 until the model preprocesses them).

    An ``observed`` entry (the blackout flags, notebook 04) comes along when the batch has one.

    Introduced in: notebooks/02_rssm.ipynb
    """
    keys = ("obs", "action", "reward", "is_first", "is_terminal")
    keys += ("observed",) if "observed" in batch else ()
    return {k: torch.as_tensor(batch[k], device=device) for k in keys}
