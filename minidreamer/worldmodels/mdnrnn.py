"""M, the memory model of World Models: an LSTM with a mixture-density head (MDN-RNN).

M reads V's latent z_t and the action a_t and predicts the *distribution* of the next latent,
as a mixture of K Gaussians for each of the Z dimensions, plus whether the episode ends
[WM Sec. 2.2, Graves 2013]:

    h_t, c_t  = LSTM([z_t, a_t], (h_{t-1}, c_{t-1}))
    P(z_{t+1} | h_t) = prod_i  sum_k  pi_ik N(z_{t+1,i}; mu_ik, sigma_ik^2)
    P(done_t | h_t)  = sigmoid(d_t)

Training maximises the likelihood of the recorded next latents (teacher forcing). Deaths are rare
(one step in ~300 under random play), so the done term of a true death is weighted by
``restart_factor`` (10 in the paper's Doom code); the dream ends where the logit is positive.

**Temperature** tau controls how wild the dream is when sampling [WM Sec. 4.4]: the mixture
weights become softmax(log pi / tau) and each Gaussian's sigma is scaled by sqrt(tau). tau -> 0
always picks the most likely component's mean (a deterministic, too-certain dream); tau > 1
makes the dream noisier than the model believes the world is.

Conventions: step t pairs the frame's latent z_t with the action a_t taken after seeing it; the
outputs at step t are about step t+1's latent and about whether a_t ended the episode.

References:
    [WM] Ha & Schmidhuber, "World Models", 2018, arXiv:1803.10122 (Sec. 2.2, 4.4; App. A.2).
    [MDN] Bishop, "Mixture Density Networks", 1994; Graves, arXiv:1308.0850 (MDN-RNNs).

Introduced in: notebooks/01_world_models.ipynb
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import torch
from torch import nn

LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


@dataclasses.dataclass(frozen=True)
class MDNRNNConfig:
    """M's sizes and optimiser settings.

    Introduced in: notebooks/01_world_models.ipynb
    """

    hidden: int = 512  # LSTM units; [WM] 512 for Doom
    mixtures: int = 5  # K Gaussians per latent dimension; [WM] 5
    restart_factor: float = 10.0  # weight of a true death in the done loss; [WM code] 10
    lr: float = 1e-3  # Adam; [WM code] 1e-3
    grad_clip: float = 1.0  # per-element gradient clip; [WM code] 1.0
    batch_size: int = 100  # sequences per update; [WM code] 100
    # steps per sequence; [WM code] Doom: 500 (rnn_train.py; its 1000 is CarRacing's)
    seq_len: int = 500
    # False: each sequence is an episode's first seq_len steps, later steps are never trained.
    # True: every step is, in seq_len-step chunks; a chunk after an episode's first starts from
    # the LSTM state reached over the steps before it, run without gradients. [WM code] carries
    # the state from chunk to chunk of one stream of episodes instead (the same state, computed
    # by older weights); here each update recomputes it.
    chunked: bool = False

    def __post_init__(self):
        for name in ("hidden", "mixtures", "batch_size", "seq_len"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"MDNRNNConfig.{name} must be a positive int, got {value!r}")


class LSTMState(NamedTuple):
    """The LSTM's hidden and cell state. Shapes: ``h, c (B, hidden)``.

    Introduced in: notebooks/01_world_models.ipynb
    """

    h: torch.Tensor
    c: torch.Tensor


class MDNOutput(NamedTuple):
    """M's prediction at each step. Shapes: ``logmix, mean, logstd (B, T, Z, K)``; ``done (B, T)``.

    Introduced in: notebooks/01_world_models.ipynb
    """

    logmix: torch.Tensor  # log pi, normalised over K
    mean: torch.Tensor
    logstd: torch.Tensor
    done: torch.Tensor  # logit of "a_t ended the episode"


class MDNRNN(nn.Module):
    """LSTM over ``[z_t, a_t]`` with an MDN head over z_{t+1} and a done head.

    Shapes: ``forward(z (B, T, Z), action (B, T, A)) -> MDNOutput, LSTMState``.

    Introduced in: notebooks/01_world_models.ipynb
    """

    def __init__(self, config: MDNRNNConfig, z_size: int, action_size: int):
        super().__init__()
        self.config, self.z_size, self.action_size = config, z_size, action_size
        self.lstm = nn.LSTM(z_size + action_size, config.hidden, batch_first=True)
        # one linear layer gives (log pi, mu, log sigma) for every (dimension, component), + done
        self.head = nn.Linear(config.hidden, 3 * z_size * config.mixtures + 1)

    def initial(self, batch_size: int) -> LSTMState:
        """The zero state every episode starts from, as in [WM code]."""
        zeros = torch.zeros(batch_size, self.config.hidden, device=self.head.weight.device)
        return LSTMState(zeros, zeros.clone())

    def forward(self, z: torch.Tensor, action: torch.Tensor,
                state: LSTMState | None = None) -> tuple[MDNOutput, LSTMState]:
        B, T, Z = z.shape
        if Z != self.z_size or action.shape != (B, T, self.action_size):
            raise ValueError(f"MDNRNN expects z (B, T, {self.z_size}) and action "
                             f"(B, T, {self.action_size}); got {tuple(z.shape)} and "
                             f"{tuple(action.shape)}")
        state = state or self.initial(B)
        x = torch.cat([z, action.to(z.dtype)], -1)  # (B, T, Z + A)
        out, (h, c) = self.lstm(x, (state.h[None], state.c[None]))  # out (B, T, hidden)
        return self.split(self.head(out)), LSTMState(h[0], c[0])

    def split(self, y: torch.Tensor) -> MDNOutput:
        """Cut the head's output into the mixture's parameters and the done logit."""
        K = self.config.mixtures
        y = y.float()  # NOTE(precision): the mixture's likelihood and sampling in float32
        done, rest = y[..., 0], y[..., 1:]
        rest = rest.reshape(*y.shape[:-1], self.z_size, 3 * K)  # (..., Z*3K) -> (..., Z, 3K)
        logmix, mean, logstd = rest.split(K, -1)  # 3 x (..., Z, K)
        logmix = logmix - torch.logsumexp(logmix, -1, keepdim=True)  # log pi sums to 1 over K
        return MDNOutput(logmix, mean, logstd, done)


def mdn_nll(out: MDNOutput, target: torch.Tensor) -> torch.Tensor:
    """Negative log-likelihood of ``target`` under the mixtures, per latent dimension.

    Shapes: ``target (..., Z)`` matching ``out``'s leading shape -> ``(..., Z)``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    y = target[..., None]  # (..., Z) -> (..., Z, 1), broadcast over K
    # log N(y; mu, sigma) = -1/2 ((y - mu) / sigma)^2 - log sigma - log sqrt(2 pi)
    log_normal = -0.5 * ((y - out.mean) * torch.exp(-out.logstd)).pow(2) - out.logstd - LOG_SQRT_2PI
    # -log sum_k pi_k N(y; mu_k, sigma_k), computed stably in log space
    return -torch.logsumexp(out.logmix + log_normal, -1)


