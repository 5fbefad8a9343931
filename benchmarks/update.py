"""Time one full Dreamer update (world model + actor + critic) in float32 and bf16, side by side.

    python benchmarks/update.py [--updates 7] [--skip-large] [--compile]

Sizes, each measured in both precisions in one run on this machine (bf16 only where this CPU or
GPU runs it; the column says what ``machine.precision("auto")`` picks here):

* the `small` preset's Catch agent on 32x32 frames, batch 16x16;
* the sizes of a widely used PyTorch port of DreamerV3 (batch 16x64, 32x32 latents, 256 units,
  CNN depth 16, horizon 15), for a comparison at equal sizes.

With ``--compile`` each precision gets a second column with the actor-critic's losses through
``torch.compile`` (``Dreamer(compile=True)``), and the seconds its first update took (the compile,
cold or from the on-disk cache, whichever this run found). Each part is timed call by call after a
warm-up; the median is printed with the range. At the
port's sizes it also prints the update's arithmetic (GFLOP of matrix products and convs, counted
by ``torch.utils.flop_counter``) and the time that arithmetic alone takes at this machine's best
matmul rate in each precision: a floor no implementation of the same update reaches here.

No timing is asserted anywhere; this prints what it measures.
"""

import argparse
import os
import platform
import statistics
import time

import numpy as np
import torch
from gymnasium import spaces

from minidreamer import machine, presets
from minidreamer.dreamer.actor_critic import ActorCriticConfig
from minidreamer.dreamer.agent import AgentConfig, Dreamer
from minidreamer.dreamer.rssm import RSSMConfig
from minidreamer.dreamer.world_model import WorldModelConfig, batch_to_torch, world_model_loss

PORT = AgentConfig(WorldModelConfig(cnn_depth=16, mlp_units=256),
                   RSSMConfig(deter_size=256, stoch_vars=32, stoch_classes=32, hidden=256),
                   ActorCriticConfig(units=256, imag_horizon=15))


def fake_batch(B, T, size, A, rng):
    """A replay-shaped batch of random frames (the cost does not depend on the pixels)."""
    is_first = np.zeros((B, T), bool)
    is_first[:, 0] = True
    return {"obs": rng.integers(0, 256, (B, T, 1, size, size), dtype=np.uint8),
            "action": np.eye(A, dtype=np.float32)[rng.integers(0, A, (B, T))],
            "reward": rng.normal(size=(B, T)).astype(np.float32), "is_first": is_first,
            "is_terminal": np.zeros((B, T), bool)}


def sync():
    """Wait for the GPU's queued work (a CUDA call returns before it is done)."""
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def per_call(fn, calls: int) -> list[float]:
    """Seconds of each of ``calls`` calls of ``fn``, after one warm-up call."""
    fn()
    times = []
    for _ in range(calls):
        sync()
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return times


def time_parts(agent: Dreamer, batch, calls: int) -> dict[str, list[float]]:
    """Per-call seconds of the world-model step, the actor-critic step, and the full update."""
    wm, ac = agent.world_model, agent.actor_critic
    data = batch_to_torch(batch, agent.device)
    dtype = agent.dtype

    def wm_step():
        with machine.autocast(dtype, agent.device):
            loss, _, post = world_model_loss(wm, **data)
        agent.wm_opt.zero_grad(set_to_none=True)
        loss.backward()
        agent.wm_opt.step()
        return post.map(lambda x: x.detach().flatten(0, 1))

    start_states = wm_step()
    cont = torch.ones(len(start_states.deter), device=agent.device)
    return {"world model": per_call(wm_step, calls),
            "actor-critic": per_call(lambda: ac.update(wm, start_states, cont, dtype), calls),
            "full update": per_call(lambda: agent.train_step(batch), calls)}


def matmul_rate(dtype: torch.dtype, n: int = 2048, reps: int = 5) -> float:
    """FLOP/s of an n x n x n matrix product in ``dtype`` (the best of ``reps``)."""
    a, b = (torch.randn(n, n, device=machine.device()).to(dtype) for _ in range(2))
    a @ b
    best = min(per_call(lambda: a @ b, reps))
    return 2 * n**3 / best


def update_flops(agent: Dreamer, batch) -> float:
    """FLOPs of one full update: matrix products and convolutions, forward and backward."""
    from torch.utils.flop_counter import FlopCounterMode
    counter = FlopCounterMode(display=False)
    with counter:
        agent.train_step(batch)
    return counter.get_total_flops()


