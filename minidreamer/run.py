"""A training run of the Dreamer agent: collect, replay, update, evaluate, checkpoint, resume.

``train_agent`` is the interaction loop, as small steps:

1. ``num_envs`` envs step side by side (``gymnasium.vector``); every step goes into the replay, one
   stream per env, with the storage conventions of ``train.py``;
2. the first ``prefill`` env steps use random actions, then the agent acts;
3. ``train_ratio`` is the number of **replayed steps per env step**: each update replays
   ``batch_size * seq_len`` steps, so the agent does ``train_ratio / (B * T)`` updates per env step;
4. every ``eval_every`` env steps it plays ``eval_episodes`` episodes with sampled actions and as
   many with greedy (mode) actions, and appends a row to ``metrics.csv``;
5. every ``checkpoint_every`` env steps (and on Ctrl-C, the notebook's stop button, or the end) it
   writes ``checkpoint.pt`` and ``replay.npz`` atomically into the run's folder.

Calling ``train_agent`` again with the same folder **resumes** the run: networks, optimisers,
normaliser, replay and step count come back; the envs restart their episodes (an episode cut by
the interrupt is not continued), and the metrics file is appended to.

Introduced in: notebooks/03_dreamer.ipynb
"""

from __future__ import annotations

import csv
import dataclasses
import os
import signal
import threading
import time

import gymnasium
import numpy as np
import torch
from tqdm.auto import tqdm

from minidreamer.agent import Dreamer, load_checkpoint, save_checkpoint
from minidreamer.envs import Blackout, FixedBlackout, GrowingBlackout, RandomBlackout, make_env
from minidreamer.games import SIZES
from minidreamer.replay import Replay, ReplayConfig
from minidreamer.train import encode_action


REPLAY_MODES = ("uniform", "episode_starts", "with_eval")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """What to train on and for how long.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    env_id: str = "minidreamer/Catch-v0"
    size: int | None = 32  # frame side (a power of two); None: the env's nearest (adapt.py)
    num_envs: int = 4  # envs collecting side by side
    steps: int = 20_000  # env steps in total, all envs together
    prefill: int = 1000  # random env steps before the agent acts and trains
    train_ratio: float = 32.0  # replayed steps per env step; [DV3] 512 on Atari 100k
    batch_size: int = 16  # B
    seq_len: int = 16  # T; [DV3] 64
    replay_capacity: int = 100_000  # steps
    # [Pacman] replay variants (replay.py): "uniform" segments (DreamerV3), "episode_starts"
    # (segments begin at an episode's first step), "with_eval" (uniform, and the evaluation
    # episodes are stored and replayed too).
    replay: str = "uniform"
    eval_every: int = 1000  # env steps between evaluations
    eval_episodes: int = 10  # episodes per evaluation (sampled, and again greedy)
    final_eval_episodes: int = 100  # episodes of the final evaluation (notebook 03, CLI eval)
    checkpoint_every: int = 5000  # env steps between checkpoints
    seed: int = 0
    # Extra arguments of make_env: one dict for every env, or a tuple of num_envs dicts, one per
    # env (notebook 04 trains one agent on Catch of several heights side by side).
    env_kwargs: dict | tuple = dataclasses.field(default_factory=dict)
    blackout: FixedBlackout | RandomBlackout | GrowingBlackout | None = None  # envs.Blackout

    def __post_init__(self):
        for name in ("num_envs", "steps", "batch_size", "seq_len", "eval_every",
                     "eval_episodes", "final_eval_episodes", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"RunConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.size is not None and self.size not in SIZES:
            raise ValueError(f"RunConfig.size must be None or a power of two in {SIZES}, got "
                             f"{self.size!r}")
        if self.train_ratio <= 0 or self.prefill < 0:
            raise ValueError(f"RunConfig: need train_ratio > 0 and prefill >= 0, got "
                             f"{self.train_ratio}, {self.prefill}")
        if self.replay not in REPLAY_MODES:
            raise ValueError(f"RunConfig.replay must be one of {', '.join(REPLAY_MODES)}, got "
                             f"{self.replay!r}")
        kwargs = self.env_kwargs
        if not (isinstance(kwargs, dict) or (isinstance(kwargs, (tuple, list)) and len(kwargs)
                                             == self.num_envs and all(isinstance(k, dict)
                                                                      for k in kwargs))):
            raise ValueError(f"RunConfig.env_kwargs must be a dict or {self.num_envs} dicts (one "
                             f"per env), got {kwargs!r}")
        if self.blackout is not None and not hasattr(self.blackout, "draw_length"):
            raise ValueError(f"RunConfig.blackout must be None or a schedule of envs "
                             f"(FixedBlackout, RandomBlackout, GrowingBlackout), got "
                             f"{self.blackout!r}")

    def kwargs_of(self, i: int) -> dict:
        """make_env's extra arguments for env ``i`` (envs beyond num_envs cycle through them)."""
        kwargs = self.env_kwargs
        return kwargs if isinstance(kwargs, dict) else kwargs[i % len(kwargs)]


