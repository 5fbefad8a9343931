"""The capstone's helpers: the Pacman study's ablations, its evaluation protocol, and dreams.

The Pacman study [Pacman] trained DreamerV3 on ALE Pacman and tested three of its parts. Here
each test is a variant of one preset's run, named in ``ABLATIONS``:

    baseline        uniform replay, decoder on (DreamerV3's defaults)
    no_decoder      the image loss no longer shapes the latent (``WorldModelConfig.decoder``)
    episode_starts  replayed segments start only at an episode's first step (``RunConfig.replay``)
    with_eval       the evaluation episodes are stored and replayed as well

The study scored its agent by the mean of 3 episodes every 10 iterations. ``protocol_means``
draws many such 3-episode means from one set of 100 episodes, to show how far a single one can
land from the 100-episode mean.

References:
    [Pacman] Worajitwannakul, Prajapati, Worajitwannakul and Hossain, "RL Project Group 5:
             Pacman", University of Bath: DreamerV3 on Atari Pacman, Sec. 4.
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1.

Introduced in: notebooks/05_pacman.ipynb
"""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np
import torch

from minidreamer.dreamer.agent import AgentConfig, Dreamer
from minidreamer.dreamer.world_model import to_observation
from minidreamer.envs.make import make_env
from minidreamer.presets import PacmanRun
from minidreamer.studies import memory as experiments
from minidreamer.training.evaluate import evaluate
from minidreamer.training.loop import read_metrics
from minidreamer.training.run_config import RunConfig

# name -> (WorldModelConfig fields, RunConfig fields) that the variant changes
ABLATIONS = {
    "baseline": ({}, {}),
    "no_decoder": ({"decoder": False}, {}),
    "episode_starts": ({}, {"replay": "episode_starts"}),
    "with_eval": ({}, {"replay": "with_eval"}),
}


def ablation(config: AgentConfig, run: RunConfig, name: str) -> tuple[AgentConfig, RunConfig]:
    """The agent and run configs of the variant ``name`` of ``ABLATIONS``.

    Introduced in: notebooks/05_pacman.ipynb
    """
    if name not in ABLATIONS:
        raise ValueError(f"unknown ablation {name!r}; valid ones are: {', '.join(ABLATIONS)}")
    wm_fields, run_fields = ABLATIONS[name]
    world_model = dataclasses.replace(config.world_model, **wm_fields)
    return (dataclasses.replace(config, world_model=world_model),
            dataclasses.replace(run, **run_fields))


def ablation_run(run: RunConfig, pacman: PacmanRun) -> RunConfig:
    """The preset's Atari run cut to the ablations' budget: every variant is trained so.

    The replay holds 3x the budget: no variant's training streams overwrite anything, and
    ``with_eval``'s stream (one share of 5) keeps the latest evaluation episodes.

    Introduced in: notebooks/05_pacman.ipynb
    """
    steps = pacman.ablation_steps
    return dataclasses.replace(run, steps=steps, prefill=pacman.ablation_prefill,
                               eval_every=pacman.ablation_eval_every, checkpoint_every=steps,
                               replay_capacity=min(run.replay_capacity, 3 * steps))


def run_ablations(config: AgentConfig, run: RunConfig, out_dir: str, names=tuple(ABLATIONS),
                  episodes: int = 10, progress: bool = True) -> list[dict]:
    """Train (or resume, or load) one run per variant in ``out_dir/<name>``; a row for each.

    Each row: the run's steps, updates and minutes, the return over ``episodes`` sampled
    episodes after training, and the world model's reward and image losses averaged over the
    last two evaluation rows of its metrics (the image loss of ``no_decoder`` is that of a
    decoder trained on detached features, a probe).

    Introduced in: notebooks/05_pacman.ipynb
    """
    rows = []
    for name in names:
        variant, variant_run = ablation(config, run, name)
        folder = os.path.join(out_dir, name)
        t0 = time.time()
        agent, summary = experiments.train(variant, variant_run, folder, progress=progress)
        returns = evaluate(agent, variant_run, episodes, greedy=False, trained_steps=run.steps)
        metrics = read_metrics(folder)
        rows.append({"variant": name, "steps": summary["steps"], "updates": summary["updates"],
                     "train_minutes": summary["seconds"] / 60, "episodes": len(returns),
                     "return_mean": float(returns.mean()), "return_std": float(returns.std()),
                     "loss_reward": float(np.nanmean(metrics["loss_reward"][-2:])),
                     "loss_image": float(np.nanmean(metrics["loss_image"][-2:])),
                     "this_call_s": time.time() - t0})
    return rows


