"""Notebook 04's experiments as functions: cores under sensor blackouts, on Catch.

Three questions of [DwT], answered at a learner's scale:

- **memory**: Catch with the ball hidden while it falls (``occluded=True``: drawn in the reset
  frame and where it lands, too late to act on); the paddle stays in sight, so the one thing to
  remember is the ball's column. A height-``h`` episode has ``h - 1`` steps, ``h - 2`` of them
  with the ball hidden: that is the **memory needed**. One agent per core trains on several
  heights side by side (one env each) and is scored per height. Knowing nothing, the best play
  catches 1 ball in ``width`` (5): chance is 0.2.
- **warm start**: a long-memory transformer trained from scratch vs one that starts from the
  M = 1 model's weights ([DwT]: the positions do not depend on M, so the weights load).
- **blank inputs**: the transformer's three blackout strategies on Catch whose blackouts start
  after a warm-up and lengthen as training goes on ([DwT]'s sensor-failure schedule).

Every run trains in its own folder with ``run.train_agent``, so it resumes where it stopped, and
is skipped when its checkpoint already holds the whole budget.

References:
    [DwT] Zeng et al., "Dreaming with Transformers", AAAI 2022 workshop.

Introduced in: notebooks/04_transformer.ipynb
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import torch

from minidreamer.dreamer.agent import PARTS, AgentConfig, Dreamer, load_checkpoint
from minidreamer.dreamer.imagine import open_loop
from minidreamer.envs.make import make_env
from minidreamer.presets import TransformerRun
from minidreamer.training.evaluate import evaluate
from minidreamer.training.loop import read_metrics, train_agent
from minidreamer.training.run_config import RunConfig


def core(agent: AgentConfig, dynamics: str, memory_length: int | None = None,
         blackout: str = "raw") -> AgentConfig:
    """``agent`` with the core ``dynamics`` ("gru" or "transformer") and its options.

    Introduced in: notebooks/04_transformer.ipynb
    """
    wm = dataclasses.replace(agent.world_model, dynamics=dynamics)
    tf = agent.transformer
    tf = dataclasses.replace(tf, memory_length=memory_length or tf.memory_length,
                             blackout=blackout)
    return dataclasses.replace(agent, world_model=wm, transformer=tf)


def memory_task(tr: TransformerRun) -> RunConfig:
    """The memory task's run: one env per height, the ball hidden while it falls.

    Introduced in: notebooks/04_transformer.ipynb
    """
    return dataclasses.replace(tr.run, blackout=None, env_kwargs=tuple(
        {"height": h, "occluded": True} for h in tr.heights))


def blackout_task(tr: TransformerRun) -> RunConfig:
    """The blank-inputs task's run: Catch of ``strategy_height`` under the growing schedule.

    Introduced in: notebooks/04_transformer.ipynb
    """
    return dataclasses.replace(tr.run, steps=tr.strategy_steps, blackout=tr.growing,
                               env_kwargs={"height": tr.strategy_height})


def make_agent(config: AgentConfig, run: RunConfig, seed: int | None = None) -> Dreamer:
    """A fresh agent for ``run``'s env, its weights drawn from ``seed`` (default: the run's).

    Introduced in: notebooks/04_transformer.ipynb
    """
    env = make_env(run.env_id, size=run.size, **run.kwargs_of(0))
    torch.manual_seed(run.seed if seed is None else seed)
    return Dreamer(config, env.observation_space, env.action_space,
                   batch_rows=run.batch_size * run.seq_len)


def start(config: AgentConfig, run: RunConfig, out_dir: str, warm_start: str | None = None,
          warm_parts: tuple[str, ...] = PARTS, warm_optimisers: bool = True) -> Dreamer:
    """The agent a run in ``out_dir`` starts from: fresh, or warm-started.

    ``warm_start``: the checkpoint of a model with another memory length whose weights (and
    optimiser states) the run starts from, as [DwT] started M = 40 from M = 1. Used only when
    ``out_dir`` has no checkpoint of its own yet (``train_agent`` then resumes from that).
    ``warm_parts``: what is inherited, ``("world_model",)`` for the world model alone with a
    fresh actor and critic (``agent.load_checkpoint``'s ``parts``); ``warm_optimisers=False``:
    their weights with fresh optimisers, so the core's warm-up runs again.

    Introduced in: notebooks/04_transformer.ipynb
    """
    agent = make_agent(config, run)
    if warm_start is not None and not os.path.exists(os.path.join(out_dir, "checkpoint.pt")):
        load_checkpoint(agent, warm_start, may_differ=("transformer.memory_length",),
                        parts=warm_parts, optimisers=warm_optimisers)
    return agent


def train(config: AgentConfig, run: RunConfig, out_dir: str, warm_start: str | None = None,
          progress: bool = True, warm_parts: tuple[str, ...] = PARTS,
          warm_optimisers: bool = True) -> tuple[Dreamer, dict]:
    """Train (or resume, or, when finished, just load) the agent of ``start`` in ``out_dir``.

    Returns the agent and ``train_agent``'s summary.

    Introduced in: notebooks/04_transformer.ipynb
    """
    agent = start(config, run, out_dir, warm_start, warm_parts, warm_optimisers)
    return agent, train_agent(agent, run, out_dir, progress=progress)


def success_rates(agent: Dreamer, run: RunConfig, heights, episodes: int,
                  trained_steps: int = 0) -> np.ndarray:
    """Fraction of ``episodes`` greedy episodes caught (return > 0) at each Catch height.

    Introduced in: notebooks/04_transformer.ipynb
    """
    rates = []
    for h in heights:
        kwargs = {**run.kwargs_of(0), "height": h}
        returns = evaluate(agent, dataclasses.replace(run, env_kwargs=kwargs), episodes,
                           greedy=True, trained_steps=trained_steps)
        rates.append(float((returns > 0).mean()))
    return np.array(rates)


def seconds_per_update(out_dir: str) -> float:
    """Wall time of the run in ``out_dir`` per update (acting and evaluation included).

    Introduced in: notebooks/04_transformer.ipynb
    """
    m = read_metrics(out_dir)
    return float(m["minutes"][-1] * 60 / max(m["updates"][-1], 1))


@torch.no_grad()
def memory_episodes(run: RunConfig, height: int, episodes: int, seed: int):
    """Random-action episodes of occluded Catch as tensors, and the board's width: obs
    ``(N, T, C, H, W)``, one-hot actions ``(N, T, 3)`` (the action after each frame; zeros after
    the last), is_first ``(N, T)``, the landing reward ``(N,)``, the ball's column ``(N,)``;
    T = ``height``.

    Introduced in: notebooks/04_transformer.ipynb
    """
    env = make_env(run.env_id, size=run.size, **{**run.kwargs_of(0), "height": height,
                                                "occluded": True})
    rng = np.random.default_rng(seed)
    obs = np.zeros((episodes, height, *env.observation_space.shape), np.uint8)
    moves = rng.integers(0, 3, (episodes, height - 1))
    landing, column = np.zeros(episodes, np.float32), np.zeros(episodes, np.int64)
    for i in range(episodes):
        obs[i, 0], info = env.reset(seed=int(rng.integers(2**31)))
        column[i] = info["ball_col"]
        for t, a in enumerate(moves[i]):
            obs[i, t + 1], landing[i], *_ = env.step(int(a))
    action = torch.zeros(episodes, height, 3)
    action[:, :-1] = torch.nn.functional.one_hot(torch.as_tensor(moves), 3).float()
    is_first = torch.zeros(episodes, height, dtype=torch.bool)
    is_first[:, 0] = True
    return (torch.as_tensor(obs), action, is_first, torch.as_tensor(landing),
            torch.as_tensor(column)), env.unwrapped.width


def _held_out_accuracy(x: torch.Tensor, y: torch.Tensor, classes: int) -> float:
    """A linear read-out (softmax regression) fitted on the first half, scored on the second."""
    half = len(x) // 2
    x = (x - x[:half].mean(0)) / (x[:half].std(0) + 1e-3)
    with torch.enable_grad():
        probe = torch.nn.Linear(x.shape[1], classes)
        opt = torch.optim.Adam(probe.parameters(), 1e-2)
        for _ in range(300):
            loss = torch.nn.functional.cross_entropy(probe(x[:half]), y[:half])
            opt.zero_grad()
            (loss + 1e-3 * probe.weight.pow(2).sum()).backward()
            opt.step()
    return float((probe(x[half:]).argmax(-1) == y[half:]).float().mean())


@torch.no_grad()
def memory_check(agent: Dreamer, run: RunConfig, height: int, episodes: int = 600,
                 seed: int = 123) -> dict:
    """Does the world model remember the hidden ball? Seconds on a checkpoint, no agent runs.

    On ``episodes`` random-action episodes of occluded Catch of ``height``:

    - ``landing``: the model sees frame 0 only (the ball visible), then dreams to the landing
      with the real actions; the fraction of episodes whose predicted landing reward has the
      right sign, averaged over caught and missed episodes (so a model that always says "missed"
      scores 0.5, not the 0.8 of missed balls);
    - ``column``: at each step t = 1 .. height-1 of the filtered episode, the ball's column read
      linearly from h_t (fitted on half the episodes, scored on the other half; chance 0.2).
      This is what the actor, which reads (h_t, z_t), can know of the ball while it is hidden.

    Introduced in: notebooks/04_transformer.ipynb
    """
    wm = agent.world_model
    device = agent.device
    tensors, width = memory_episodes(run, height, episodes, seed)
    obs, action, is_first, landing, column = (x.to(device) for x in tensors)
    _, states = open_loop(wm, obs, action, is_first, context=1)
    predicted = wm.reward(states.features()[:, -1]).float()
    right = (torch.sign(predicted) == torch.sign(landing)).float()
    caught = landing > 0
    both = caught.any() and not caught.all()
    balanced = 0.5 * (right[caught].mean() + right[~caught].mean()) if both else right.mean()
    post, _ = wm.dynamics.observe(wm.encoder(wm.preprocess(obs)), action, is_first)
    h = post.deter.float().cpu()
    return {"landing": float(balanced),
            "column": [_held_out_accuracy(h[:, t], column.cpu(), width)
                       for t in range(1, height)]}