def make_replay(run: RunConfig) -> Replay:
    """The run's replay: one stream per env, sampled as ``run.replay`` says.

    Introduced in: notebooks/05_pacman.ipynb
    """
    config = ReplayConfig(capacity=run.replay_capacity,
                          from_episode_starts=run.replay == "episode_starts",
                          include_eval=run.replay == "with_eval")
    return Replay(config, streams=run.num_envs)


def make_envs(run: RunConfig, n: int, trained_steps: int = 0) -> gymnasium.vector.SyncVectorEnv:
    """``n`` copies of the run's env in a vector env (autoreset on the step after an end).

    With ``run.blackout`` each env is wrapped in ``envs.Blackout``, its step count set to its
    share of ``trained_steps`` (so a growing schedule picks up where a resumed run left off, and
    evaluation sees the blackouts training sees now).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    def make(i):
        env = make_env(run.env_id, size=run.size, **run.kwargs_of(i))
        if run.blackout is not None:
            env = Blackout(env, run.blackout)
            env.total_steps = trained_steps // run.num_envs
        return env

    return gymnasium.vector.SyncVectorEnv([lambda i=i: make(i) for i in range(n)])


def observed_flags(run: RunConfig, info: dict, n: int) -> np.ndarray | None:
    """The ``Blackout`` flags of a vector env's step (None without blackouts), shape ``(n,)``.

    Introduced in: notebooks/04_transformer.ipynb
    """
    if run.blackout is None:
        return None
    return np.asarray(info["observed"], bool).reshape(n)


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


class MetricsLog:
    """Rows of metrics appended to a CSV file (the header written once).

    Introduced in: notebooks/03_dreamer.ipynb
    """

    def __init__(self, path: str):
        self.path = path

    def write(self, row: dict):
        new = not os.path.exists(self.path)
        with open(self.path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(row))
            if new:
                writer.writeheader()
            writer.writerow(row)


def _means(rows: list[dict]) -> dict:
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]} if rows else {}


LOSS_KEYS = ("loss", "loss_image", "loss_reward", "loss_cont", "loss_dyn", "loss_rep",
             "actor_loss", "critic_loss", "entropy", "return", "return_scale")


def _paths(out_dir: str) -> tuple[str, str, str]:
    return tuple(os.path.join(out_dir, f) for f in ("checkpoint.pt", "replay.npz", "metrics.csv"))


def sigterm_as_ctrl_c():
    """From now on SIGTERM (``kill``, ``timeout``, a preemption, a kernel shut down) raises
    KeyboardInterrupt, as Ctrl-C does, where no handler is set yet (the CLI sets its own) and in
    the main thread (the only one that may set one). Returns the handler to put back after, or
    None where it set none.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL):
        return None
    return signal.signal(signal.SIGTERM, interrupt)


