"""The distributions of DreamerV3: symlog and two-hot regression (``categorical.py`` holds the
latents' categoricals and KL). With them, one set of hyperparameters works across reward scales:

* **symlog / symexp** squash a target of any magnitude before a network regresses it, and undo the
  squashing afterwards. Near zero symlog is the identity; far away it grows like a log.
* **two-hot** turns the regression of a scalar (reward, return) into a classification over ``N``
  equally spaced bins in symlog space. A value between two bins puts its weight on both, in
  proportion to closeness, so the expected bin is exactly the value: the loss is a cross-entropy
  (scale-free gradients) and the prediction is still continuous.
``BoundedNormal`` is the continuous actor's distribution.

Shapes: symlog and two-hot act elementwise, ``(...) -> (..., N)`` and back.

References:
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1
          (2023): symlog (Eq. 1-2), KL balancing with free bits (Eq. 5), two-hot (Eq. 9).
    [DV2] Hafner et al., "Mastering Atari with Discrete World Models", arXiv:2010.02193
          (straight-through gradients for categorical latents, Algorithm 1).

Introduced in: notebooks/02_rssm.ipynb
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def at_least_float32(x: torch.Tensor) -> torch.Tensor:
    """``x`` in float32 (float64 stays): NOTE(precision), what the delicate sums here and in
    ``categorical.py`` run in when a head's output arrives in bf16 from autocast (machine.py).

    Introduced in: notebooks/02_rssm.ipynb
    """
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
    return symexp(twohot_decode(at_least_float32(logits).softmax(-1), bins))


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
    k, w_k, w_k1 = _twohot_neighbours(at_least_float32(target_symlog.detach()), bins)
    log_p = at_least_float32(logits).log_softmax(-1)  # NOTE(precision): float32, as all here
    pair = torch.stack([k, k + 1], -1)  # (..., 2)
    return -(torch.stack([w_k, w_k1], -1) * log_p.gather(-1, pair)).sum(-1)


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


