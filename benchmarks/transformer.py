"""Time the transformer dynamics core: imagination with its KV cache, and world-model updates.

    python benchmarks/transformer.py [--starts 32] [--horizon 10] [--updates 5]

Measured in one run on this machine:

* **imagination at M = 64**, [DwT]'s layer sizes (3 layers, 4 heads of 64, inner 1024), from
  states whose cache is full: ``imagine`` (one token per layer and step, attending to the cache)
  against recomputing, at every step, the core over the last M tokens from scratch (what a
  model without a cache pays; the test suite checks that the cached dream equals a from-scratch
  pass over the whole history);
* **one world-model update** (loss, backward, Adam) at the `small` preset's encoder, decoder and
  heads on 32x32 frames, with the GRU core and with the transformer core sized to roughly the
  same number of parameters, for segments of 16 and of 64 steps, in float32 and in bf16.

No timing is asserted anywhere; this prints what it measures.
"""

import argparse
import dataclasses
import os
import time

import numpy as np
import torch
import torch.nn.functional as F

from minidreamer import machine, presets
from minidreamer.blocks.categorical import OneHotCategorical
from minidreamer.dreamer.rssm import RSSMConfig
from minidreamer.dreamer.world_model import WorldModel, batch_to_torch, world_model_loss
from minidreamer.transformer.core import TransformerConfig, TransformerDynamics
from update import fake_batch  # benchmarks/update.py: a replay-shaped batch of random frames


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


@torch.no_grad()
def imagination(starts: int, horizon: int, M: int = 64):
    """Seconds per dream of ``horizon`` steps from ``starts`` states: cached vs recomputed."""
    config = TransformerConfig(memory_length=M, dropout=0.0)  # [DwT] sizes, [DV3] 32x32 latents
    A, E = 3, 512
    dyn = TransformerDynamics(config, E, A)
    S, V = config.stoch_vars, config.stoch_classes
    z = F.one_hot(torch.randint(0, V, (starts, M, S)), V).float()  # (N, M, S, V)
    actions = F.one_hot(torch.randint(0, A, (starts, M)), A).float()  # (N, M, A)
    no_reset = torch.zeros(starts, M, dtype=torch.bool)
    start = dyn.sequence(z, z, actions, no_reset).map(lambda x: x[:, -1])  # a full cache
    plan = F.one_hot(torch.randint(0, A, (horizon + 1, starts)), A).float()

    def cached():
        steps = iter(plan)
        return dyn.imagine(start, lambda s: next(steps), horizon)

    def recomputed():
        zs, acts, deters = z, actions, []
        for t in range(horizon):
            acts = torch.cat([acts[:, 1:], plan[t][:, None]], 1)  # the newest action last
            h = dyn.sequence(zs, zs, acts, no_reset).deter[:, -1]  # the whole window, again
            new = OneHotCategorical(dyn.prior_net(h).unflatten(-1, (S, V))).sample()
            zs = torch.cat([zs[:, 1:], new[:, None]], 1)  # (N, M, S, V), the oldest dropped
            deters.append(h)
        return deters

    return count(dyn), seconds(cached, 2), seconds(recomputed, 1)


def update_seconds(wm: WorldModel, data, updates: int,
                   dtype: torch.dtype = torch.float32) -> float:
    opt = torch.optim.Adam(wm.parameters(), 1e-4)

    def step():
        with machine.autocast(dtype, "cpu"):
            loss, _, _ = world_model_loss(wm, **data)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return seconds(step, updates)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=32, help="dreams imagined side by side")
    parser.add_argument("--horizon", type=int, default=10, help="imagined steps per dream")
    parser.add_argument("--updates", type=int, default=5, help="timed world-model updates")
    args = parser.parse_args()
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    print(f"machine: {os.cpu_count()} CPU cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads")

    params, cached, recomputed = imagination(args.starts, args.horizon)
    print(f"\nimagination, M = 64, {params / 1e6:.2f} M parameters, {args.starts} dreams x "
          f"{args.horizon} steps")
    print(f"  with the KV cache   {cached:7.3f} s")
    print(f"  recomputing         {recomputed:7.3f} s")
    print(f"  the cache is {recomputed / cached:.1f}x faster")

    config, run = presets.small().dreamer_for("minidreamer/Catch-v0")
    wm_config, A = config.world_model, 3
    obs_shape = (1, run.size, run.size)
    # The small preset's transformer core against a GRU core widened to about its size.
    gru = RSSMConfig(deter_size=288, stoch_vars=8, stoch_classes=8, hidden=288)
    cores = {"gru": WorldModel(wm_config, obs_shape, A, gru),
             "transformer": WorldModel(dataclasses.replace(wm_config, dynamics="transformer"),
                                       obs_shape, A, transformer=config.transformer)}
    print(f"\none world-model update, small preset heads, {run.size}x{run.size} frames")
    for name, wm in cores.items():
        print(f"  {name:12s} core {count(wm.dynamics) / 1e3:5.0f} k parameters, "
              f"world model {count(wm) / 1e3:5.0f} k")
    for B, T in [(run.batch_size, run.seq_len), (16, 64)]:
        data = batch_to_torch(fake_batch(B, T, run.size, A, rng))
        for dtype in (torch.float32, torch.bfloat16):
            times = {name: update_seconds(wm, data, args.updates, dtype)
                     for name, wm in cores.items()}
            print(f"  batch {B}x{T}, {machine.dtype_name(dtype):8s}: "
                  + ", ".join(f"{k} {v:.3f} s" for k, v in times.items())
                  + f"  (transformer / gru = {times['transformer'] / times['gru']:.2f})")


if __name__ == "__main__":
    main()
