"""Gated Transformer-XL layers: causal self-attention with a distance bias, and GRU-type gates.

The building blocks of ``transformer/core.py``'s dynamics core, bottom-up:

* ``attention``: softmax(Q K^T / sqrt(hs) + bias) V [Vaswani], the bias carrying both the mask
  (-inf where a key may not be seen) and the positions;
* ``distance_bucket``: positions as the [T5] bucket of the query-key distance; a learned number
  per head and bucket is added to the logits, so no weight's shape depends on the context length;
* ``GRUGate``: GTrXL's gate g(x, y) in place of the residual sum x + y;
* ``CausalSelfAttention``: new tokens attend to cached keys and values and to each other, and
  hand back their keys and values for the cache;
* ``GatedLayer``: one GTrXL layer, layer norm on the sub-layer inputs and two gates.

Shapes: ``K`` is the number of keys a query may look at (cache slots + new tokens).

NOTE(vs paper): GTrXL keeps Transformer-XL's sinusoidal relative encoding with learned global
biases u, v; the [T5] bucketed bias used here is also relative and as free of the memory length.

References:
    [GTrXL] Parisotto et al., "Stabilizing Transformers for RL", arXiv:1910.06764 (Sec. 3).
    [T5] Raffel et al., arXiv:1910.10683 (relative position buckets, Sec. 2.1).
    [Vaswani] Vaswani et al., "Attention Is All You Need", arXiv:1706.03762 (Eq. 1).

Introduced in: notebooks/04_transformer.ipynb
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor,
              bias: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Scaled dot-product attention with an additive bias (-inf where a key is hidden).

    Shapes: q ``(B, nh, T, hs)``, k and v ``(B, nh, K, hs)``, bias ``(B, nh, T, K)`` ->
    outputs ``(B, nh, T, hs)`` and weights ``(B, nh, T, K)``.

    Introduced in: notebooks/04_transformer.ipynb
    """
    # [Vaswani Eq. 1] Attention(Q, K, V) = softmax(Q K^T / sqrt(hs) + bias) V
    logits = q @ k.transpose(-2, -1) / math.sqrt(q.shape[-1]) + bias  # -> (B, nh, T, K)
    weights = torch.softmax(logits, -1)
    return weights @ v, weights  # (B, nh, T, K) @ (B, nh, K, hs) -> (B, nh, T, hs)


def distance_bucket(distance: torch.Tensor, buckets: int, max_distance: int) -> torch.Tensor:
    """[T5] bucket of a distance d >= 0 between a query and an earlier key: d itself below
    ``buckets // 2``, then log-spaced up to ``max_distance``, then the last bucket.

    Shapes: elementwise, ``(...) -> (...)`` long.

    Introduced in: notebooks/04_transformer.ipynb
    """
    exact = buckets // 2
    far = distance.clamp(min=exact).float() / exact
    # b = exact + (buckets - exact) * log(d / exact) / log(max_distance / exact), clipped
    log_bucket = exact + (far.log() / math.log(max_distance / exact) * (buckets - exact)).long()
    return torch.where(distance < exact, distance, log_bucket.clamp(max=buckets - 1))


class GRUGate(nn.Module):
    """GTrXL's gate g(x, y), in place of the residual sum x + y [GTrXL Sec. 3.2]:

        r = sigmoid(W_r y + U_r x);   u = sigmoid(W_u y + U_u x - b_g)
        c = tanh(W_c y + U_c (r * x));   g(x, y) = (1 - u) * x + u * c

    With b_g = 2, u starts near sigmoid(-2) = 0.12: the layer mostly passes x on.

    Introduced in: notebooks/04_transformer.ipynb
    """

    def __init__(self, size: int, gate_bias: float):
        super().__init__()
        self.from_y = nn.Linear(size, 3 * size, bias=False)  # W_r, W_u, W_c
        self.from_x = nn.Linear(size, 2 * size, bias=False)  # U_r, U_u
        self.from_rx = nn.Linear(size, size, bias=False)  # U_c
        # NOTE(vs paper): b_g is a constant in GTrXL; here a learned bias that starts at -b_g.
        self.bias = nn.Parameter(torch.full((size,), -float(gate_bias)))

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        w_r, w_u, w_c = self.from_y(y).chunk(3, -1)  # (..., 3E) -> 3 x (..., E)
        u_r, u_u = self.from_x(x).chunk(2, -1)  # (..., 2E) -> 2 x (..., E)
        r = torch.sigmoid(w_r + u_r)
        u = torch.sigmoid(w_u + u_u + self.bias)
        c = torch.tanh(w_c + self.from_rx(r * x))
        return (1 - u) * x + u * c


