"""Dream steps per second against real-game steps per second (World Models, notebook 01).

Run: ``python benchmarks/dream.py [--preset small]`` (about a minute). Measured in one run:

* the real game alone: VizDoom Take Cover at 64x64, random actions;
* the real game as the controller plays it: each frame through V, M advanced each step;
* the batched dream: ``dream_returns`` with the preset's population x dreams in one LSTM batch,
  random controllers, counting every dream step taken; again under bf16 autocast.

The networks are untrained (timing does not depend on the weights), except that the dream's done
head is biased so dreams run long enough to time.
"""

import argparse
import os
import platform
import time

import numpy as np
import torch

from minidreamer import machine, presets
from minidreamer.worldmodels import pipeline as W
from minidreamer.worldmodels.controller import input_size
from minidreamer.worldmodels.dream import LatentGameEnv, dream_returns
from minidreamer.worldmodels.mdnrnn import MDNRNN
from minidreamer.worldmodels.vae import VAE


def real_steps_per_second(env, seconds: float, act) -> float:
    env.reset(seed=0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, term, trunc, _ = env.step(act(steps))
        steps += 1
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - start)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--preset", default="small")
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    run = presets.load_preset(args.preset).worldmodels
    torch.manual_seed(0)
    vae, rnn = VAE(run.vae).eval(), MDNRNN(run.rnn, run.vae.z_size, 3).eval()
    with torch.no_grad():
        rnn.head.bias[0] = -8.0  # a done probability of ~3e-4 a step: long dreams
    rng = np.random.default_rng(0)
    actions = rng.integers(3, size=100_000)

    game = W.make_game(run)
    raw = real_steps_per_second(game, args.seconds, lambda t: int(actions[t % len(actions)]))
    seen = real_steps_per_second(LatentGameEnv(W.make_game(run), vae, rnn), args.seconds,
                                 lambda t: int(actions[t % len(actions)]))
    config = run.controller
    n = input_size(config, run.vae.z_size, run.rnn.hidden) + 1
    params = rng.normal(0, 0.1, (config.popsize, n))
    starts = (torch.randn(16, run.vae.z_size), torch.zeros(16, run.vae.z_size))
    dream_returns(rnn, config, params[:2], 2, starts)  # warm-up
    start = time.perf_counter()
    steps = dream_returns(rnn, config, params, config.dreams, starts).sum()
    dream = steps / (time.perf_counter() - start)
    # the same dreams under bf16 autocast, which the library does not use for them (dream.py's
    # NOTE(precision)): how much it would buy, measured before deciding
    with machine.autocast(torch.bfloat16, "cpu"):
        dream_returns(rnn, config, params[:2], 2, starts)  # warm-up
        start = time.perf_counter()
        steps16 = dream_returns(rnn, config, params, config.dreams, starts).sum()
        dream16 = steps16 / (time.perf_counter() - start)

    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}, {torch.get_num_threads()} threads, preset {args.preset}")
    print(f"real game, random actions       {raw:10.0f} steps/s")
    print(f"real game through V and M       {seen:10.0f} steps/s")
    print(f"dream, {config.popsize} x {config.dreams} batched        {dream:10.0f} steps/s "
          f"({steps:.0f} steps)")
    print(f"dream / real game: {dream / raw:.0f}x (through V and M: {dream / seen:.0f}x)")
    print(f"the dream under bf16 autocast   {dream16:10.0f} steps/s "
          f"({dream16 / dream:.2f}x float32's; not used, see dream.py)")


if __name__ == "__main__":
    main()
