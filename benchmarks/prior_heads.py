"""What ``WorldModelConfig.prior_heads`` costs: one world-model update with it at 0 and at 1.

    python benchmarks/prior_heads.py [--updates 15]

The `small` preset's default agent (GRU core) on 32x32 frames, batch 16x16 of random data: the
two world models take their updates in turn (interleaved, so a change in the machine's speed
hits both), and the medians and their ratio are printed. Run it alone on the machine. No timing
is asserted anywhere.
"""

import argparse
import dataclasses
import statistics
import time

import torch
from gymnasium import spaces

from minidreamer import presets
from minidreamer.dreamer.agent import Dreamer
from minidreamer.dreamer.world_model import world_model_loss


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=15, help="timed updates per setting")
    args = parser.parse_args()
    config, run = presets.small().dreamer_for("minidreamer/Catch-v0")
    obs_space, action_space = spaces.Box(0, 255, (1, 32, 32), "uint8"), spaces.Discrete(3)
    agents = {}
    for weight in (0.0, 1.0):
        wm = dataclasses.replace(config.world_model, prior_heads=weight)
        torch.manual_seed(0)
        agents[weight] = Dreamer(dataclasses.replace(config, world_model=wm), obs_space,
                                 action_space)
    B, T, g = run.batch_size, run.seq_len, torch.Generator().manual_seed(0)
    batch = dict(obs=torch.randint(0, 255, (B, T, 1, 32, 32), dtype=torch.uint8, generator=g),
                 action=torch.eye(3)[torch.randint(0, 3, (B, T), generator=g)],
                 reward=torch.randn(B, T, generator=g),
                 is_first=torch.zeros(B, T, dtype=torch.bool),
                 is_terminal=torch.zeros(B, T, dtype=torch.bool))

    def update(agent):
        loss, _, _ = world_model_loss(agent.world_model, **batch)
        agent.wm_opt.zero_grad(set_to_none=True)
        loss.backward()
        agent.wm_opt.step()

    for agent in agents.values():  # warm-up
        for _ in range(3):
            update(agent)
    seconds = {weight: [] for weight in agents}
    for _ in range(args.updates):
        for weight, agent in agents.items():
            start = time.perf_counter()
            update(agent)
            seconds[weight].append(time.perf_counter() - start)
    median = {weight: statistics.median(s) for weight, s in seconds.items()}
    print(f"world-model update, small default agent (GRU), batch {B}x{T}, "
          f"{torch.get_num_threads()} threads: prior_heads 0 {median[0.0] * 1e3:.1f} ms, "
          f"1 {median[1.0] * 1e3:.1f} ms, ratio {median[1.0] / median[0.0]:.3f} "
          f"(medians of {args.updates}, interleaved)")


if __name__ == "__main__":
    main()
