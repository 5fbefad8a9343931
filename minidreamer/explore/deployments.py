"""Reward-free deployments, and tasks solved zero-shot inside the world model they built.

The deployment-efficient setting [CASCADE Sec. 2]: the agent may change its policies only
between deployments. Each deployment, the frozen explorers (or random play) collect a fixed
number of reward-free env steps; then, offline, the world model, the ensemble and the
explorers are retrained on all the data so far. After each deployment we measure what the data
are worth:

* **coverage**: the share of the grid's free cells that the replay has visited;
* **model error**: the world model's open-loop error on held-out trajectories that start from
  every free cell (frames predicted from the actions alone after one real frame);
* **zero-shot return** of each task: the collected frames are labelled with the task's reward
  (``rooms.task_reward``), a reward head is fitted to them offline, a fresh actor-critic learns
  in the model with that head, and only then is it scored in the real env, for the first time.
  No real step with a task's reward is taken before its evaluation.

References:
    [CASCADE] Xu et al., "Learning General World Models in a Handful of Reward-Free
              Deployments", NeurIPS 2022, arXiv:2210.12719 (Algorithm 1; the zero-shot test).
    [P2E]     Sekar et al., "Planning to Explore via Self-Supervised World Models", ICML 2020.

Introduced in: notebooks/07_explore.ipynb
"""

from __future__ import annotations

import contextlib
import dataclasses

import numpy as np
import torch
from torch import nn

from minidreamer.blocks.distributions import symlog, twohot_bins, twohot_loss, twohot_mean
from minidreamer.blocks.nn import MLP
from minidreamer.dreamer.actor_critic import ActorCritic
from minidreamer.dreamer.agent import Dreamer
from minidreamer.dreamer.imagine import open_loop
from minidreamer.dreamer.world_model import batch_to_torch
from minidreamer.envs.make import make_env
from minidreamer.envs.spaces import action_size, encode_action
from minidreamer.explore import rooms
from minidreamer.explore.ensemble import ExploreConfig, WithReward
from minidreamer.explore.population import Population
from minidreamer.training.collect import collect
from minidreamer.training.replay import Replay, ReplayConfig

ENV_ID = "minidreamer.explore.rooms:FourRooms-v0"
# the four methods of the experiment: random play, then ExploreConfig changes (None: random)
METHODS = {"random": None, "plan2explore": {"population": 1, "cascade": 0.0},
           "population": {"cascade": 0.0}, "cascade": {}}


def method_config(explore: ExploreConfig, method: str) -> ExploreConfig | None:
    """The preset's ``explore`` config as ``method`` uses it (None for random play).

    ``population`` keeps the preset's N without the diversity term; ``cascade`` keeps both.

    Introduced in: notebooks/07_explore.ipynb
    """
    if method not in METHODS:
        raise ValueError(f"method {method!r} is not one of {list(METHODS)}")
    changes = METHODS[method]
    return None if changes is None else dataclasses.replace(explore, **changes)


@contextlib.contextmanager
def acting_with(agent: Dreamer, actor_critic: ActorCritic):
    """``agent.act`` with another actor-critic's policy (an explorer's, a task's), for a while.

    Introduced in: notebooks/07_explore.ipynb
    """
    saved = agent.actor_critic
    agent.actor_critic = actor_critic
    agent.reset_state()
    try:
        yield agent
    finally:
        agent.actor_critic = saved
        agent.reset_state()


def deploy(agent: Dreamer, population: Population | None, env, replay: Replay, steps: int,
           seed: int) -> list[list[np.ndarray]]:
    """One deployment: ``steps`` reward-free env steps, split evenly over the explorers (random
    play when ``population`` is None). Nothing is trained here: the policies are frozen.

    Returns, per explorer (one for random play), the agent's cells ``(n, 2)`` along each of its
    episodes, read off the frames it added to ``replay``'s first stream.

    Introduced in: notebooks/07_explore.ipynb
    """
    players = [None] if population is None else list(population.explorers)
    paths = []
    for i, explorer in enumerate(players):
        first = int(replay.filled[0]) if replay.data else 0
        share = steps // len(players) + (i < steps % len(players))
        with contextlib.nullcontext() if explorer is None else acting_with(agent, explorer):
            def policy(obs, first):
                return agent.act(obs[None], np.array([first]))[0]
            collect(env, replay, share, None if explorer is None else policy,
                    seed=seed + 7919 * i, progress=False)
        added = slice(first, int(replay.filled[0]))
        cells, starts = rooms.cell_of(replay.data["obs"][0][added]), replay.data["is_first"][0][
            added]
        paths.append(np.split(cells, np.flatnonzero(starts)[1:]))
    return paths


