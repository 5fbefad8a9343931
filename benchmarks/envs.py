"""Environment steps per second: the tiny games at 32x32, and MsPacman single and vectorised.

Run: ``python benchmarks/envs.py`` (about 40 s). Actions are drawn up front with numpy so the
timing is the environment's, not gymnasium's action sampler (Box.sample alone costs ~60 us).
"""

import os
import platform
import time

import gymnasium
import numpy as np

from minidreamer.envs.blackout import Blackout, RandomBlackout
from minidreamer.envs.make import make_env


def actions_for(space, n, rng):
    if isinstance(space, gymnasium.spaces.Discrete):
        return rng.integers(space.n, size=n).tolist()
    return list(rng.uniform(-1, 1, (n,) + space.shape).astype(np.float32))


def steps_per_second(env, seconds, batch=1):
    """Random-action env steps per second (counting ``batch`` steps per call for vector envs)."""
    rng = np.random.default_rng(0)
    space = env.single_action_space if batch > 1 else env.action_space
    actions = actions_for(space, 100_000, rng)
    env.reset(seed=0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for _ in range(200):
            if batch > 1:
                env.step(np.stack([actions[(steps + i) % len(actions)] for i in range(batch)]))
            else:
                _, _, term, trunc, _ = env.step(actions[steps % len(actions)])
                if term or trunc:
                    env.reset()
            steps += 1
    return steps * batch / (time.perf_counter() - start)


def main():
    print(f"cpu_count={os.cpu_count()}  {platform.processor() or platform.machine()}  "
          f"python {platform.python_version()}  gymnasium {gymnasium.__version__}")
    rows = [
        ("minidreamer/Catch-v0 (32x32)", lambda: make_env("minidreamer/Catch-v0", size=32)),
        ("minidreamer/Dodge-v0 (32x32)", lambda: make_env("minidreamer/Dodge-v0", size=32)),
        ("minidreamer/Road-v0 (32x32)", lambda: make_env("minidreamer/Road-v0", size=32)),
        ("Catch + RandomBlackout (32x32)",
         lambda: Blackout(make_env("minidreamer/Catch-v0", size=32), RandomBlackout(0.1, 1, 5))),
        ("ALE/MsPacman-v5 (64x64, repeat 4)", lambda: make_env("ALE/MsPacman-v5", size=64)),
    ]
    print(f"{'environment':<36}{'env steps/s':>14}")
    for name, make in rows:
        env = make()
        print(f"{name:<36}{steps_per_second(env, 3.0 if 'ALE' in name else 4.0):>14,.0f}")
        env.close()
    fns = [lambda: make_env("ALE/MsPacman-v5", size=64)] * 4
    for cls in (gymnasium.vector.SyncVectorEnv, gymnasium.vector.AsyncVectorEnv):
        env = cls(fns)  # autoreset: a finished sub-env restarts on its next step
        print(f"{'MsPacman x4 ' + cls.__name__:<36}{steps_per_second(env, 5.0, 4):>14,.0f}")
        env.close()
    print("(Atari steps are agent steps; each is 4 emulator frames.)")


if __name__ == "__main__":
    main()