@dataclasses.dataclass
class MDNRNNLoss:
    """The loss and its two terms (means over the valid steps).

    Introduced in: notebooks/01_world_models.ipynb
    """

    loss: torch.Tensor
    z_nll: torch.Tensor  # per latent dimension
    done: torch.Tensor  # weighted binary cross-entropy


def mdnrnn_loss(model: MDNRNN, z: torch.Tensor, action: torch.Tensor, done: torch.Tensor,
                mask: torch.Tensor | None = None, burn_in: int = 0) -> MDNRNNLoss:
    """Teacher-forced [WM] loss over sequences that start at an episode's first step.

    ``done[b, t]`` says action t ended the episode; ``mask`` (default all ones) marks real steps,
    so sequences padded after an episode's end cost nothing there. The first ``burn_in`` steps
    only give the LSTM its state (no gradient, no loss): a chunk from inside an episode.

    Shapes: ``z (B, T, Z)``, ``action (B, T, A)``, ``done, mask (B, T)``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    state = None
    if burn_in:
        with torch.no_grad():
            _, state = model(z[:, :burn_in], action[:, :burn_in])
        z, action, done = z[:, burn_in:], action[:, burn_in:], done[:, burn_in:]
        mask = None if mask is None else mask[:, burn_in:]
    mask = torch.ones_like(done, dtype=torch.float32) if mask is None else mask.float()
    out, _ = model(z, action, state)
    # z_{t+1} is the target of step t; the last step has no next latent (and none after a death)
    step_mask = mask[:, 1:] * (1 - done[:, :-1].float())  # (B, T-1)
    nll = mdn_nll(MDNOutput(*(x[:, :-1] for x in out[:3]), out.done[:, :-1]), z[:, 1:])
    z_nll = (nll.mean(-1) * step_mask).sum() / step_mask.sum().clamp(min=1)
    # [WM code] done BCE, a true death weighted by restart_factor
    target = done.float()
    weight = 1 + target * (model.config.restart_factor - 1)
    bce = nn.functional.binary_cross_entropy_with_logits(out.done, target, reduction="none")
    done_loss = (weight * bce * mask).sum() / mask.sum().clamp(min=1)
    return MDNRNNLoss(z_nll + done_loss, z_nll.detach(), done_loss.detach())


def mdn_noise(n: int, z_size: int, mixtures: int,
              generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The random numbers ``sample_mdn`` uses for ``n`` rows: uniforms ``(n, Z, K)`` that pick
    the components, standard normals ``(n, Z)`` that sample them.

    Introduced in: notebooks/01_world_models.ipynb
    """
    return (torch.rand((n, z_size, mixtures), generator=generator),
            torch.randn((n, z_size), generator=generator))


def sample_mdn(out: MDNOutput, temperature: float, generator: torch.Generator | None = None,
               noise: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """Draw z_{t+1} at temperature tau: pick a component per dimension, then sample it.

    tau = 0 gives the most likely component's mean, with no noise. ``noise``: ``mdn_noise``'s
    numbers for these rows, drawn beforehand (else drawn here from ``generator``).

    Shapes: ``out`` with leading shape ``(...,)`` -> ``(..., Z)``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    if not (isinstance(temperature, (int, float)) and temperature >= 0):
        raise ValueError(f"temperature must be a number >= 0, got {temperature!r}")
    if temperature == 0:
        k = out.logmix.argmax(-1, keepdim=True)  # (..., Z, 1)
        return out.mean.gather(-1, k)[..., 0]
    if noise is None:
        noise = (torch.rand(out.logmix.shape, generator=generator, device=out.logmix.device),
                 torch.randn(out.mean.shape[:-1], generator=generator, device=out.mean.device))
    u, eps = noise
    # [WM Sec. 4.4] pi <- softmax(log pi / tau); Gumbel-max draws k ~ pi in one batched op
    gumbel = -torch.log((-torch.log(u.clamp(min=1e-20))).clamp(min=1e-20))  # -log(-log u)
    k = (out.logmix / temperature + gumbel).argmax(-1, keepdim=True)  # (..., Z, 1)
    mean, logstd = out.mean.gather(-1, k)[..., 0], out.logstd.gather(-1, k)[..., 0]
    # sigma <- sigma * sqrt(tau)
    return mean + torch.exp(logstd) * math.sqrt(temperature) * eps
