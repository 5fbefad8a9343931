"""The transformer core's state: the RSSM's ``State`` (h, z, logits) plus the key/value cache that
lets one more step attend to the steps before it.

Introduced in: notebooks/04_transformer.ipynb
"""

from __future__ import annotations

import dataclasses

import torch


@dataclasses.dataclass
class TransformerState:
    """A transformer-core state: like the RSSM's ``State``, plus the cache to step on from it.

    ``deter`` h ``(..., E)``, ``stoch`` z and ``logits`` ``(..., S, V)`` as in the RSSM;
    ``keys``, ``values`` ``(..., L, W, E)``: per layer, the last W = M-1 tokens' keys and values,
    oldest first (slot j is W - j steps before the next token); ``valid`` ``(..., W)``: the slot
    holds a token of this episode that may be attended to; ``observed`` ``(...)``: z came from a
    real frame (the ``"mask"`` strategy hides the next token where it did not).

    Introduced in: notebooks/04_transformer.ipynb
    """

    deter: torch.Tensor
    stoch: torch.Tensor
    logits: torch.Tensor
    keys: torch.Tensor | None = None
    values: torch.Tensor | None = None
    valid: torch.Tensor | None = None
    observed: torch.Tensor | None = None

    def features(self) -> torch.Tensor:
        """``cat(h, flatten(z))``. Shapes: ``(..., E + S*V)``."""
        return torch.cat([self.deter, self.stoch.flatten(-2)], -1)  # (..., S, V) -> (..., S*V)

    def map(self, fn) -> "TransformerState":
        """Apply ``fn`` to each tensor (index, detach, reshape, move...)."""
        return TransformerState(*(None if x is None else fn(x) for x in
                                  (getattr(self, f.name) for f in dataclasses.fields(self))))

    @staticmethod
    def stack(states: list["TransformerState"], dim: int = 1,
              cache: bool = False) -> "TransformerState":
        """Stack per-step states along ``dim``. A trajectory is for reading (features, logits),
        so the caches are dropped unless ``cache``: H of them would cost H x L x W x E each."""
        names = [f.name for f in dataclasses.fields(TransformerState)][:7 if cache else 3]
        return TransformerState(*(torch.stack([getattr(s, k) for s in states], dim)
                                  for k in names))