class CausalSelfAttention(nn.Module):
    """Multi-head self-attention of new tokens over cached keys and themselves.

    The positional bias is one learned number per head and distance bucket, added to the
    logits; ``last_weights`` keeps the latest attention weights, for plotting them.

    Introduced in: notebooks/04_transformer.ipynb
    """

    def __init__(self, width: int, heads: int, buckets: int):
        super().__init__()
        self.heads, E = heads, width
        self.qkv = nn.Linear(E, 3 * E, bias=False)
        self.proj = nn.Linear(E, E, bias=False)
        self.position_bias = nn.Embedding(buckets, heads)
        nn.init.zeros_(self.position_bias.weight)  # start blind to distance
        self.last_weights = None

    def forward(self, x, past_keys, past_values, buckets, allowed):
        """Shapes: x ``(B, T, E)``, past keys / values ``(B, W, E)``, buckets ``(T, W+T)``,
        allowed ``(B, T, W+T)`` -> out ``(B, T, E)``, keys and values ``(B, W+T, E)``."""
        B, T, E = x.size()
        nh, hs = self.heads, E // self.heads
        q, k, v = self.qkv(x).split(E, -1)  # (B, T, 3E) -> 3 x (B, T, E)
        k, v = torch.cat([past_keys, k], 1), torch.cat([past_values, v], 1)  # (B, W+T, E)

        def split_heads(t):
            return t.view(B, -1, nh, hs).transpose(1, 2)  # (B, K, E) -> (B, nh, K, hs)

        bias = self.position_bias(buckets).permute(2, 0, 1)  # (T, W+T, nh) -> (nh, T, W+T)
        bias = torch.where(allowed[:, None], bias, float("-inf"))  # (B, nh, T, W+T)
        out, self.last_weights = attention(split_heads(q), split_heads(k), split_heads(v), bias)
        out = out.transpose(1, 2).reshape(B, T, E)  # (B, nh, T, hs) -> (B, T, E)
        return self.proj(out), k, v


class GatedLayer(nn.Module):
    """One GTrXL layer [GTrXL Sec. 3]:

        y = MHA(LN(x));  x = g_1(x, relu(y));  y = FF(LN(x));  x = g_2(x, relu(y))

    or, with ``gated=False``, the plain pre-LN layer [STORM, GPT-2]: x = x + MHA(LN(x)), then
    x = x + FF(LN(x)).

    Introduced in: notebooks/04_transformer.ipynb
    """

    def __init__(self, width: int, heads: int, inner: int, dropout: float, gate_bias: float,
                 buckets: int, gated: bool = True):
        super().__init__()
        E, self.gated = width, gated
        self.attn_norm, self.attn = nn.LayerNorm(E), CausalSelfAttention(E, heads, buckets)
        self.ff_norm = nn.LayerNorm(E)
        if gated:
            self.attn_gate, self.ff_gate = GRUGate(E, gate_bias), GRUGate(E, gate_bias)
        self.ff = nn.Sequential(nn.Linear(E, inner), nn.ReLU(), nn.Linear(inner, E))
        self.drop = nn.Dropout(dropout)

    def forward(self, x, past_keys, past_values, buckets, allowed):
        """Shapes as ``CausalSelfAttention.forward``."""
        y, keys, values = self.attn(self.attn_norm(x), past_keys, past_values, buckets, allowed)
        if not self.gated:
            x = x + self.drop(y)
            return x + self.drop(self.ff(self.ff_norm(x))), keys, values
        x = self.attn_gate(x, self.drop(F.relu(y)))
        x = self.ff_gate(x, self.drop(F.relu(self.ff(self.ff_norm(x)))))
        return x, keys, values
