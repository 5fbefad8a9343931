"""World Models' rollouts spread over processes: CMA-ES's candidates, and a controller's games.

Evolution is embarrassingly parallel: every candidate of a generation is scored on its own (the
paper's code spread them over 64 MPI workers [WM code]). Two kinds of workers, one interface
(``map(fn, jobs)``: ``fn(*jobs[i])`` on worker i, the results in order):

* ``Workers(n)``: ``n`` processes on this machine (``python -m minidreamer worldmodels
  --workers n``), one thread each;
* ``RankWorkers()``: the ranks of ``torchrun`` across machines. Rank 0 runs the pipeline; the
  other ranks wait in ``serve()`` for jobs, each takes its share, and rank 0 gathers the results.

``dream_fitness`` splits a generation's candidates into contiguous shares, ``score_real`` a
controller's real episodes. Both give what one process gives for the same seeds: a dream's noise
is its own row of a draw made for the whole population (``dream_returns``), an episode's is
seeded by the episode (``play_real``).

References:
    [WM code] Ha, github.com/hardmaru/WorldModelsExperiments (doomrnn/train.py: CMA-ES with
              one MPI worker per group of candidates).

Introduced in: notebooks/01_world_models.ipynb
"""

from __future__ import annotations

import numpy as np
import torch
import torch.multiprocessing as mp

from minidreamer import distributed
from minidreamer.worldmodels.dream import dream_returns, play_real


def shares(n: int, parts: int) -> list[range]:
    """``range(n)`` cut into ``parts`` contiguous shares, as equal as can be (share i ends at
    ``n * (i + 1) // parts``); some are empty when ``parts > n``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    if parts < 1:
        raise ValueError(f"parts={parts!r}: need at least one worker")
    cuts = [n * i // parts for i in range(parts + 1)]
    return [range(a, b) for a, b in zip(cuts[:-1], cuts[1:])]


def _one_thread():
    torch.set_num_threads(1)


class Workers:
    """``count`` worker processes on this machine (none for ``count=1``: jobs run here).

    Use as a context manager, so the processes end with it.

    Introduced in: notebooks/01_world_models.ipynb
    """

    def __init__(self, count: int = 1):
        if not isinstance(count, int) or count < 1:
            raise ValueError(f"workers={count!r}: a positive number of processes")
        self.count = count
        self.pool = (mp.get_context("spawn").Pool(count, initializer=_one_thread)
                     if count > 1 else None)

    def map(self, fn, jobs: list[tuple]) -> list:
        """``fn(*job)`` for every job, spread over the workers; the results in order."""
        if self.pool is None:
            return [fn(*job) for job in jobs]
        return self.pool.starmap(fn, jobs)

    def close(self):
        if self.pool is not None:
            self.pool.close()
            self.pool.join()
            self.pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class RankWorkers:
    """The ranks of ``torchrun`` as workers: rank 0 calls ``map``, the others run ``serve``.

    ``map`` needs one job per rank; rank 0 does the first itself. ``close`` (or leaving the
    ``with`` block) lets the other ranks' ``serve`` return.

    Introduced in: notebooks/01_world_models.ipynb
    """

    def __init__(self):
        self.count = distributed.world()

    def map(self, fn, jobs: list[tuple]) -> list:
        if len(jobs) != self.count:
            raise ValueError(f"RankWorkers.map: {len(jobs)} jobs for {self.count} ranks")
        distributed.share(("job", fn, jobs))
        return distributed.gather_objects(fn(*jobs[0]))

    def close(self):
        if self.count > 1:
            distributed.share(("stop", None, None))
            self.count = 1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def serve() -> None:
    """On a rank other than 0: do rank 0's jobs (``RankWorkers.map``) until it closes.

    Introduced in: notebooks/01_world_models.ipynb
    """
    while True:
        kind, fn, jobs = distributed.share(None)
        if kind == "stop":
            return
        distributed.gather_objects(fn(*jobs[distributed.rank()]))


def _dream_share(rnn, config, params, dreams, starts, seed, candidates):
    return dream_returns(rnn, config, params, dreams, starts, seed, candidates)


def dream_fitness(rnn, config, starts, workers=None):
    """``evolve``'s fitness: each candidate's mean survival over its dreams in M, the candidates
    cut into one share per worker (``workers``: a ``Workers`` or ``RankWorkers``; None: here).

    Introduced in: notebooks/01_world_models.ipynb
    """
    workers = workers or Workers(1)

    def fitness(params: np.ndarray, dreams: int, seed: int) -> np.ndarray:
        jobs = [(rnn, config, params, dreams, starts, seed, part)
                for part in shares(len(params), workers.count)]
        return np.concatenate(workers.map(_dream_share, jobs)).mean(1)

    return fitness


def _real_share(make_game, vae, rnn, config, params, episodes, seed, envs):
    if episodes == 0:
        return np.zeros(0)
    return play_real(make_game, vae, rnn, config, params, episodes, seed, envs,
                     progress=False)[0]


def score_real(make_game, vae, rnn, config, params, episodes: int, seed: int = 0, envs: int = 8,
               workers=None) -> np.ndarray:
    """Real-game returns of controller ``params`` over ``episodes`` episodes (episode i seeded
    ``seed + i``), the episodes cut into one share per worker; ``make_game`` must be picklable
    (a module-level function or a ``functools.partial`` of one) when there are workers.

    Introduced in: notebooks/01_world_models.ipynb
    """
    workers = workers or Workers(1)
    jobs = [(make_game, vae, rnn, config, params, len(part), seed + part.start, envs)
            for part in shares(episodes, workers.count)]
    return np.concatenate(workers.map(_real_share, jobs))