def train_offline(agent: Dreamer, population: Population | None, replay: Replay, updates: int,
                  batch_size: int, seq_len: int, rng: np.random.Generator) -> dict:
    """``updates`` steps of the world model, then the ensemble and explorers, on all the data.

    Introduced in: notebooks/07_explore.ipynb
    """
    metrics = {}
    for _ in range(updates):
        terms, post, start, start_cont = agent.world_model_step(
            replay.sample(batch_size, seq_len, rng))
        metrics = {k: float(v.detach()) for k, v in terms.items()}
        if population is not None:
            metrics.update(population.update(agent.world_model, start, start_cont, post,
                                             agent.dtype))
    return metrics


def coverage(replay: Replay) -> float:
    """The share of the grid's free cells that some replayed frame shows the agent on.

    Introduced in: notebooks/07_explore.ipynb
    """
    frames = np.concatenate([obs[:filled] for obs, filled in
                             zip(replay.data["obs"], replay.filled)])
    seen = {tuple(int(x) for x in cell) for cell in rooms.cell_of(frames)}
    return len(seen) / len(rooms.free_cells())


def heldout(length: int, seed: int) -> dict[str, np.ndarray]:
    """One random trajectory of ``length`` steps from every free cell: the held-out set.

    Shapes: obs ``(53, length + 1, 3, 32, 32)``, action ``(53, length + 1, 4)`` (the action
    taken *before* each frame, zero at the first), is_first ``(53, length + 1)``.

    Introduced in: notebooks/07_explore.ipynb
    """
    env, rng = make_env(ENV_ID), np.random.default_rng(seed)
    obs, action = [], []
    for cell in rooms.free_cells():
        o, _ = env.reset(seed=seed, options={"start": cell})
        frames, actions = [o], [np.zeros(4, np.float32)]
        for _ in range(length):
            a = int(rng.integers(4))
            frames.append(env.step(a)[0])
            actions.append(encode_action(env.action_space, a))
        obs.append(frames)
        action.append(actions)
    is_first = np.zeros((len(obs), length + 1), bool)
    is_first[:, 0] = True
    return {"obs": np.array(obs), "action": np.array(action), "is_first": is_first}


@torch.no_grad()
def model_error(agent: Dreamer, held: dict[str, np.ndarray]) -> float:
    """Mean squared error per pixel (in [0, 1] units) of the frames the model predicts from one
    real frame and the actions, over the held-out set.

    Introduced in: notebooks/07_explore.ipynb
    """
    wm = agent.world_model
    data = {k: torch.as_tensor(v, device=agent.device) for k, v in held.items()}
    frames, _ = open_loop(wm, data["obs"], data["action"].float(), data["is_first"], 1)
    truth = wm.preprocess(data["obs"][:, 1:])
    return float((frames - truth).pow(2).mean())


class TaskReward(nn.Module):
    """A task's reward head, fitted offline to relabelled replay: two-hot over symlog rewards,
    the world model's own kind of head [DV3].

    Introduced in: notebooks/07_explore.ipynb
    """

    def __init__(self, feature_size: int, units: int, layers: int, num_bins: int, lr: float):
        super().__init__()
        self.net = MLP(feature_size, num_bins, units, layers)
        nn.init.zeros_(self.net.net[-1].weight)  # [DV3]: the first prediction is 0
        nn.init.zeros_(self.net.net[-1].bias)
        self.register_buffer("bins", twohot_bins(num_bins), persistent=False)
        self.opt = torch.optim.Adam(self.net.parameters(), lr, eps=1e-8)

    def forward(self, features) -> torch.Tensor:
        return twohot_mean(self.net(features), self.bins)

    def update(self, features: torch.Tensor, reward: torch.Tensor) -> float:
        loss = twohot_loss(self.net(features.detach()), symlog(reward), self.bins).mean()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return float(loss.detach())


@torch.no_grad()
def posteriors(agent: Dreamer, batch: dict[str, np.ndarray]):
    """The world model's posteriors of a replayed batch, without training anything.

    Introduced in: notebooks/07_explore.ipynb
    """
    wm = agent.world_model
    data = batch_to_torch(batch, agent.device)
    embed = wm.encoder(wm.preprocess(data["obs"]))
    post, _ = wm.dynamics.observe(embed, data["action"], data["is_first"])
    return post, data


def task_labels(batch: dict[str, np.ndarray], task: str) -> np.ndarray:
    """The reward ``task`` would have paid for each replayed step (0 at an episode's first
    frame, which no step arrived at). Shapes: ``(B, T)``.

    Introduced in: notebooks/07_explore.ipynb
    """
    return rooms.task_reward(batch["obs"], task) * ~batch["is_first"].astype(bool)


