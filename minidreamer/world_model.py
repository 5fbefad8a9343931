"""The world model: encoder, a dynamics core, decoder, reward and continue heads, and its loss.

    encoder      e_t = enc(x_t)                         frames (conv) or vectors (MLP on symlog)
    dynamics     (h_t, z_t) from (h_{t-1}, z_{t-1}, a_{t-1}, e_t)    the RSSM, or a transformer
    decoder      x_hat_t = dec(h_t, z_t)                reconstruct what was seen
    reward       r_hat_t ~ twohot(rew(h_t, z_t))        over symlog values
    continue     c_hat_t ~ Bernoulli(cont(h_t, z_t))    0 after a terminal step

The dynamics core is chosen by ``WorldModelConfig.dynamics``: ``"gru"`` (the RSSM, the default)
or ``"transformer"`` (``transformer.py``, notebook 04). Anything with the RSSM's ``observe`` /
``img_step`` / ``imagine`` / ``initial`` and states with ``features()`` and ``logits`` fits, and
can also be passed in as ``dynamics``.

The loss [DV3 Eq. 4-5], each term averaged over the batch and the sequence:

    L = beta_pred L_pred + beta_dyn L_dyn + beta_rep L_rep
    L_pred = image NLL (squared error summed over pixels) + reward two-hot CE + continue BCE
    L_dyn  = max(1, KL[sg(q) || p]),   L_rep = max(1, KL[q || sg(p)])

References:
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1.
    [Pacman] the student report in shared/papers (003): the decoder ablation.
    [DwT] Zeng et al., "Dreaming with Transformers", AAAI 2022 workshop (shared/papers 000).

Introduced in: notebooks/02_rssm.ipynb
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F
from torch import nn

from minidreamer.distributions import (kl_balance, symexp, symlog, twohot_bins, twohot_loss,
                                       twohot_mean)
from minidreamer.nn import MLP, ConvDecoder, ConvEncoder
from minidreamer.rssm import RSSM, RSSMConfig
from minidreamer.transformer import TransformerConfig, TransformerDynamics

DYNAMICS = ("gru", "transformer")


@dataclasses.dataclass(frozen=True)
class WorldModelConfig:
    """Sizes, loss scales and optimiser of the world model ([DV3] Table of hyperparameters).

    Introduced in: notebooks/02_rssm.ipynb
    """

    cnn_depth: int = 32  # channels of the first conv layer; [DV3] 32 for size S
    mlp_units: int = 512  # width of the heads (and of the vector encoder); [DV3] 512 (S)
    mlp_layers: int = 2  # hidden layers per head; [DV3] 2 for size S
    num_bins: int = 255  # N, two-hot bins of the reward head; [DV3] 255
    beta_pred: float = 1.0  # [DV3] 1
    beta_dyn: float = 0.5  # [DV3] 0.5
    beta_rep: float = 0.1  # [DV3] 0.1
    free_nats: float = 1.0  # free bits, clipped after summing over the S variables; [DV3] 1
    decoder: bool = True  # False: pixels stop shaping the latent (the [Pacman] ablation), see below
    lr: float = 1e-4  # Adam; [DV3] 1e-4 (the calibration on Catch found 1e-3 twice as fast)
    grad_clip: float = 1000.0  # global norm; [DV3] 1000
    # Pixels x / 255 - pixel_offset; [DV3] 0.5. Notebook 03's Catch agent uses 0 and starts the
    # image decoder's last layer at zero weights (its first image is flat): see ``WorldModel``.
    pixel_offset: float = 0.5
    decoder_zero_init: bool = False
    # Vectors: each coordinate's squared error divided by its variance in the batch (see
    # ``reconstruction_error``); [DV3] False, the plain symlog squared error. The default agent
    # sets it.
    vector_scale: bool = False
    # Terminal steps' continue loss times this (1 = [DV3]); see ``world_model_loss``.
    terminal_weight: float = 1.0
    dynamics: str = "gru"  # the core: "gru" (RSSM, [DV3]) or "transformer" ([DwT], notebook 04)
    # The reward and continue losses again on the prior's features (h_t, z_hat_t ~ p), times
    # this; 0 = [DV3] (posterior features only); the default agent sets 1 (presets.small says
    # why). See ``world_model_loss``.
    prior_heads: float = 0.0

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
        if self.terminal_weight < 1.0:
            raise ValueError(f"WorldModelConfig.terminal_weight must be >= 1 (1 weighs terminal "
                             f"steps like the others), got {self.terminal_weight}")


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
            self.encoder = ConvEncoder(channels, size, c.cnn_depth)
        else:
            self.encoder = MLP(self.obs_shape[0], None, c.mlp_units, c.mlp_layers)
        if dynamics is None and c.dynamics == "transformer":
            dynamics = TransformerDynamics(transformer, self.encoder.out_size, action_size)
        self.dynamics = dynamics or RSSM(rssm, self.encoder.out_size, action_size)
        feat = self.dynamics.config.feature_size
        if self.image:
            self.decoder = ConvDecoder(feat, channels, size, c.cnn_depth)
            # NOTE: a departure from [DV3] when set (notebook 03's Catch agent sets both). On
            # frames that are mostly black, centring at -0.5 gave every pixel a large input; a
            # plain conv autoencoder of this library on random Catch frames then sat at the mean
            # image for hundreds of Adam steps (lr 3e-3), its features nearly equal for every
            # frame and its encoder's gradient near zero. With black at 0 and a decoder that
            # starts flat, the same autoencoder drew ball and paddle within 25-75 steps (3
            # seeds), and the world model within 225 / 275 updates (2 seeds) instead of 625 / 700.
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
    terms["loss_reward"] = twohot_loss(model.reward_head(feat), symlog(reward), model.bins).mean()
    # continue: Bernoulli with target 1 - is_terminal. NOTE: with terminal_weight w > 1 a
    # departure from [DV3], after [WM]'s code (doomrnn: the done loss weighted 1 + done * (10 - 1),
    # then the mean over all steps): terminal steps are rare (CartPole: about 1 in 200), and under
    # the plain mean the head learned the base rate, p(cont) 0.9-0.99 on its own replay's
    # terminal frames, so dreams never ended where the real episode does.
    terms["loss_cont"] = cont_loss(model, feat, is_terminal)
    if c.prior_heads > 0:
        # NOTE: a departure from [DV3], after the transformer world models (STORM, IRIS, TWM),
        # whose reward and termination heads read the history h alone. The dream feeds the heads
        # the prior's features, and under [DV3] nothing but the prior's KL asks h for what the
        # frame will show: a reward the frame reveals (a hidden ball's landing) needs no memory
        # in h. These terms make h predict it; z_hat is detached, so the prior itself still
        # learns from the KL terms alone.
        pfeat = torch.cat([prior.deter, prior.stoch.detach().flatten(-2)], -1)  # (B, T, F)
        terms["loss_reward"] = terms["loss_reward"] + c.prior_heads * twohot_loss(
            model.reward_head(pfeat), symlog(reward), model.bins).mean()
        terms["loss_cont"] = terms["loss_cont"] + c.prior_heads * cont_loss(model, pfeat,
                                                                            is_terminal)
    # [DV3 Eq. 5] KL balancing with free bits
    loss_dyn, loss_rep = kl_balance(post.logits, prior.logits, c.free_nats)
    terms["loss_dyn"], terms["loss_rep"] = weighted_mean(loss_dyn, seen), weighted_mean(loss_rep,
                                                                                       seen)
    loss_pred = terms["loss_image"] + terms["loss_reward"] + terms["loss_cont"]
    loss = c.beta_pred * loss_pred + c.beta_dyn * terms["loss_dyn"] + c.beta_rep * terms["loss_rep"]
    return loss, {**terms, "loss": loss}, post


def cont_loss(model: WorldModel, feat: torch.Tensor, is_terminal: torch.Tensor) -> torch.Tensor:
    """The continue head's Bernoulli loss, terminal steps weighted ``terminal_weight``.

    Shapes: feat ``(B, T, F)``, is_terminal ``(B, T)`` -> a scalar.

    Introduced in: notebooks/02_rssm.ipynb
    """
    cont_logit = model.cont_head(feat).squeeze(-1).float()
    terminal = is_terminal.float()
    return (F.binary_cross_entropy_with_logits(cont_logit, 1.0 - terminal, reduction="none")
            * (1.0 + (model.config.terminal_weight - 1.0) * terminal)).mean()


def reconstruction_error(model: WorldModel, recon: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """[DV3] -ln N(x; x_hat, 1) + const = 1/2 sum (x - x_hat)^2 over pixels or coordinates.

    With ``vector_scale`` (vectors only) each coordinate's squared error is divided by the
    variance of that coordinate in the batch, at least 0.01 (a standard deviation of 0.1 symlog
    units): a Gaussian whose spread is the data's, not 1. NOTE: a departure from [DV3], for
    CartPole's coordinates, whose spread (the pole's angle: 0.08) is far below 1. Under the unit
    Gaussian the decoder's error there cost almost nothing: after 20k env steps the angle was
    reconstructed to 0.044 (R^2 0.7), the continue head could not tell a falling pole from a
    balanced one (p(cont) 0.97-0.98 everywhere, so no dream looked further than ~40 steps), and
    the agent stayed at 139 of 500. The same agent on the coordinates times 10 reached 500 after
    10k env steps (seed 0).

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