def train_agent(agent: Dreamer, run: RunConfig, out_dir: str, progress: bool = True) -> dict:
    """Train ``agent`` on ``run.env_id`` until ``run.steps`` env steps, resuming from ``out_dir``.

    Returns a summary: env steps and updates done, wall time, whether it was interrupted (by
    Ctrl-C, the notebook's stop button, or SIGTERM: ``sigterm_as_ctrl_c``).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    os.makedirs(out_dir, exist_ok=True)
    ckpt, replay_path, csv_path = _paths(out_dir)
    replay = make_replay(run)
    step, updates, credit, before = 0, 0, 0.0, 0.0
    if os.path.exists(ckpt):
        extra = load_checkpoint(agent, ckpt)
        step, updates, credit = int(extra["step"]), int(extra["updates"]), float(extra["credit"])
        before = float(extra["seconds"])  # wall time of the earlier sessions of this run
        replay.load(replay_path)
    log, rng = MetricsLog(csv_path), np.random.default_rng(run.seed + step)
    envs = make_envs(run, run.num_envs, step)
    envs.action_space.seed(run.seed + step)
    obs, info = envs.reset(seed=run.seed + step)
    n = run.num_envs
    first, reward, terminal = np.ones(n, bool), np.zeros(n, np.float32), np.zeros(n, bool)
    done = np.zeros(n, bool)  # the held obs ended its episode; the next one is a reset frame
    running, finished, losses = np.zeros(n), [], []
    per_update = run.batch_size * run.seq_len
    start, interrupted = time.perf_counter(), False

    def checkpoint():
        seconds = before + time.perf_counter() - start
        save_checkpoint(agent, ckpt, step=step, updates=updates, credit=credit, seconds=seconds)
        replay.save(replay_path)

    bar = tqdm(total=run.steps, initial=step, desc="env steps", disable=not progress)
    held = sigterm_as_ctrl_c()
    try:
        while step < run.steps:
            random, observed = step < run.prefill, observed_flags(run, info, n)
            action = (envs.action_space.sample() if random else
                      agent.act(obs, first, observed=observed))
            space = envs.single_action_space
            flags = {} if observed is None else {"observed": observed}  # for the blackout strategy
            replay.add(obs=obs, action=np.stack([encode_action(space, a) for a in action]),
                       reward=reward, is_first=first, is_terminal=terminal, **flags)
            obs, reward, terminated, truncated, info = envs.step(action)
            reward = reward.astype(np.float32)
            running += reward
            # gymnasium's autoreset: the step after an episode's last frame returns the reset
            # frame (reward 0), so a frame is first when the one before it was done.
            first, done, terminal = done, terminated | truncated, terminated
            finished += running[done].tolist()
            running[done] = 0.0
            step += n
            bar.update(n)
            if step > run.prefill:  # the prefill steps themselves earn no updates
                credit += n * run.train_ratio / per_update
                while credit >= 1.0:
                    batch = replay.sample(run.batch_size, run.seq_len, rng)
                    try:
                        losses.append(agent.train_step(batch))
                    except FloatingPointError as e:
                        raise FloatingPointError(f"at env step {step}, update {updates}: {e}; "
                                                 f"the last good checkpoint is {ckpt}") from None
                    updates, credit = updates + 1, credit - 1.0
            if step % run.eval_every < n or step >= run.steps:
                row = _evaluation_row(agent, run, step, updates, start - before, finished,
                                      losses, replay)
                log.write(row)
                bar.set_postfix(eval=f"{row['eval_sampled']:.2f}", updates=updates)
                finished, losses = finished[-20:], []
            if step % run.checkpoint_every < n:
                checkpoint()
    except KeyboardInterrupt:
        interrupted = True
        print(f"interrupted at env step {step}: checkpoint saved to {ckpt}; "
              f"call train_agent again with the same folder to resume")
    finally:
        bar.close()
        envs.close()
        if held is not None:
            signal.signal(signal.SIGTERM, held)
    checkpoint()
    return {"steps": step, "updates": updates, "seconds": before + time.perf_counter() - start,
            "interrupted": interrupted}


def _evaluation_row(agent, run, step, updates, start, finished, losses, replay=None) -> dict:
    sampled = evaluate(agent, run, run.eval_episodes, greedy=False, trained_steps=step,
                       replay=replay)
    greedy = evaluate(agent, run, run.eval_episodes, greedy=True, trained_steps=step,
                      replay=replay)
    means = _means(losses)
    return {"step": step, "updates": updates, "minutes": (time.perf_counter() - start) / 60,
            "train_return": float(np.mean(finished[-20:])) if finished else float("nan"),
            "eval_sampled": float(sampled.mean()), "eval_greedy": float(greedy.mean()),
            **{k: means.get(k, float("nan")) for k in LOSS_KEYS},
            # the longest blackout the schedule starts now (notebook 04's growing schedule)
            **({} if run.blackout is None else
               {"blackout_limit": min(run.blackout.length_limit(step // run.num_envs), 10**6)})}


def read_metrics(out_dir: str) -> dict[str, np.ndarray]:
    """The run's ``metrics.csv`` as columns of floats.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    with open(_paths(out_dir)[2]) as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}
