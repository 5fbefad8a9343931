"""Several processes on one machine: Dreamer's env steps/s and updates/s with 1 rank and 2,
and World Models' CMA-ES candidates scored per minute with 1 worker and 2.

    python benchmarks/scale.py [--env minidreamer/Catch-v0] [--preset small] [--seconds 10]
                               [--generations 2] [--repeats 3] [--table data/scale_cpu.csv]

Each configuration runs in fresh processes (``torch.multiprocessing``, a gloo group, the same
code path as ``torchrun -m minidreamer train``): every rank builds the preset's agent, fills its
replay with random play, then times

* **acting**: its ``num_envs`` envs stepping with the agent choosing the actions (no update);
* **updating**: ``Dreamer.train_step`` on its own batches, the gradients averaged over the ranks.

One rank uses all the cores as threads; N ranks share them, ``cores / N`` threads each. Rates are
for the whole run: env steps of all ranks together, and updates of N x B x T replayed steps
(so 2 ranks at the same updates/s replay twice as much). The ratio column is against 1 rank, in
the same run of this script, so the machine's speed cancels.

World Models: one CMA-ES generation of the preset's controller (its population and dreams) in
the dream of the shipped V and M (``data/worldmodels_long``), scored by ``dream_fitness`` with
``Workers(1)`` (this process, all cores as threads) and ``Workers(2)`` (two processes of one
thread; the same scores, a test checks).

What a 2-core CPU can show: the cost of the all-reduce and of a process per core against two
threads in one process. What it cannot: scaling to more devices, where each rank brings its own
cores or GPU; ``docs/studies/scaling.md`` has the recipe for that. No timing is asserted anywhere.
"""

import argparse
import os
import socket
import sys
import time

import numpy as np
import torch
import torch.multiprocessing as mp


def _rank(rank, world, port, args, queue):
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // world))
    from minidreamer import distributed
    from minidreamer.run_folder import setup_run
    from minidreamer.training.loop import Interaction
    from minidreamer.training.parallel import rank_run, share_agent
    from minidreamer.training.run_config import make_replay

    if world > 1:
        distributed.init("cpu")
    _, agent, run = setup_run(args.env, args.preset, device="cpu")
    share_agent(agent)
    replay, world_envs = make_replay(run), Interaction(rank_run(run, rank), 0)
    for _ in range(max(run.seq_len * 4, run.prefill // (run.num_envs * world))):
        world_envs.step(agent, replay, random=True)
    rng = np.random.default_rng(rank)

    def timed(step):  # (iterations, seconds) of `step` for args.seconds, after a warm-up
        step()
        done, t0 = 0, time.perf_counter()
        while not distributed.any_rank(time.perf_counter() - t0 > args.seconds):
            step()
            done += 1
        return done, time.perf_counter() - t0

    acted, act_s = timed(lambda: world_envs.step(agent, replay, random=False))
    updates, update_s = timed(lambda: agent.train_step(
        replay.sample(run.batch_size, run.seq_len, rng)))
    if rank == 0:
        queue.put({"env_steps_per_s": acted * run.num_envs * world / act_s,
                   "updates_per_s": updates / update_s,
                   "replayed_steps_per_s": updates * run.batch_size * run.seq_len * world
                   / update_s})
    if world > 1:
        torch.distributed.destroy_process_group()


def measure(world: int, args) -> dict:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ctx = mp.get_context("spawn")
    queue = ctx.SimpleQueue()
    mp.start_processes(_rank, args=(world, port, args, queue), nprocs=world, join=True,
                       start_method="spawn")
    return queue.get()


def candidates_per_minute(workers: int, generations: int) -> float:
    """CMA-ES candidates scored per minute in the shipped dream, with ``workers`` processes."""
    from minidreamer import presets
    from minidreamer.worldmodels.files import load_shipped
    from minidreamer.worldmodels.workers import Workers, dream_fitness

    run = presets.load_preset("long").worldmodels  # the shipped pair's sizes
    _, rnn, starts = load_shipped(run, "data/worldmodels_long", "see data/README.md")
    config = presets.load_preset("small").worldmodels.controller
    size = starts[0].shape[1] + 2 * run.rnn.hidden + 1
    params = np.random.default_rng(0).normal(0, 0.1, (generations, config.popsize, size))
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // workers))  # 1 worker: all cores here
    with Workers(workers) as pool:
        fitness = dream_fitness(rnn, config, starts, pool)
        fitness(params[0][:workers], 1, 0)  # the workers start and import before the clock
        t0 = time.perf_counter()
        for g in range(generations):
            fitness(params[g], config.dreams, g)
        seconds = time.perf_counter() - t0
    return generations * config.popsize * 60 / seconds


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="minidreamer/Catch-v0")
    parser.add_argument("--preset", default="small")
    parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--seconds", type=float, default=10.0, help="per measurement")
    parser.add_argument("--generations", type=int, default=2, help="World Models: generations "
                        "timed per worker count (0: skip)")
    parser.add_argument("--repeats", type=int, default=3, help="measurements of each "
                        "configuration, alternating; the median is reported (default 3)")
    parser.add_argument("--table", default=None, help="also write the rows to this CSV")
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    rows = []
    # each configuration measured args.repeats times, the configurations alternating, so that a
    # slow spell of the machine falls on all of them alike; the median of each is reported
    runs = [[measure(world, args) for world in args.ranks] for _ in range(args.repeats)]
    base = None
    for i, world in enumerate(args.ranks):
        result = {k: float(np.median([r[i][k] for r in runs])) for k in runs[0][i]}
        base = base or result
        rows.append({"env": args.env, "preset": args.preset, "ranks": world,
                     "threads_per_rank": max(1, cores // world), "repeats": args.repeats,
                     **{k: round(v, 2) for k, v in result.items()},
                     **{f"{k}_ratio": round(v / base[k], 3) for k, v in result.items()}})
        print(rows[-1], flush=True)
    rates = [[candidates_per_minute(w, args.generations) for w in args.ranks]
             for _ in range(args.repeats if args.generations else 0)]
    base = None
    for i, workers in enumerate(args.ranks if args.generations else []):
        rate = float(np.median([r[i] for r in rates]))
        base = base or rate
        rows.append({"env": "World Models dream (shipped V, M)", "preset": "small", "ranks":
                     workers, "threads_per_rank": max(1, cores // workers),
                     "repeats": args.repeats, "candidates_per_min": round(rate, 1),
                     "candidates_per_min_ratio": round(rate / base, 3)})
        print(rows[-1], flush=True)
    if args.table:
        from minidreamer.studies.tables import write_csv
        fields = list(dict.fromkeys(k for row in rows for k in row))
        write_csv(args.table, [{k: row.get(k, "") for k in fields} for row in rows],
                  " ".join(["python benchmarks/scale.py", *sys.argv[1:]]), fields)


if __name__ == "__main__":
    main()
