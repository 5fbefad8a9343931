"""The categorical latents of DreamerV3: unimix, straight-through samples, and the balanced KL.

* **one-hot categoricals with straight-through gradients and "unimix"**: the RSSM's latent is
  ``S`` one-hot variables of ``V`` classes; a sample is a hard one-hot in the forward pass and
  carries the gradient of the probabilities in the backward pass. Mixing 1 % of a uniform
  distribution in keeps every log-probability finite and every KL bounded.
* **KL balancing and free bits**: the prior is pulled towards the posterior harder than the other
  way round (two stop-gradient terms), and neither term pushes below 1 nat.

Shapes: categoricals take logits ``(..., V)`` or ``(..., S, V)``; the KL sums the ``S``
variables, ``(..., S, V) -> (...)``.

References:
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1
          (2023): KL balancing with free bits (Eq. 5), unimix.
    [DV2] Hafner et al., "Mastering Atari with Discrete World Models", arXiv:2010.02193
          (straight-through gradients for categorical latents, Algorithm 1).

Introduced in: notebooks/02_rssm.ipynb
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from minidreamer.blocks.distributions import at_least_float32


def unimix_logits(logits: torch.Tensor, unimix: float = 0.01) -> torch.Tensor:
    """Normalised log-probabilities of a mixture of ``softmax(logits)`` and a uniform.

    With ``unimix > 0`` every class keeps probability ``>= unimix / V``, so log-probabilities
    stay finite and the KL between two such distributions is bounded. DreamerV3 mixes in 1 % for
    the posterior, the prior and the actor.

    Shapes: ``(..., V) -> (..., V)``.

    Introduced in: notebooks/02_rssm.ipynb
    """
    if not 0.0 <= unimix <= 1.0:
        raise ValueError(f"unimix is a mixing weight in [0, 1], got {unimix!r}")
    logits = at_least_float32(logits)  # NOTE(precision): float32: log p of 1e-4 needs it
    if unimix == 0.0:
        return logits.log_softmax(-1)
    # [DV3] p = (1 - u) * softmax(logits) + u / V   ("unimix", u = 1 %)
    probs = (1 - unimix) * logits.softmax(-1) + unimix / logits.shape[-1]
    return probs.log()


def sample_straight_through(logits: torch.Tensor,
                            probs: torch.Tensor | None = None) -> torch.Tensor:
    """A one-hot sample of ``softmax(logits)`` that passes the probabilities' gradient back.

    The forward value is exactly one-hot; the backward pass treats it as if it were ``probs``.
    ``probs``: ``softmax(logits)`` if the caller has it already (saves computing it again).

    Shapes: ``(..., V) -> (..., V)``.

    Introduced in: notebooks/02_rssm.ipynb
    """
    probs = logits.softmax(-1) if probs is None else probs
    # Inverse-CDF sampling: the class whose slice of the cumulative sum holds a uniform u. The
    # same distribution as torch.multinomial(probs, 1), which draws one exponential per class and
    # took ten times as long here (1024 x 32 latents per imagined step).
    cdf = probs.detach().cumsum(-1)  # (..., V)
    u = torch.rand_like(cdf[..., :1]) * cdf[..., -1:]  # (..., 1), uniform on [0, total mass)
    index = torch.searchsorted(cdf, u, right=True).clamp(max=probs.shape[-1] - 1)  # (..., 1)
    # one-hot by scatter into zeros: F.one_hot would build an int64 tensor and convert it
    sample = torch.zeros_like(probs).scatter_(-1, index, 1.0)
    if not probs.requires_grad:  # in a dream without autograd the bracket below is 0 anyway
        return sample
    # [DV2 Alg. 1] z = sample + (probs - sg(probs)); the bracket is exactly 0 in the forward pass
    return sample + (probs - probs.detach())


class OneHotCategorical:
    """A categorical over the last dim whose samples are one-hot vectors with gradients.

    ``torch.distributions.OneHotCategorical`` has no ``rsample``; this small class has what the
    RSSM latent ``(..., S, V)`` and a discrete actor ``(..., A)`` need. ``logits`` are unimixed on
    construction; ``self.logits`` are the normalised log-probabilities of the mixture.

    Shapes: ``logits (..., V)``; ``sample()`` and ``mode()`` give ``(..., V)``; ``log_prob(x)``
    and ``entropy()`` give ``(...)``, one value per variable (sum ``S`` yourself).

    Introduced in: notebooks/02_rssm.ipynb
    """

    def __init__(self, logits: torch.Tensor, unimix: float = 0.01):
        self.logits = unimix_logits(logits, unimix)  # (..., V) log p
        self.probs = self.logits.exp()  # (..., V)

    def sample(self) -> torch.Tensor:
        """A one-hot sample with straight-through gradients (see ``sample_straight_through``)."""
        return sample_straight_through(self.logits, self.probs)

    def mode(self) -> torch.Tensor:
        """The most likely class, one-hot, with the same straight-through gradient as ``sample``."""
        index = self.logits.argmax(-1, keepdim=True)  # (..., 1)
        mode = torch.zeros_like(self.probs).scatter_(-1, index, 1.0)
        if not self.probs.requires_grad:
            return mode
        return mode + (self.probs - self.probs.detach())

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """The log-probability of a one-hot ``x`` (..., V), one value per variable."""
        # log p(x) = sum_v x_v * log p_v   (x one-hot)
        return (x * self.logits).sum(-1)

    def entropy(self) -> torch.Tensor:
        """The entropy of the unimixed distribution, one value per variable."""
        # H = -sum_v p_v * log p_v
        return -(self.probs * self.logits).sum(-1)


def categorical_kl(lhs_logits: torch.Tensor, rhs_logits: torch.Tensor) -> torch.Tensor:
    """``KL[lhs || rhs]`` of ``S`` independent categoricals, summed over the variables.

    Pass the logits the latent was sampled from (already unimixed, e.g.
    ``OneHotCategorical(...).logits``); they are normalised here again, which is harmless.

    Shapes: ``(..., S, V), (..., S, V) -> (...)``.

    Introduced in: notebooks/02_rssm.ipynb
    """
    if lhs_logits.ndim < 2 or lhs_logits.shape != rhs_logits.shape:
        raise ValueError(f"categorical_kl expects two (..., S, V) logits of one shape, got "
                         f"{tuple(lhs_logits.shape)} and {tuple(rhs_logits.shape)}")
    # NOTE(precision): float32, whatever the logits arrive in
    log_q = at_least_float32(lhs_logits).log_softmax(-1)
    log_p = at_least_float32(rhs_logits).log_softmax(-1)
    # KL[q || p] = sum_s sum_v q_sv * (log q_sv - log p_sv)
    return (log_q.exp() * (log_q - log_p)).sum((-2, -1))


def free_bits(kl: torch.Tensor, free: float = 1.0) -> torch.Tensor:
    """Clip a KL from below at ``free`` nats; below it the gradient is zero.

    Apply it to the KL already summed over the ``S`` variables, per time step, as DreamerV3 does:
    the latent as a whole gets ``free`` nats, not each variable.

    Shapes: elementwise, ``(...) -> (...)``.

    Introduced in: notebooks/02_rssm.ipynb
    """
    # [DV3 Eq. 5] max(1, KL)
    return kl.clamp(min=free)


class KLLosses(NamedTuple):
    """The two KL balancing terms, each ``(...)``, equal in value, different in gradient.

    Introduced in: notebooks/02_rssm.ipynb
    """

    loss_dyn: torch.Tensor  # trains the prior towards the posterior
    loss_rep: torch.Tensor  # trains the posterior (the encoder) towards the prior


def kl_balance(post_logits: torch.Tensor, prior_logits: torch.Tensor,
               free: float = 1.0) -> KLLosses:
    """DreamerV3's dynamics and representation losses, with stop-gradients and free bits.

    ``loss_dyn`` moves only the prior, ``loss_rep`` only the posterior. The world model weighs
    them, ``beta_dyn = 0.5`` and ``beta_rep = 0.1`` in the paper; that happens there, not here.

    Shapes: ``post_logits, prior_logits (..., S, V)`` -> each loss ``(...)``.

    Introduced in: notebooks/02_rssm.ipynb
    """
    # [DV3 Eq. 5] L_dyn = max(1, KL[sg(q) || p])
    loss_dyn = free_bits(categorical_kl(post_logits.detach(), prior_logits), free)
    # [DV3 Eq. 5] L_rep = max(1, KL[q || sg(p)])
    loss_rep = free_bits(categorical_kl(post_logits, prior_logits.detach()), free)
    return KLLosses(loss_dyn, loss_rep)
