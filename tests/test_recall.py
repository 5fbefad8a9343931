"""The transformer core recalls a token k steps back exactly when its memory reaches it.

The task: a symbol (one of V = 4) enters as the action of step 0, then k steps of nothing; from
the last step's h a linear head must name the symbol. One layer, so nothing but attention can carry
the symbol (with L layers the reach is L (M - 1) + 1 tokens). Token t holds step t-1's action, so
the last step (t = k + 1) must look k tokens back: a window of M > k tokens holds the symbol's,
M = k does not.

Thresholds, from the task rather than from the runs: a head without the symbol's information
scores chance, 1/V, with a standard deviation of sqrt(p (1 - p) / 1024) = 0.0135 on 1024 test
sequences, so 0.25 + 5 sigma = 0.32 bounds it. The memory that reaches is asked for 0.9: the task
is noiseless, so a model that uses the symbol's token gets near 1, and 0.9 is far from both the
bound and 1. Measured while writing this (1 thread, 300 updates, seeds 0-3): M = 7 at k = 6
recalled 1.000 at each seed; M = 6 scored 0.233, 0.256, 0.250, 0.275.
"""

import pytest
import torch

from minidreamer.transformer.core import TransformerConfig, TransformerDynamics

V, TEST = 4, 1024


def recall_accuracy(memory_length: int, k: int, seed: int, steps: int = 300) -> float:
    torch.manual_seed(seed)
    config = TransformerConfig(layers=1, heads=2, head_size=16, inner=64, dropout=0.0,
                               memory_length=memory_length, position_buckets=8,
                               position_max_distance=16, stoch_vars=1, stoch_classes=2, hidden=8)
    core = TransformerDynamics(config, embed_size=4, action_size=V)
    head = torch.nn.Linear(config.deter_size, V)
    opt = torch.optim.Adam([*core.parameters(), *head.parameters()], lr=3e-3)
    T = k + 2

    def batch(n, generator=None):
        symbol = torch.randint(0, V, (n,), generator=generator)
        action = torch.zeros(n, T, V)
        action[torch.arange(n), 0, symbol] = 1.0  # the symbol, at step 0 only
        z = torch.zeros(n, T, 1, 2)
        z[..., 0] = 1.0  # a constant latent: it carries nothing
        first = torch.zeros(n, T, dtype=torch.bool)
        first[:, 0] = True
        return symbol, core.sequence(z, z, action, first).deter[:, -1]  # h of the last step

    for _ in range(steps):
        symbol, h = batch(64)
        loss = torch.nn.functional.cross_entropy(head(h), symbol)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        symbol, h = batch(TEST, torch.Generator().manual_seed(10_000 + seed))
        return float((head(h).argmax(-1) == symbol).float().mean())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recall_needs_a_memory_that_reaches_the_token(seed):
    k = 6
    sigma = (1 / V * (1 - 1 / V) / TEST) ** 0.5
    reaches, short = recall_accuracy(k + 1, k, seed), recall_accuracy(k, k, seed)
    assert reaches >= 0.9, f"M = {k + 1} should recall a token {k} steps back: {reaches:.3f}"
    assert short <= 1 / V + 5 * sigma, f"M = {k} cannot see the token, yet scored {short:.3f}"