def train_tasks(agent: Dreamer, replay: Replay, tasks, updates: int, batch_size: int,
                seq_len: int, rng: np.random.Generator) -> dict[str, ActorCritic]:
    """Zero-shot: for each task, a reward head fitted to the relabelled replay and a fresh
    actor-critic that learns in the world model with it; no env step is taken. Each replayed
    batch serves every task (its posteriors computed once).

    Introduced in: notebooks/07_explore.ipynb
    """
    wm, c = agent.world_model, agent.config
    features = wm.dynamics.config.feature_size
    heads, actors = {}, {}
    for task in tasks:
        heads[task] = TaskReward(features, c.world_model.mlp_units, c.world_model.mlp_layers,
                                 c.world_model.num_bins, c.world_model.lr).to(agent.device)
        actors[task] = ActorCritic(c.actor_critic, features, wm.action_size, agent.discrete)
        actors[task].to(agent.device)
    for _ in range(updates):
        batch = replay.sample(batch_size, seq_len, rng)
        post, data = posteriors(agent, batch)
        start = post.map(lambda x: x.flatten(0, 1))
        start_cont = 1.0 - data["is_terminal"].flatten().float()
        for task in tasks:
            label = torch.as_tensor(task_labels(batch, task), device=agent.device)
            heads[task].update(post.features(), label)
            actors[task].update(WithReward(wm, heads[task]), start, start_cont, agent.dtype)
    return actors


def score(agent: Dreamer, actor_critic: ActorCritic, task: str, episodes: int,
          seed: int) -> float:
    """The mean return of ``actor_critic``'s sampled actions in the real env with ``task``'s
    reward, over ``episodes`` episodes: the first time this task's reward is seen.

    Introduced in: notebooks/07_explore.ipynb
    """
    env, returns = make_env(ENV_ID, task=task), []
    with acting_with(agent, actor_critic):
        for episode in range(episodes):
            obs, _ = env.reset(seed=seed + episode)
            first, done, total = True, False, 0.0
            while not done:
                action = agent.act(obs[None], np.array([first]))[0]
                obs, reward, terminated, truncated, _ = env.step(action)
                first, done, total = False, terminated or truncated, total + reward
            returns.append(total)
    env.close()
    return float(np.mean(returns))


def new_explorer(agent_config, explore: ExploreConfig | None, seed: int):
    """A fresh world model (a ``Dreamer``, whose own actor-critic stays unused) and, unless
    random play, the ensemble and population of ``explore``; the env.

    Introduced in: notebooks/07_explore.ipynb
    """
    env = make_env(ENV_ID)
    torch.manual_seed(seed)
    agent = Dreamer(agent_config, env.observation_space, env.action_space)
    if explore is None:
        return agent, None, env
    rssm = agent.world_model.dynamics.config
    population = Population(explore, agent_config.actor_critic, rssm.feature_size,
                            action_size(env.action_space), agent.discrete,
                            rssm.deter_size, rssm.stoch_vars * rssm.stoch_classes)
    return agent, population.to(agent.device), env


def run_method(run, method: str, seed: int, progress=None) -> list[dict]:
    """``run.deployments`` deployments of ``method`` (``METHODS``), and after each one the
    coverage, the model error and every task's zero-shot return: one row per task.

    ``run``: the preset's ``ExploreRun``. ``progress``: called with a line after each phase.

    Introduced in: notebooks/07_explore.ipynb
    """
    agent, population, env = new_explorer(run.agent, method_config(run.explore, method), seed)
    replay = Replay(ReplayConfig(capacity=run.deployments * run.steps + 1000))
    held, rng, rows = heldout(run.heldout_length, 10_000 + seed), np.random.default_rng(seed), []
    for d in range(1, run.deployments + 1):
        deploy(agent, population, env, replay, run.steps, seed=1000 * seed + 100 * d)
        train_offline(agent, population, replay, run.updates, run.batch_size, run.seq_len, rng)
        measured = {"method": method, "seed": seed, "deployment": d, "env_steps": d * run.steps,
                    "coverage": coverage(replay), "model_error": model_error(agent, held)}
        actors = train_tasks(agent, replay, rooms.TARGETS, run.task_updates, run.batch_size,
                             run.seq_len, rng)
        for task, actor_critic in actors.items():
            rows.append({**measured, "task": task, "task_return": score(
                agent, actor_critic, task, run.eval_episodes, seed=20_000 + seed)})
        if progress is not None:
            progress(f"{method} seed {seed} deployment {d}: coverage {measured['coverage']:.2f}")
    return rows
