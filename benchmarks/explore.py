"""Where do the explorers go? Coverage probes of notebook 07's deployments, one row per deployment.

    python benchmarks/explore.py --methods random plan2explore cascade --seeds 0 1 2 \
        [--set actor_critic.entropy=0.03 explore.population=4 run.updates=1000 ...] \
        [--cells 16 --max-steps 64]

Each (method, seed) runs the deployment loop of ``explore.deployments.run_method`` under the
``small`` preset (``presets.small().explore``) with ``--set PART.FIELD=VALUE`` changes: PART an
``AgentConfig`` part (e.g. ``actor_critic.entropy``, which the explorers' actor-critics use),
``explore`` for the ``ExploreConfig`` (e.g. ``explore.cascade``) or ``run`` for the
``ExploreRun`` (e.g. ``run.updates``). It stops short of the zero-shot tasks: what it measures
is the data, after each deployment:

* ``coverage``: the share of free cells the replay has visited (``deployments.coverage``);
* ``new_cells``: how many of them this deployment added;
* ``explorer_cells``: the cells each explorer visited in this deployment, their mean over the
  explorers (random play counts as one explorer); a policy that repeats one path from the fixed
  start visits few;
* ``reach``: the farthest an episode got from the start (steps along the grid, walls ignored),
  the mean over this deployment's episodes;
* ``entropy``: the explorers' policy entropy in their dreams at the last offline update (the
  mean over explorers; uniform over 4 actions is 1.39), empty for random play.

``--cells 16 --max-steps 64`` probes a larger four-rooms world than notebook 07's 8 x 8 one:
the grid's side (the cross of walls through its middle, each arm's doorway halfway along it),
each cell drawn ``32 // cells`` pixels so that the frames stay 32 x 32, and the episode's length.
It changes ``rooms``' constants before anything is built (the library has one world; this
script asks what a larger one would show). Rows record it in ``settings``.

Rows go to ``--csv``, each ending with its command, machine and date as every table in data/
does. Random play's rows need no training and take seconds; a directed method's take 5-20
minutes a seed on one core. No score is asserted anywhere.
"""

import argparse
import dataclasses
import os
import sys

import numpy as np

from minidreamer import presets
from minidreamer.explore import deployments as D
from minidreamer.explore import rooms
from minidreamer.run_folder import apply_settings
from minidreamer.studies.tables import command_line, read_csv, write_csv
from minidreamer.training.replay import Replay, ReplayConfig

FIELDS = ["method", "seed", "deployment", "settings", "env_steps", "coverage", "new_cells",
          "explorer_cells", "reach", "entropy"]


def configure(changes: list[str]):
    """The ``small`` preset's ExploreRun with ``changes`` applied."""
    run = presets.small().explore
    explore = [c.removeprefix("explore.") for c in changes if c.startswith("explore.")]
    others = [c for c in changes if not c.startswith("explore.")]
    # apply_settings changes its ``run`` argument's fields by name: the ExploreRun here, and
    # the ExploreConfig for the explore.FIELD settings
    try:
        agent, run = apply_settings(run.agent, run, others)
    except ValueError as error:
        raise SystemExit(str(error)) from None
    try:
        _, config = apply_settings(agent, run.explore, [f"run.{c}" for c in explore])
    except ValueError as error:
        raise SystemExit(f"{str(error).replace('run.', 'explore.', 1)} (explore: ExploreConfig's "
                         f"fields, e.g. explore.cascade=0.1)") from None
    return dataclasses.replace(run, agent=agent, explore=config)


def larger_world(cells: int, max_steps: int):
    """Set ``rooms``' world to ``cells`` x ``cells`` cells and episodes of ``max_steps``."""
    if cells % 4 or not 8 <= cells <= 32 or max_steps < 1:
        raise SystemExit(f"--cells {cells} must be a multiple of 4 in 8..32 and --max-steps "
                         f"{max_steps} >= 1")
    wall, quarter = cells // 2 - 1, cells // 4 - 1
    rooms.CELLS, rooms.CELL_PX, rooms.WALL = cells, 32 // cells, wall
    rooms.DOORS = ((wall, quarter), (wall, cells - 1 - quarter), (quarter, wall),
                   (cells - 1 - quarter, wall))
    last = cells - 1
    rooms.TARGETS = {"top-left": (wall - 1, wall - 1), "top-right": (0, last),
                     "bottom-left": (last, 0), "bottom-right": (last, last)}
    rooms.FourRooms.__init__.__defaults__ = (None, max_steps, None)  # task, max_steps, render


def probe(run, method: str, seed: int, settings: str) -> list[dict]:
    """The deployments of ``method`` at ``seed``, one row after each."""
    agent, population, env = D.new_explorer(run.agent, D.method_config(run.explore, method), seed)
    replay = Replay(ReplayConfig(capacity=run.deployments * run.steps + 1000))
    rng, rows, covered = np.random.default_rng(seed), [], 0
    for d in range(1, run.deployments + 1):
        paths = D.deploy(agent, population, env, replay, run.steps, seed=1000 * seed + 100 * d)
        cells = [len({tuple(c) for episode in explorer for c in episode}) for explorer in paths]
        reach = [int(np.abs(episode).sum(-1).max()) for explorer in paths for episode in explorer]
        entropy = ""
        if population is not None:  # random play learns nothing from its data here
            metrics = D.train_offline(agent, population, replay, run.updates, run.batch_size,
                                      run.seq_len, rng)
            entropy = f"{np.mean([v for k, v in metrics.items() if k.endswith('entropy')]):.3f}"
        coverage = D.coverage(replay)
        new = round((coverage - covered) * len(rooms.free_cells()))
        covered = coverage
        rows.append({"method": method, "seed": seed, "deployment": d, "settings": settings,
                     "env_steps": d * run.steps, "coverage": f"{coverage:.3f}", "new_cells": new,
                     "explorer_cells": f"{np.mean(cells):.1f}", "reach": f"{np.mean(reach):.2f}",
                     "entropy": entropy})
        print(" ".join(f"{k}={v}" for k, v in rows[-1].items()), flush=True)
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", nargs="+", default=list(D.METHODS), choices=list(D.METHODS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--set", nargs="*", default=[], metavar="PART.FIELD=VALUE")
    parser.add_argument("--csv", default="explore_probes.csv")
    parser.add_argument("--cells", type=int, default=rooms.CELLS)
    parser.add_argument("--max-steps", type=int, default=rooms.MAX_STEPS)
    args = parser.parse_args()
    world = []
    if (args.cells, args.max_steps) != (rooms.CELLS, rooms.MAX_STEPS):
        larger_world(args.cells, args.max_steps)
        world = [f"cells={args.cells} max_steps={args.max_steps}"]
    run, settings = configure(args.set), " ".join(args.set + world) or "default"
    command = command_line(sys.argv[1:], "python benchmarks/explore.py")
    for method in args.methods:
        for seed in args.seeds:
            rows = probe(run, method, seed, settings)
            old = read_csv(args.csv) if os.path.exists(args.csv) else []
            write_csv(args.csv, old + rows, command, FIELDS)


if __name__ == "__main__":
    main()
