"""The ``worldmodels`` command: the whole pipeline from a preset, or C alone in a shipped dream.

    python -m minidreamer worldmodels --preset long --out runs/wm_long --ship data/worldmodels_long
    python -m minidreamer worldmodels --preset long --from data/worldmodels_long --out runs/c \\
        --seed 1 --temperatures 0.1 0.5 1.0 1.15 1.3

The first runs every stage of ``worldmodels/pipeline.py`` (each resumable) and, with ``--ship``,
copies
the trained V and M out of the run folder (``files.ship``). The second reads a shipped pair
(``files.load_shipped``) and only evolves and scores controllers in its dream, so several
CMA-ES seeds share one V and M: ``--seed`` then seeds CMA-ES and the dreams alone.

Introduced in: notebooks/01_world_models.ipynb
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os

import torch

from minidreamer import distributed, presets
from minidreamer.checkpoint import read_file
from minidreamer.machine import cpu_name
from minidreamer.cli.studies import write_table
from minidreamer.worldmodels import pipeline as W
from minidreamer.worldmodels.files import load_shipped, ship
from minidreamer.worldmodels.iterative import iterate
from minidreamer.worldmodels.workers import RankWorkers, Workers, serve


def hardware() -> str:
    """The CPU's model name, its core count and torch's version, for a record of a run.

    Introduced in: notebooks/01_world_models.ipynb
    """
    name = cpu_name()
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return f"{name}, {os.cpu_count()} cores, {gpu}, torch {torch.__version__}"


def _summary(path: str) -> dict:
    """Updates, training seconds and the last 100 updates' mean losses of a V or M checkpoint."""
    data = read_file(path)
    last = data["history"][-100:].mean(0).tolist()
    return {"updates": int(data["steps"]), "seconds": data.get("seconds"),
            "loss_last100": dict(zip(data["keys"], [round(x, 4) for x in last]))}


def pipeline(run: W.WorldModelsRun, out: str, seed: int, ship_to: str | None = None,
             command: str = ""):
    """Stages 1-4 in ``out`` (each skipped when done); with ``ship_to``, V and M shipped there.

    Returns ``(vae, rnn, starts)``, what the controllers are evolved with.

    Introduced in: notebooks/01_world_models.ipynb
    """
    W.collect(run, out, seed)
    data = W.load_rollouts(out)
    vae, _ = W.train_vae(run, out, data, seed)
    latents = W.encode(vae, data, out)
    frames = len(data.pop("obs"))  # M and the dreams need no frames: free their memory
    rnn, _ = W.train_mdnrnn(run, out, data, latents, seed)
    starts = W.start_states(data, latents)
    if ship_to is not None:
        info = {"command": command, "date": datetime.date.today().isoformat(),
                "hardware": hardware(), "seed": seed,
                "precision": os.environ.get("MINIDREAMER_PRECISION") or "auto",
                "episodes": len(data["lengths"]),
                "frames": frames, "deaths": int(data["done"].sum()),
                "vae": _summary(os.path.join(out, "vae.pt")),
                "mdnrnn": _summary(os.path.join(out, "mdnrnn.pt"))}
        ship(out, ship_to, starts, info)
    return vae, rnn, starts


def from_args(args, workers=None) -> tuple[list[dict], str, str]:
    """``python -m minidreamer worldmodels``: the rows of its table, its command, its path.
    ``workers``: who scores the candidates and the real episodes (``worldmodels.workers``).

    Introduced in: notebooks/01_world_models.ipynb
    """
    preset = presets.load_preset(args.preset)
    run = preset.worldmodels
    if args.eval_episodes is not None:
        run = dataclasses.replace(run, eval_episodes=args.eval_episodes)
    if args.rounds is not None:  # checked here, before any stage runs
        run = dataclasses.replace(run, rounds=args.rounds)
    source = getattr(args, "from_dir", None)
    if source and (args.rounds or args.ship):
        raise ValueError(f"--from {source}: C alone is evolved in a shipped dream; the iterative "
                         f"procedure (--rounds {run.rounds}) and --ship need the whole pipeline")
    if source:  # no rounds: they need the recorded rollouts
        run = dataclasses.replace(run, rounds=0)
    command = (f"python -m minidreamer worldmodels --preset {preset.name} --out {args.out}"
               + (f" --from {source}" if source else "")
               + (f" --precision {args.precision}" if getattr(args, "precision", None) else ""))
    if source:
        make = (f"python -m minidreamer worldmodels --preset {preset.name} --out "
                f"runs/wm_{preset.name} --ship {source}")
        vae, rnn, starts = load_shipped(run, source, make)
        os.makedirs(args.out, exist_ok=True)
    else:
        vae, rnn, starts = pipeline(run, args.out, args.seed, args.ship,
                                    f"{command} --seed {args.seed} --ship {args.ship}")
    rows, configs = [], []

    def row(config, r, k):
        rows.append({"temperature": config.temperature,
                     "inputs": W.controller_tag(config).split("_")[1], "round": k,
                     "dream_mean": r["dream"].mean(), "dream_std": r["dream"].std(),
                     "real_mean": r["real"].mean(), "real_std": r["real"].std(),
                     "episodes": len(r["real"]), "generations": len(r["history"]),
                     "evolve_s": float(r["evolve_s"]), "real_s": float(r["real_s"])})
        print(json.dumps({k: v if k in ("inputs", "temperature") else round(float(v), 1)
                          for k, v in rows[-1].items()}), flush=True)

    for tau in args.temperatures or [run.controller.temperature]:
        configs.append(dataclasses.replace(
            run.controller, temperature=tau, use_h=not args.z_only, use_c=not args.z_only,
            generations=args.generations or run.controller.generations))
        row(configs[-1], W.evolve_and_score(run, args.out, vae, rnn, starts, configs[-1],
                                            args.seed, workers=workers), 0)
    for k, r in enumerate(iterate(run, args.out, vae, configs[0], args.seed, workers=workers)
                          if run.rounds else [], 1):
        row(configs[0], r, k)
    table = args.table or os.path.join(args.out, "temperatures.csv")
    command += (f" --table {table} --temperatures {' '.join(str(c.temperature) for c in configs)}"
                f" --rounds {run.rounds} --seed {args.seed}{' --z-only' if args.z_only else ''}"
                f"{f' --generations {args.generations}' if args.generations else ''}"
                f"{f' --eval-episodes {args.eval_episodes}' if args.eval_episodes else ''}"
                f"{f' --ship {args.ship}' if args.ship else ''}")
    return rows, command, table


def command(args) -> dict:
    """``python -m minidreamer worldmodels``: ``from_args``, then its table.

    Introduced in: notebooks/01_world_models.ipynb
    """
    count = 1 if args.workers is None else args.workers
    # under torchrun the ranks score candidates and rank 0 runs the rest: the others wait while it
    # collects and trains V and M, days at the paper's sizes
    distributed.init("cpu", wait_hours=24 * 7)
    if distributed.world() > 1:
        if count != 1:
            raise ValueError(f"--workers {args.workers} under torchrun: the ranks are the "
                             f"workers; start one process per core with --nproc-per-node")
        if distributed.rank() > 0:
            serve()
            return {"rank": distributed.rank(), "served": True}
    with RankWorkers() if distributed.world() > 1 else Workers(count) as workers:
        rows, command, table = from_args(args, workers)
    return write_table(table, rows, command)
