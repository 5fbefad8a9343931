"""The distributions of DreamerV3: symlog, two-hot regression, straight-through categoricals, KL.

Four small ideas that let one set of hyperparameters work across reward scales and domains:

* **symlog / symexp** squash a target of any magnitude before a network regresses it, and undo the
  squashing afterwards. Near zero symlog is the identity; far away it grows like a log.
* **two-hot** turns the regression of a scalar (reward, return) into a classification over ``N``
  equally spaced bins in symlog space. A value between two bins puts its weight on both, in
  proportion to closeness, so the expected bin is exactly the value: the loss is a cross-entropy
  (scale-free gradients) and the prediction is still continuous.
* **one-hot categoricals with straight-through gradients and "unimix"**: the RSSM's latent is
  ``S`` one-hot variables of ``V`` classes; a sample is a hard one-hot in the forward pass and
  carries the gradient of the probabilities in the backward pass. Mixing 1 % of a uniform
  distribution in keeps every log-probability finite and every KL bounded.
* **KL balancing and free bits**: the prior is pulled towards the posterior harder than the other
  way round (two stop-gradient terms), and neither term pushes below 1 nat.

Shapes: symlog and two-hot act elementwise, ``(...) -> (..., N)`` and back; categoricals take
logits ``(..., V)`` or ``(..., S, V)``; the KL sums the ``S`` variables, ``(..., S, V) -> (...)``.

References:
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1
          (2023): symlog (Eq. 1-2), KL balancing with free bits (Eq. 5), two-hot (Eq. 9).
    [DV2] Hafner et al., "Mastering Atari with Discrete World Models", arXiv:2010.02193
          (straight-through gradients for categorical latents, Algorithm 1).

Introduced in: notebooks/02_rssm.ipynb
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F


def _full(x: torch.Tensor) -> torch.Tensor:
    """``x`` in float32 (float64 stays): NOTE(precision), what the delicate sums below run in
    when a head's output arrives in bf16 from autocast (see machine.py)."""
    return x.to(torch.promote_types(x.dtype, torch.float32))


def symlog(x: torch.Tensor) -> torch.Tensor:
    """Symmetric log: the identity near zero, a logarithm far from it, odd everywhere.

    Shapes: elementwise, ``(...) -> (...)``.

    Introduced in: notebooks/02_rssm.ipynb
    """
    # [DV3 Eq. 2] symlog(x) = sign(x) * ln(|x| + 1)
    return torch.sign(x) * torch.log1p(x.abs())


def symexp(x: torch.Tensor) -> torch.Tensor:
    """The inverse of ``symlog``.

    Shapes: elementwise, ``(...) -> (...)``.

    Introduced in: notebooks/02_rssm.ipynb
    """
    # [DV3 Eq. 2] symexp(x) = sign(x) * (exp(|x|) - 1)
    return torch.sign(x) * torch.expm1(x.abs())


def twohot_bins(num_bins: int = 255, low: float = -20.0, high: float = 20.0) -> torch.Tensor:
    """``num_bins`` equally spaced bin positions from ``low`` to ``high``, in symlog space.

    The default covers raw values up to ``symexp(20) ~ 5e8`` in magnitude, with a spacing of
    ``40 / 254 ~ 0.16`` in symlog space (so rewards of 0 and 1 land on well separated bins).

    Shapes: ``-> (N,)``.

    Introduced in: notebooks/02_rssm.ipynb
    """
    if not isinstance(num_bins, int) or num_bins < 2:
        raise ValueError(f"num_bins must be an int >= 2, got {num_bins!r}")
    if not low < high:
        raise ValueError(f"two-hot bins need low < high, got low={low!r}, high={high!r}")
    return torch.linspace(low, high, num_bins)


