"""A training run of the Dreamer agent: collect, replay, update, evaluate, checkpoint, resume.

``train_agent`` is the interaction loop, as small steps:

1. ``num_envs`` envs step side by side (``gymnasium.vector``); every step goes into the replay, one
   stream per env, with the storage conventions of ``training/collect.py``;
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

import numpy as np
from tqdm.auto import tqdm

from minidreamer import distributed
from minidreamer.dreamer.agent import Dreamer, load_checkpoint, save_checkpoint
from minidreamer.envs.spaces import encode_action
from minidreamer.training import parallel
from minidreamer.training.evaluate import evaluate
from minidreamer.training.replay import Replay
from minidreamer.training.run_config import RunConfig, make_envs, make_replay, observed_flags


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


@dataclasses.dataclass
class Counts:
    """Where a run stands: env steps, updates, the part of an update earned so far, and the
    wall time of the run before this call (a resumed run adds to it).

    Introduced in: notebooks/03_dreamer.ipynb
    """

    step: int = 0
    updates: int = 0
    credit: float = 0.0
    before: float = 0.0  # seconds


class Interaction:
    """The run's envs stepping side by side, and what each step leaves for the replay.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    def __init__(self, run: RunConfig, step: int):
        self.run, n = run, run.num_envs
        self.envs = make_envs(run, n, step)
        self.envs.action_space.seed(run.seed + step)
        self.obs, self.info = self.envs.reset(seed=run.seed + step)
        self.first, self.reward = np.ones(n, bool), np.zeros(n, np.float32)
        self.terminal = np.zeros(n, bool)
        self.done = np.zeros(n, bool)  # the held obs ended its episode; the next is a reset frame
        self.running, self.finished = np.zeros(n), []  # returns so far; of finished episodes

    def step(self, agent: Dreamer, replay: Replay, random: bool):
        """Every env steps once (random actions, or the agent's) and the step goes to replay."""
        observed = observed_flags(self.run, self.info, self.run.num_envs)
        action = (self.envs.action_space.sample() if random else
                  agent.act(self.obs, self.first, observed=observed))
        space = self.envs.single_action_space
        flags = {} if observed is None else {"observed": observed}  # for the blackout strategy
        replay.add(obs=self.obs, action=np.stack([encode_action(space, a) for a in action]),
                   reward=self.reward, is_first=self.first, is_terminal=self.terminal, **flags)
        self.obs, reward, terminated, truncated, self.info = self.envs.step(action)
        self.reward = reward.astype(np.float32)
        self.running += self.reward
        # gymnasium's autoreset: the step after an episode's last frame returns the reset frame
        # (reward 0), so a frame is first when the one before it was done.
        self.first, self.done, self.terminal = self.done, terminated | truncated, terminated
        self.finished += self.running[self.done].tolist()
        self.running[self.done] = 0.0


def earned_updates(agent: Dreamer, run: RunConfig, replay: Replay, rng: np.random.Generator,
                   count: Counts, ckpt: str) -> list[dict]:
    """The updates the last env steps earned, and their metrics: ``train_ratio`` replayed steps
    per env step, ``B * T`` replayed steps an update; the prefill steps earn none.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if count.step <= run.prefill:
        return []
    count.credit += run.num_envs * run.train_ratio / (run.batch_size * run.seq_len)
    metrics = []
    while count.credit >= 1.0:
        batch = replay.sample(run.batch_size, run.seq_len, rng)
        try:
            metrics.append(agent.train_step(batch))
        except FloatingPointError as e:
            raise FloatingPointError(f"at env step {count.step}, update {count.updates}: {e}; "
                                     f"the last good checkpoint is {ckpt}") from None
        count.updates, count.credit = count.updates + 1, count.credit - 1.0
    return metrics


def resume(agent: Dreamer, replay: Replay, out_dir: str) -> Counts:
    """Load the run folder's checkpoint and replay into ``agent`` and ``replay``, if it has them.
    With several ranks, rank 0 reads the folder and every rank gets its part
    (``training/parallel.py``).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    ckpt = _paths(out_dir)[0]

    def read():
        if not os.path.exists(ckpt):
            return None, 1
        extra = load_checkpoint(agent, ckpt)
        return Counts(int(extra["step"]), int(extra["updates"]), float(extra["credit"]),
                      float(extra["seconds"])), int(extra.get("ranks", 1))

    count, ranks = distributed.on_main(read)
    if count is not None:
        parallel.check_ranks(ranks, out_dir)
        parallel.load_replays(replay, out_dir)
    parallel.share_agent(agent)
    return count or Counts()


