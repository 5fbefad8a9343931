"""Notebook 07's experiment: each exploration method at each seed, and a task-trained reference.

    python -m minidreamer explore --preset small --out runs/explore --table data/explore_small.csv

One row per method, seed, deployment and task (``explore.deployments.run_method``): the
coverage and model error after that deployment, and the task's mean return in the real env,
zero-shot. The reference, method ``task-trained``, is the default Dreamer trained on each task's
own env (``FourRooms-<task>-v0``) with its reward, for as many real env steps as the explorers
took in all their deployments: what a reward-free method's zero-shot return is read against.

Rows already in the table (same method and seed) are kept, so an interrupted call goes on where
it stopped.

Introduced in: notebooks/07_explore.ipynb
"""

from __future__ import annotations

import os

from minidreamer import presets
from minidreamer.explore import deployments as D
from minidreamer.explore import rooms
from minidreamer.studies.tables import read_csv, write_csv

REFERENCE = "task-trained"
METHODS = (*D.METHODS, REFERENCE)
COLUMNS = ("method", "seed", "deployment", "env_steps", "task", "coverage", "model_error",
           "task_return")


def reference_rows(preset_name: str | None, seed: int, out_dir: str, progress: bool) -> list:
    """The default agent trained on each task's own env for the explorers' total env steps.

    Introduced in: notebooks/07_explore.ipynb
    """
    from minidreamer.studies.suite import suite_row

    preset = presets.load_preset(preset_name)
    run, rows = preset.explore, []
    steps = run.deployments * run.steps
    for task in rooms.TARGETS:
        env_id = f"minidreamer.explore.rooms:FourRooms-{task}-v0"
        budget = steps / preset.dreamer_for(env_id)[1].steps
        row = suite_row(env_id, seed, preset_name,
                        os.path.join(out_dir, f"{REFERENCE}-{task}", f"seed{seed}"), budget,
                        progress)
        rows.append({"method": REFERENCE, "seed": seed, "deployment": run.deployments,
                     "env_steps": row["steps"], "task": task, "coverage": "",
                     "model_error": "", "task_return": row["return_mean"]})
    return rows


def run_explore(methods: list[str], seeds: list[int], preset_name: str | None, out_dir: str,
                table: str, command: str, progress: bool = True) -> list[dict]:
    """Every method at every seed; the table is rewritten after each (method, seed).

    Introduced in: notebooks/07_explore.ipynb
    """
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not seeds or min(seeds) < 0:
        raise ValueError(f"methods must be among {list(METHODS)} and seeds integers >= 0; got "
                         f"{methods} and {seeds}")
    rows = read_csv(table) if os.path.exists(table) else []
    done = {(r["method"], int(r["seed"])) for r in rows}
    run = presets.load_preset(preset_name).explore
    for method in methods:
        for seed in seeds:
            if (method, seed) in done:
                continue
            if method == REFERENCE:
                new = reference_rows(preset_name, seed, out_dir, progress)
            else:
                new = D.run_method(run, method, seed, progress=print if progress else None)
            rows += new
            write_csv(table, rows, command, COLUMNS)
            mean = sum(float(r["task_return"]) for r in new) / len(new)
            print(f"{method} seed {seed}: mean task return {mean:.2f} over "
                  f"{len(rooms.TARGETS)} tasks", flush=True)
    return rows