def protocol_means(returns: np.ndarray, k: int = 3, draws: int = 2000,
                   seed: int = 0) -> np.ndarray:
    """``draws`` means of ``k`` episodes picked without replacement from ``returns``.

    The [Pacman] protocol reported such a mean (k = 3) every 10 iterations; the spread of these
    draws is the noise of one reported point, whatever the agent learnt.

    Introduced in: notebooks/05_pacman.ipynb
    """
    returns = np.asarray(returns, float)
    if not 1 <= k <= len(returns):
        raise ValueError(f"k must be between 1 and the number of returns ({len(returns)}), "
                         f"got {k}")
    rng = np.random.default_rng(seed)
    picks = np.stack([rng.choice(len(returns), k, replace=False) for _ in range(draws)])
    return returns[picks].mean(1)


@torch.no_grad()
def play(agent: Dreamer, run: RunConfig, seed: int, max_steps: int = 10_000,
         greedy: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """One episode of the agent in ``run``'s env: its observations ``(T, C, H, W)`` and rewards.

    Introduced in: notebooks/05_pacman.ipynb
    """
    env = make_env(run.env_id, size=run.size, **run.kwargs_of(0))
    obs, _ = env.reset(seed=seed)
    agent.reset_state()
    frames, rewards, first = [obs], [], True
    for _ in range(max_steps):
        action = agent.act(obs[None], np.array([first]), greedy)[0]
        obs, reward, terminated, truncated, _ = env.step(action)
        frames.append(obs)
        rewards.append(float(reward))
        first = False
        if terminated or truncated:
            break
    env.close()
    agent.reset_state()
    return np.stack(frames), np.array(rewards)


@torch.no_grad()
def dream_from_real(agent: Dreamer, run: RunConfig, seed: int, context: int,
                    horizon: int) -> dict[str, np.ndarray]:
    """The agent plays ``context`` real steps, then dreams ``horizon`` steps with its policy.

    The dream's actions are then played in the real env from the same point, so the two can be
    put side by side. The real game is not deterministic (sticky actions, [ALE]), so even a
    perfect model would drift from it after a while.

    Returns ``imagined`` and ``real`` frames ``(H + 1, C, H', W')``, and the predicted and real
    rewards ``(H,)``.

    Introduced in: notebooks/05_pacman.ipynb
    """
    env = make_env(run.env_id, size=run.size, **run.kwargs_of(0))
    wm, ac = agent.world_model, agent.actor_critic
    obs, _ = env.reset(seed=seed)
    agent.reset_state()
    action = agent.act(obs[None], np.array([True]))[0]
    for _ in range(context):  # filter real frames: the state the dream starts from
        obs, *_ = env.step(action)
        action = agent.act(obs[None], np.array([False]))[0]
    states, actions = wm.dynamics.imagine(agent.state, ac.policy, horizon)
    feat = states.features()[0]  # (H + 1, F)
    imagined = to_observation(wm, wm.decode(feat)).cpu().numpy()
    predicted = wm.reward(feat).cpu().numpy()[1:]
    real, rewards = [obs], []
    for a in actions[0, :-1]:  # the dream's own actions (its last one is never taken)
        env_action = int(a.argmax()) if agent.discrete else a.cpu().numpy()
        obs, reward, terminated, truncated, _ = env.step(env_action)
        real.append(obs)
        rewards.append(float(reward))
        if terminated or truncated:
            break
    env.close()
    agent.reset_state()
    return {"imagined": imagined, "real": np.stack(real), "predicted_reward": predicted,
            "real_reward": np.array(rewards)}