def precisions() -> list[str]:
    """float32, and bfloat16 where this machine (its GPU, if PyTorch sees one) runs bf16."""
    if machine.device().type == "cuda":
        return ["float32"] + (["bfloat16"] if torch.cuda.is_bf16_supported() else [])
    return ["float32"] + (["bfloat16"] if machine.bf16_speedup("cpu") > 0 else [])


def report(label, config, obs_size, B, T, calls, rng, floor=False, compile=False):
    batch = fake_batch(B, T, obs_size, 3, rng)
    obs = spaces.Box(0, 255, (1, obs_size, obs_size), np.uint8)
    results, first = {}, {}
    for name in precisions():
        for comp in (False, True) if compile else (False,):
            torch.manual_seed(0)
            agent = Dreamer(config, obs, spaces.Discrete(3), precision=name, compile=comp)
            key = name + (" compiled" if comp else "")
            if comp:  # the first update compiles: timed on its own
                t0 = time.perf_counter()
                agent.train_step(batch)
                first[key] = time.perf_counter() - t0
            results[key] = time_parts(agent, batch, calls)
    names = list(results)
    rows, width, dev = B * T, config.actor_critic.units, machine.device()
    auto = machine.dtype_name(machine.precision("auto", dev, rows, width))
    probe = (f"auto's probe ({rows} x {width} block): bf16 "
             f"{machine.bf16_speedup('cpu', rows, width):.2f}x" if dev.type == "cpu" else
             f"on {torch.cuda.get_device_name()}")
    print(f"\n{label}: batch {B}x{T}, {obs_size}x{obs_size} frames; median s [min-max] of "
          f"{calls} calls; {probe} -> auto: {auto}")
    print("  part          " + "".join(f"{n:>24s}" for n in names))
    for part in results[names[0]]:
        cells = []
        for n in names:
            t = results[n][part]
            cells.append(f"{statistics.median(t):7.3f} [{min(t):.3f}-{max(t):.3f}]")
        print(f"  {part:14s}" + "".join(f"{c:>24s}" for c in cells))
    full = {n: statistics.median(results[n]["full update"]) for n in names}
    if "bfloat16" in full:
        print(f"  bf16 / fp32 full update: {full['float32'] / full['bfloat16']:.2f}x faster")
    for key, seconds in first.items():
        plain = key.removesuffix(" compiled")
        saved = full[plain] - full[key]
        pays = f"it pays after {seconds / saved:.0f} updates" if saved > 0 else "it never pays"
        print(f"  {key}: {full[plain] / full[key]:.2f}x faster than {plain}; its first update "
              f"(the compile) took {seconds:.1f} s: {pays}")
    if floor:
        torch.manual_seed(0)  # a plain agent: the flop counter does not see into compiled code
        flops = update_flops(Dreamer(config, obs, spaces.Discrete(3), compile=False), batch)
        print(f"  arithmetic: {flops / 1e9:.0f} GFLOP per update")
        for n in names:
            rate = matmul_rate(getattr(torch, n.removesuffix(" compiled")))
            print(f"  {n:9s} floor at {rate / 1e9:5.0f} GFLOP/s (2048^3 matmul here): "
                  f"{flops / rate:.2f} s; the update is {full[n] / (flops / rate):.1f}x that")
    return full


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=7, help="timed calls per part")
    parser.add_argument("--skip-large", action="store_true", help="only the small sizes")
    parser.add_argument("--compile", action="store_true",
                        help="also time the actor-critic's losses through torch.compile")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, "
          f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    config, run = presets.small().dreamer_for("minidreamer/Catch-v0")
    report("small preset (Catch agent)", config, run.size, run.batch_size, run.seq_len,
           args.updates, rng, compile=args.compile)
    if args.skip_large:
        return
    for size, theirs in [(32, "3.0-3.5 s"), (64, "4.0-5.0 s")]:
        full = report("port sizes", PORT, size, 16, 64, max(3, args.updates // 2), rng,
                      floor=True, compile=args.compile)
        print(f"  the port at these sizes: {theirs} per update (minidreamer: "
              + ", ".join(f"{n} {t:.2f} s" for n, t in full.items()) + ")")


if __name__ == "__main__":
    main()
