"""What a training run does differently when ``torchrun`` starts it on several ranks.

``train_agent`` is the same loop with one process or N (``minidreamer.distributed`` explains the
data parallelism). What changes, all of it here:

* **envs**: rank r steps ``num_envs`` envs of its own, seeded ``seed + r * RANK_SEED``, into
  its own replay; the run's step count is **all ranks' env steps together** (``run.steps`` is
  the budget of the whole run, ``prefill`` and ``train_ratio`` are counted over all ranks). So
  an update replays N batches of ``B x T`` steps, one per rank: the global batch is ``N * B``.
* **the run folder** is rank 0's: it writes ``checkpoint.pt``, ``metrics.csv``, the progress bar
  and the evaluations; at a checkpoint every rank's replay comes to rank 0, which writes its own
  as ``replay.npz`` (the file a one-process run has) and rank r's as ``replay.rank<r>.npz``.
* **resuming**: rank 0 reads the folder and sends every rank the weights, the optimisers'
  moments, the step counts and its replay. A run resumes with **the number of ranks it was
  trained with** (its replays are one per rank); another number is refused by name.

Introduced in: notebooks/03_dreamer.ipynb
"""

from __future__ import annotations

import dataclasses
import io
import os

import torch

from minidreamer import distributed
from minidreamer.training.replay import Replay
from minidreamer.training.run_config import RunConfig

RANK_SEED = 1_000_003  # rank r's envs are seeded seed + r * RANK_SEED: apart for 1e6 steps


def rank_run(run: RunConfig, rank: int) -> RunConfig:
    """The run as rank ``rank``'s envs see it: its own seeds (rank 0's are the run's own).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    return dataclasses.replace(run, seed=run.seed + rank * RANK_SEED)


def replay_file(out_dir: str, rank: int) -> str:
    """Where rank ``rank``'s replay is kept: ``replay.npz`` for rank 0 (and a one-process run),
    ``replay.rank<r>.npz`` for the others.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    return os.path.join(out_dir, "replay.npz" if rank == 0 else f"replay.rank{rank}.npz")


def save_replays(replay: Replay, out_dir: str) -> None:
    """Every rank's replay written by rank 0 (each file atomically); all ranks call it.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if distributed.world() == 1:
        replay.save(replay_file(out_dir, 0))
        return
    buffer = io.BytesIO()
    replay.write(buffer)
    parts = distributed.gather_objects(buffer.getvalue())
    for rank, data in enumerate(parts or []):  # rank 0 only
        path = replay_file(out_dir, rank)
        with open(f"{path}.tmp", "wb") as f:
            f.write(data)
        os.replace(f"{path}.tmp", path)


def load_replays(replay: Replay, out_dir: str) -> None:
    """Each rank's replay as saved, read by rank 0 and sent to its rank; all ranks call it.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if distributed.world() == 1:
        replay.load(replay_file(out_dir, 0))
        return
    parts = None
    if distributed.rank() == 0:
        parts = []
        for rank in range(distributed.world()):
            with open(replay_file(out_dir, rank), "rb") as f:
                parts.append(f.read())
    data = distributed.scatter_objects(parts)
    replay.load(io.BytesIO(data), name=replay_file(out_dir, distributed.rank()))


def check_ranks(saved: int, out_dir: str) -> None:
    """Refuse to resume a run trained with another number of ranks, naming both.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if saved != distributed.world():
        how = "one process" if saved == 1 else f"torchrun --nproc-per-node {saved} (in all)"
        raise ValueError(f"{out_dir!r} was trained with {saved} rank(s) and this run has "
                         f"{distributed.world()}: its replays are one per rank, so resume it "
                         f"with {how}, or start a new folder")


def share_agent(agent) -> None:
    """Rank 0's weights, buffers, optimiser states and precision on every rank (a fresh run's
    too: ``auto`` precision is measured per process, and could differ), and each rank's own
    stream of random draws from here on.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if distributed.world() == 1:
        return
    distributed.broadcast_parameters(agent)
    ac = agent.actor_critic
    for opt in (agent.wm_opt, ac.actor_opt, ac.critic_opt):
        opt.load_state_dict(distributed.share(opt.state_dict()))
    agent.dtype = distributed.share(agent.dtype)
    agent.reset_state()
    torch.manual_seed(torch.initial_seed() + distributed.rank() * RANK_SEED)