@torch.no_grad()
def open_loop(model: WorldModel, obs, action, is_first, context: int, sample: bool = False):
    """Filter the first ``context`` frames, then imagine the rest with the real actions only.

    This is the test of a world model: after ``context`` steps it sees no more frames, only the
    actions, and must predict the frames from its prior alone. ``sample=False`` follows the
    prior's mode (the most likely future); ``True`` draws one.

    Shapes: obs ``(B, T, *obs_shape)``, action ``(B, T, A)``, is_first ``(B, T)`` ->
    ``(frames, prior_states)`` with frames ``(B, T - context, *obs_shape)`` in the encoder's units.

    Introduced in: notebooks/02_rssm.ipynb
    """
    if not 1 <= context < obs.shape[1]:
        raise ValueError(f"context must be in 1..{obs.shape[1] - 1}, got {context}")
    embed = model.encoder(model.preprocess(obs[:, :context]))  # (B, C, E)
    post, _ = model.dynamics.observe(embed, action[:, :context], is_first[:, :context])
    state, states = post.map(lambda x: x[:, -1]), []
    for t in range(context, obs.shape[1]):
        state = model.dynamics.img_step(state, action[:, t - 1], sample=sample)
        states.append(state)
    states = type(state).stack(states)  # (B, T - context, ...)
    return model.decode(states.features()), states


def to_observation(model: WorldModel, x: torch.Tensor) -> torch.Tensor:
    """Undo ``preprocess``: decoded frames back to uint8 pixels, vectors back through symexp.

    Introduced in: notebooks/02_rssm.ipynb
    """
    if model.image:
        return ((x + model.config.pixel_offset) * 255).round().clamp(0, 255).to(torch.uint8)
    return symexp(x)
