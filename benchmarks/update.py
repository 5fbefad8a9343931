"""Time one full Dreamer update (world model + actor + critic), split into its parts.

    python benchmarks/update.py [--updates 5] [--skip-large]

Two sizes, measured in one run on this machine:

* the `small` preset's agent on 32x32 Catch frames, batch 16x16;
* the sizes at which a widely used PyTorch port of DreamerV3 was timed on these 2-core machines
  (batch 16x64, 32x32 latents, 256 units, CNN depth 16, horizon 15): about 3.5 s per update at
  32x32 images and 4.3-5.0 s at 64x64 (figures from the issue tracker, not rerun here).

At the port's sizes it also prints the update's arithmetic (GFLOP of matrix products and convs)
and the time that arithmetic alone would take at this machine's best matmul rate: a floor that no
implementation of the same update reaches on these cores.

No timing is asserted anywhere; this prints what it measures.
"""

import argparse
import os
import time

import numpy as np
import torch
from gymnasium import spaces

from minidreamer import presets
from minidreamer.actor_critic import ActorCriticConfig
from minidreamer.agent import AgentConfig, Dreamer
from minidreamer.rssm import RSSMConfig
from minidreamer.train import batch_to_torch
from minidreamer.world_model import WorldModelConfig, world_model_loss


def fake_batch(B, T, size, A, rng):
    """A replay-shaped batch of random frames (the cost does not depend on the pixels)."""
    is_first = np.zeros((B, T), bool)
    is_first[:, 0] = True
    return {"obs": rng.integers(0, 256, (B, T, 1, size, size), dtype=np.uint8),
            "action": np.eye(A, dtype=np.float32)[rng.integers(0, A, (B, T))],
            "reward": rng.normal(size=(B, T)).astype(np.float32), "is_first": is_first,
            "is_terminal": np.zeros((B, T), bool)}


def time_parts(agent: Dreamer, batch, updates: int) -> dict[str, float]:
    """Seconds per update of the world-model step, the actor-critic step, and both."""
    wm, ac = agent.world_model, agent.actor_critic
    data = batch_to_torch(batch)

    def wm_step():
        loss, _, post = world_model_loss(wm, **data)
        agent.wm_opt.zero_grad(set_to_none=True)
        loss.backward()
        agent.wm_opt.step()
        return post.map(lambda x: x.detach().flatten(0, 1))

    start_states = wm_step()
    cont = torch.ones(len(start_states.deter))
    out = {}
    for name, fn in [("world model", wm_step),
                     ("actor-critic", lambda: ac.update(wm, start_states, cont)),
                     ("full update", lambda: agent.train_step(batch))]:
        fn()  # warm-up
        t0 = time.perf_counter()
        for _ in range(updates):
            fn()
        out[name] = (time.perf_counter() - t0) / updates
    return out


def arithmetic_floor(agent, batch) -> tuple[float, float]:
    """FLOPs of one full update (matrix products and convolutions, forward and backward, counted
    by ``torch.utils.flop_counter``) and the fastest this machine could do them: at the rate of
    one large (2048 x 2048) matrix product, the best case for these cores."""
    from torch.utils.flop_counter import FlopCounterMode
    counter = FlopCounterMode(display=False)
    with counter:
        agent.train_step(batch)
    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    a @ b  # warm-up
    t0 = time.perf_counter()
    for _ in range(10):
        a @ b
    rate = 10 * 2 * 2048**3 / (time.perf_counter() - t0)
    return counter.get_total_flops(), rate


def report(label, agent, B, T, size, updates, rng):
    parts = time_parts(agent, fake_batch(B, T, size, 3, rng), updates)
    print(f"\n{label}: batch {B}x{T}, {size}x{size} frames")
    for name, seconds in parts.items():
        print(f"  {name:14s} {seconds:7.3f} s")
    print(f"  replayed steps per second: {B * T / parts['full update']:.0f}")
    return parts


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=5, help="timed updates per part")
    parser.add_argument("--skip-large", action="store_true", help="only the small sizes")
    args = parser.parse_args()
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    print(f"machine: {os.cpu_count()} CPU cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads")
    config, run = presets.small().dreamer_for("minidreamer/Catch-v0")
    obs = spaces.Box(0, 255, (1, run.size, run.size), np.uint8)
    agent = Dreamer(config, obs, spaces.Discrete(3))
    report("small preset", agent, run.batch_size, run.seq_len, run.size, args.updates, rng)
    if args.skip_large:
        return
    port = AgentConfig(WorldModelConfig(cnn_depth=16, mlp_units=256),
                       RSSMConfig(deter_size=256, stoch_vars=32, stoch_classes=32, hidden=256),
                       ActorCriticConfig(units=256, imag_horizon=15))
    for size, theirs in [(32, "about 3.5 s"), (64, "4.3-5.0 s")]:
        obs = spaces.Box(0, 255, (1, size, size), np.uint8)
        agent = Dreamer(port, obs, spaces.Discrete(3))
        parts = report("port sizes", agent, 16, 64, size, max(1, args.updates // 2), rng)
        print(f"  the port at these sizes: {theirs} per update "
              f"(minidreamer: {parts['full update']:.2f} s)")
        flops, rate = arithmetic_floor(agent, fake_batch(16, 64, size, 3, rng))
        print(f"  arithmetic: {flops / 1e9:.0f} GFLOP per update; at {rate / 1e9:.0f} GFLOP/s (a "
              f"2048^3 matmul here) that alone takes {flops / rate:.2f} s")


if __name__ == "__main__":
    main()