def save(agent: Dreamer, replay: Replay, out_dir: str, count: Counts, start: float):
    """Write the checkpoint (with ``count``) and the replay into the run folder, atomically
    (with several ranks, rank 0 writes them all; every rank calls it).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if distributed.rank() == 0:
        save_checkpoint(agent, _paths(out_dir)[0], step=count.step, updates=count.updates,
                        credit=count.credit, ranks=distributed.world(),
                        seconds=count.before + time.perf_counter() - start)
    parallel.save_replays(replay, out_dir)


def check_out_dir(out_dir: str) -> str:
    """``out_dir``, after refusing a path that is a file (a run folder is a folder).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ValueError(f"{out_dir!r} is a file, not a run folder: name a new folder, or the "
                         f"folder of a run to resume")
    return out_dir


class Interrupts:
    """How a run stops early, as a context manager: Ctrl-C and SIGTERM raise KeyboardInterrupt
    in one process (``sigterm_as_ctrl_c``); with several ranks they set a flag that every rank
    reads once an iteration (``distributed.StopFlag``), so all ranks stop at the same step.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    def __enter__(self):
        self.flag = distributed.StopFlag().__enter__() if distributed.world() > 1 else None
        self.held = sigterm_as_ctrl_c() if self.flag is None else None
        return self

    def __exit__(self, *exc):
        if self.flag is not None:
            self.flag.__exit__(*exc)
        if self.held is not None:
            signal.signal(signal.SIGTERM, self.held)
        return False

    def requested(self) -> bool:
        return self.flag is not None and self.flag.requested()


def train_agent(agent: Dreamer, run: RunConfig, out_dir: str, progress: bool = True) -> dict:
    """Train ``agent`` on ``run.env_id`` until ``run.steps`` env steps, resuming from ``out_dir``.

    Returns a summary: env steps and updates done, wall time, whether it was interrupted (by
    Ctrl-C, the stop button, SIGTERM). Under ``torchrun`` each rank runs it (``parallel.py``).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    rank, n = distributed.rank(), run.num_envs * distributed.world()  # n: env steps a loop
    if rank == 0:
        os.makedirs(check_out_dir(out_dir), exist_ok=True)
    replay = make_replay(run)
    count, log = resume(agent, replay, out_dir), MetricsLog(_paths(out_dir)[2])
    own = parallel.rank_run(run, rank)  # this rank's envs and draws
    rng, world = np.random.default_rng(own.seed + count.step), Interaction(own, count.step)
    losses, start, bar = [], time.perf_counter(), tqdm(
        total=run.steps, initial=count.step, desc="env steps", disable=not progress or rank)
    with Interrupts() as stop:
        try:
            while count.step < run.steps and not stop.requested():
                world.step(agent, replay, random=count.step < run.prefill)
                count.step += n
                bar.update(n)
                losses += earned_updates(agent, run, replay, rng, count, _paths(out_dir)[0])
                if rank == 0 and (count.step % run.eval_every < n or count.step >= run.steps):
                    row = _evaluation_row(agent, run, count, start, world.finished, losses, replay)
                    log.write(row)
                    bar.set_postfix(eval=f"{row['eval_sampled']:.2f}", updates=count.updates)
                    world.finished, losses = world.finished[-20:], []
                if count.step % run.checkpoint_every < n:
                    save(agent, replay, out_dir, count, start)
        except KeyboardInterrupt:
            pass  # one process: the signal raised here; what was done is saved below
        finally:
            bar.close()
            world.envs.close()
    save(agent, replay, out_dir, count, start)
    return _summary(count, run, out_dir, rank, start)


def _summary(count: Counts, run: RunConfig, out_dir: str, rank: int, start: float) -> dict:
    if count.step < run.steps and rank == 0:
        print(f"interrupted at env step {count.step}: checkpoint saved in {out_dir}; "
              f"call train_agent again with the same folder to resume")
    return {"steps": count.step, "updates": count.updates, "interrupted": count.step < run.steps,
            "seconds": count.before + time.perf_counter() - start}


def _evaluation_row(agent, run, count, start, finished, losses, replay=None) -> dict:
    step = count.step
    sampled = evaluate(agent, run, run.eval_episodes, greedy=False, trained_steps=step,
                       replay=replay)
    greedy = evaluate(agent, run, run.eval_episodes, greedy=True, trained_steps=step,
                      replay=replay)
    means = _means(losses)
    return {"step": step, "updates": count.updates,
            "minutes": (count.before + time.perf_counter() - start) / 60,
            "train_return": float(np.mean(finished[-20:])) if finished else float("nan"),
            "eval_sampled": float(sampled.mean()), "eval_greedy": float(greedy.mean()),
            **{kk: means.get(kk, float("nan")) for kk in LOSS_KEYS},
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
