"""Score an agent: whole episodes in envs of its own, its training state kept aside.

Introduced in: notebooks/03_dreamer.ipynb
"""

from __future__ import annotations

import numpy as np
import torch

from minidreamer.dreamer.agent import Dreamer
from minidreamer.envs.spaces import encode_action
from minidreamer.training.replay import Replay
from minidreamer.training.run_config import RunConfig, make_envs, observed_flags


@torch.no_grad()
def evaluate(agent: Dreamer, run: RunConfig, episodes: int, greedy: bool,
             seed: int = 10_000, trained_steps: int = 0,
             replay: Replay | None = None) -> np.ndarray:
    """Returns of ``episodes`` whole episodes, played by ``min(episodes, 10)`` envs at once.

    Each env plays a fixed share of the episodes, so short episodes are not over-counted. The
    agent's training state is kept aside and restored. Blackouts, if the run has them, are on,
    at the schedule's level after ``trained_steps``. With a ``replay`` that stores evaluation
    episodes (``run.replay == "with_eval"``), each scored episode is written to its eval stream.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    n = min(episodes, 10)
    quota = [episodes // n + (i < episodes % n) for i in range(n)]
    envs = make_envs(run, n, trained_steps)
    space = envs.single_action_space
    keep = replay is not None and replay.config.include_eval
    saved = agent.state, agent.prev_action
    agent.reset_state()
    obs, info = envs.reset(seed=seed)
    first, done, running = np.ones(n, bool), np.zeros(n, bool), np.zeros(n)
    reward, terminal = np.zeros(n, np.float32), np.zeros(n, bool)
    results: list[list[float]] = [[] for _ in range(n)]
    episode = [[] for _ in range(n)]  # with keep: each env's steps since its episode began
    scored = np.zeros(n, bool)  # with keep: stored once the scored episode's last frame is in

    def record(action, observed):  # one row per env, in the storage convention of training
        for i in range(n):
            if first[i]:
                episode[i] = []  # an episode that was never scored is dropped
            row = {"obs": obs[i], "action": encode_action(space, action[i]), "reward": reward[i],
                   "is_first": first[i], "is_terminal": terminal[i]}
            episode[i].append(row if observed is None else {**row, "observed": observed[i]})
            if scored[i]:
                for step in episode[i]:
                    replay.add_eval(**{k: np.asarray(v)[None] for k, v in step.items()})
                episode[i], scored[i] = [], False

    while any(len(r) < q for r, q in zip(results, quota)):
        observed = observed_flags(run, info, n)
        action = agent.act(obs, first, greedy, observed=observed)
        if keep:
            record(action, observed)
        obs, reward, terminated, truncated, info = envs.step(action)
        reward, terminal = reward.astype(np.float32), terminated
        running += reward
        # as in training: the frame after an episode's last one is the reset frame, the first
        first, done = done, terminated | truncated
        for i in np.flatnonzero(done):
            if len(results[i]) < quota[i]:
                results[i].append(running[i])
                scored[i] = keep
            running[i] = 0.0
    if scored.any():  # the last episodes' final frames
        observed = observed_flags(run, info, n)
        record(agent.act(obs, first, greedy, observed=observed), observed)
    envs.close()
    agent.state, agent.prev_action = saved
    return np.array([r for rs in results for r in rs])
