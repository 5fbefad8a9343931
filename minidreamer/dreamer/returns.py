"""Returns of a dream: bootstrapped lambda-returns, and the percentile scale that normalises them.

    R_t = r_{t+1} + gamma c_{t+1} ((1 - lambda) v(s_{t+1}) + lambda R_{t+1}),   R_H = v(s_H)

References:
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1
          (lambda-returns and return normalisation; Sec. "Actor critic").

Introduced in: notebooks/03_dreamer.ipynb
"""

from __future__ import annotations

import torch
from torch import nn

from minidreamer import distributed


def lambda_return(reward: torch.Tensor, cont: torch.Tensor, value: torch.Tensor,
                  discount: float, lambda_: float) -> torch.Tensor:
    """Bootstrapped lambda-returns of an imagined trajectory, computed backwards.

    ``reward[:, t]`` and ``cont[:, t]`` belong to the state reached after step t (s_{t+1});
    ``value[:, t]`` is v(s_t) for t = 0..H.

    Shapes: reward, cont ``(N, H)``; value ``(N, H+1)`` -> returns ``(N, H)`` for s_0..s_{H-1}.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    H = reward.shape[1]
    if value.shape[1] != H + 1:
        raise ValueError(f"value needs H+1 = {H + 1} steps, got {value.shape[1]}")
    returns, next_ret = [], value[:, -1]
    for t in reversed(range(H)):
        # [DV3] R_t = r_{t+1} + gamma c_{t+1} ((1 - lambda) v_{t+1} + lambda R_{t+1})
        next_ret = reward[:, t] + discount * cont[:, t] * (
            (1 - lambda_) * value[:, t + 1] + lambda_ * next_ret)
        returns.append(next_ret)
    return torch.stack(returns[::-1], 1)


class ReturnNorm(nn.Module):
    """The scale S = EMA of (Per(R, 95) - Per(R, 5)), used as max(1, S) [DV3].

    Percentiles rather than a standard deviation: a few huge returns (a rare jackpot) stretch a
    standard deviation but barely move the 95th percentile; the floor at 1 stops the normaliser
    from amplifying the noise of returns that are all near zero.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    def __init__(self, decay: float = 0.99, low: float = 0.05, high: float = 0.95):
        super().__init__()
        self.decay, self.low, self.high = decay, low, high
        self.register_buffer("range", torch.zeros(()))

    @torch.no_grad()
    def update(self, returns: torch.Tensor) -> torch.Tensor:
        """Fold a batch of returns into the EMA; the current max(1, S)."""
        # several ranks: the percentiles of all their returns, so every rank's scale is the same
        flat = distributed.gather(returns.detach().flatten().float())
        # both percentiles from one sort (two quantile calls sort twice)
        low, high = torch.quantile(flat, flat.new_tensor([self.low, self.high]))
        span = high - low
        self.range.mul_(self.decay).add_((1 - self.decay) * span)
        return self.scale()

    def scale(self) -> torch.Tensor:
        return self.range.clamp(min=1.0)