def twohot_encode(y_symlog: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """Two-hot weights of ``y_symlog`` over ``bins``: the two neighbouring bins share the weight.

    ``y_symlog`` is already in bin space (``symlog(reward)``). Values outside the bins are clipped
    to the end bin, which then gets weight 1. ``twohot_decode`` inverts this exactly in range.

    Shapes: ``y_symlog (...)``, ``bins (N,)`` -> ``(..., N)``.

    Introduced in: notebooks/02_rssm.ipynb
    """
    k, w_k, w_k1 = _twohot_neighbours(y_symlog, bins)
    num_bins = bins.shape[-1]
    return F.one_hot(k, num_bins) * w_k[..., None] + F.one_hot(k + 1, num_bins) * w_k1[..., None]


def _twohot_neighbours(y_symlog: torch.Tensor, bins: torch.Tensor):
    """The two bins around each value and their weights: ``(k, w_k, w_{k+1})``, each ``(...)``."""
    bins = bins.to(y_symlog)
    y = y_symlog.clamp(bins[0], bins[-1])
    # k: the bin at or just below y, so that b_k <= y <= b_{k+1} (the top edge uses the last pair)
    k = (torch.bucketize(y, bins, right=True) - 1).clamp(0, bins.shape[-1] - 2)
    b_k, b_k1 = bins[k], bins[k + 1]
    # [DV3 Eq. 9] twohot(y)_k = |b_{k+1} - y| / |b_{k+1} - b_k|, twohot(y)_{k+1} = |b_k - y| / ...
    w_k1 = (y - b_k) / (b_k1 - b_k)
    return k, 1 - w_k1, w_k1


def twohot_decode(probs: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """The expected bin under ``probs``, in symlog space (apply ``symexp`` for the raw value).

    Shapes: ``probs (..., N)``, ``bins (N,)`` -> ``(...)``.

    Introduced in: notebooks/02_rssm.ipynb
    """
    # y_hat = sum_i p_i * b_i, as a matrix-vector product (4x the speed of multiply-then-sum)
    return probs @ bins.to(probs)


def twohot_mean(logits: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """The prediction of a two-hot head in raw space: ``symexp`` of the expected bin.

    Shapes: ``logits (..., N)``, ``bins (N,)`` -> ``(...)``.

    Introduced in: notebooks/02_rssm.ipynb
    """
    # NOTE(vs paper): we follow arXiv:2301.04104v1 and its code (DiscDist: symlog, bins linspace,
    # symexp of the mean): the expectation is taken in symlog space. The later version (v2, 2024)
    # and today's danijar/dreamerv3 use bins B = symexp(linspace(-20, 20)) and average in raw
    # space, E[B]; the two agree at the bins and differ in between (by Jensen's inequality).
    # NOTE(precision): the softmax over N bins and its weighted sum in float32 (under bf16 autocast
    # the head's logits arrive in bf16, whose 3 digits would blur the expected bin).
    # y_hat = symexp(softmax(logits)^T b)
    return symexp(twohot_decode(_full(logits).softmax(-1), bins))


def twohot_loss(logits: torch.Tensor, target_symlog: torch.Tensor,
                bins: torch.Tensor) -> torch.Tensor:
    """Cross-entropy between the two-hot encoding of a target and a head's softmax.

    The target is a label: it is detached, as every two-hot target in DreamerV3 is (replayed
    rewards, stop-gradient returns). Reduce over ``B, T`` yourself.

    Shapes: ``logits (..., N)``, ``target_symlog (...)``, ``bins (N,)`` -> ``(...)``.

    Introduced in: notebooks/02_rssm.ipynb
    """
    # [DV3] L = -twohot(y)^T log softmax(logits). twohot(y) has two non-zero entries, so the sum
    # reads two log-probabilities instead of building the (..., N) encoding: the same loss in
    # half the time (255 bins over 1024 x 15 imagined steps, forward and backward: 17 vs 36 ms).
    k, w_k, w_k1 = _twohot_neighbours(_full(target_symlog.detach()), bins)
    log_p = _full(logits).log_softmax(-1)  # NOTE(precision): float32, as every log-softmax here
    pair = torch.stack([k, k + 1], -1)  # (..., 2)
    return -(torch.stack([w_k, w_k1], -1) * log_p.gather(-1, pair)).sum(-1)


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
    logits = _full(logits)  # NOTE(precision): float32 (see machine.py): log p of 1e-4 needs it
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


class BoundedNormal:
    """A Normal with mean in [-1, 1] (tanh) and std in [min_std, max_std]; samples are clipped.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    def __init__(self, mean: torch.Tensor, std: torch.Tensor):
        self.dist = torch.distributions.Normal(mean, std)
        self.mean = mean

    def sample(self) -> torch.Tensor:
        x = self.dist.rsample()  # reparameterised: gradients reach mean and std
        return x + (x.clamp(-1, 1) - x).detach()  # clip forward, pass gradients straight through

    def mode(self) -> torch.Tensor:
        return self.mean

    def log_prob(self, x: torch.Tensor) -> torch.Tensor:
        return self.dist.log_prob(x).sum(-1)

    def entropy(self) -> torch.Tensor:
        return self.dist.entropy().sum(-1)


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
    log_q, log_p = _full(lhs_logits).log_softmax(-1), _full(rhs_logits).log_softmax(-1)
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
