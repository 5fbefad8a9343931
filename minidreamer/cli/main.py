"""The command line: ``train``, ``eval`` (Dreamer), ``worldmodels`` (the 2018 pipeline),
``blackouts`` (notebook 04's blank-inputs experiment), ``ablations`` (notebook 05's Pacman
study) and ``suite`` (the default agent on envs nobody tuned it for).

    python -m minidreamer train --env minidreamer/Catch-v0 --preset small --out runs/catch
    python -m minidreamer eval --checkpoint runs/catch/checkpoint.pt --episodes 100
    python -m minidreamer worldmodels --preset small --out runs/wm --temperatures 1.0 1.15
    python -m minidreamer worldmodels --preset long --from data/worldmodels_long --out runs/c1
    python -m minidreamer blackouts --preset small --out runs/blackouts --steps 12000
    python -m minidreamer ablations --env ALE/MsPacman-v5 --preset small --out runs/ablations
    python -m minidreamer suite --preset small --out runs/suite --table data/suite_small.csv

``train`` resumes when ``--out`` already holds a checkpoint of the same config; ``worldmodels``
skips every stage whose artefact is already in ``--out``.

Introduced in: notebooks/03_dreamer.ipynb
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading

from minidreamer import distributed
from minidreamer.cli import studies, worldmodels
from minidreamer.cli.parser import build_parser
from minidreamer.dreamer.agent import load_checkpoint
from minidreamer.envs.blackout import parse_blackout
from minidreamer.envs.games import SIZES
from minidreamer.machine import COMPILE_VAR, PRECISION_VAR, check_precision
from minidreamer.run_folder import load_run, setup_run, write_run_config
from minidreamer.training.evaluate import evaluate
from minidreamer.training.loop import check_out_dir, train_agent
from minidreamer.training.parallel import check_ranks


def _env_kwargs(pairs: list[str]) -> dict:
    kwargs = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        if not key or not value.lstrip("-").isdigit():
            raise ValueError(f"--env-arg {pair!r}: write KEY=INT, e.g. height=8")
        kwargs[key] = int(value)
    return kwargs


def sigterm_as_interrupt(signum, frame):
    """SIGTERM (``kill``, ``timeout``, a cluster's preemption, a container stop) is handled as
    Ctrl-C is: the training loops write their checkpoint and replay, then the command ends.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    raise KeyboardInterrupt(f"signal {signum}")


def train(args) -> dict:
    """``python -m minidreamer train``: a run folder from the preset and the flags, trained (or
    resumed) until its steps; a folder of another env or config is refused before anything is
    written to it.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if args.size is not None and args.size not in SIZES:
        raise ValueError(f"--size {args.size}: use a power of two in {SIZES}")
    check_out_dir(args.out)
    distributed.init(args.device)  # under torchrun: join the other ranks (else nothing)
    core = {"dynamics": args.dynamics, "memory_length": args.memory_length,
            "blackout": args.blackout_strategy, "decoder": False if args.no_decoder else None}
    fields = {"env_kwargs": _env_kwargs(args.env_arg), "blackout": parse_blackout(args.blackout),
              "replay": args.replay.replace("-", "_"),
              **({} if args.size is None else {"size": args.size})}
    preset, agent, run = setup_run(args.env, args.preset, args.device, args.seed, args.steps,
                                   core, fields, args.set)
    checkpoint = os.path.join(args.out, "checkpoint.pt")

    def check_and_write():  # rank 0 alone reads and writes the folder
        if os.path.exists(checkpoint):  # another env's or config's run, or another number of
            extra = load_checkpoint(agent, checkpoint)  # ranks: refused before its config.json
            check_ranks(int(extra.get("ranks", 1)), args.out)  # is overwritten
        write_run_config(args.out, preset.name, run, core, args.set)

    distributed.on_main(check_and_write)
    return train_agent(agent, run, args.out)


def evaluate_run(args) -> dict:
    """``python -m minidreamer eval``: the returns of a run folder's agent over whole episodes.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if not os.path.exists(args.checkpoint):
        raise FileNotFoundError(f"no checkpoint at {args.checkpoint!r}")
    agent, run, extra = load_run(args.checkpoint, args.device)
    # blackouts, if the run had them, at the schedule's level where training stopped
    returns = evaluate(agent, run, args.episodes, greedy=args.greedy, seed=args.seed,
                       trained_steps=int(extra.get("step", 0)))
    return {"env": run.env_id, "episodes": len(returns), "greedy": args.greedy, "seed": args.seed,
            "mean": float(returns.mean()), "std": float(returns.std()),
            "positive": float((returns > 0).mean()),  # Catch: the fraction caught
            "trained_steps": int(extra.get("step", 0))}


def diagnose_run(args) -> dict:
    """``python -m minidreamer diagnose``: ``studies.diagnose``'s checks, printed, and returned.

    Introduced in: notebooks/06_your_env.ipynb
    """
    from minidreamer.studies.diagnose import diagnose, flat_row, report
    from minidreamer.studies.tables import command_line, write_csv

    results = [diagnose(folder) for folder in args.folders]
    for result in results:
        print(report(result), flush=True)
    if args.table:  # one row per folder, every column from every check
        rows = [flat_row(r) for r in results]
        fields = list(dict.fromkeys(k for row in rows for k in row))
        write_csv(args.table, [{k: row.get(k, "") for k in fields} for row in rows],
                  command_line(["diagnose", *args.folders, "--table", args.table]), fields)
    return {"folders": len(results), "table": args.table}


COMMANDS = {"train": train, "eval": evaluate_run, "diagnose": diagnose_run,
            "worldmodels": worldmodels.command,
            "blackouts": studies.blackouts, "ablations": studies.ablations,
            "suite": studies.suite, "baselines": studies.baselines, "explore": studies.explore}


def main(argv: list[str] | None = None) -> int:
    """Run one command; bad input raises ValueError naming the value.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if threading.current_thread() is threading.main_thread():  # only it may set handlers
        signal.signal(signal.SIGTERM, sigterm_as_interrupt)
    args = build_parser().parse_args(argv)
    if getattr(args, "precision", None) is not None:  # every agent reads it (machine.precision)
        os.environ[PRECISION_VAR] = check_precision(args.precision, " (--precision)")
    if getattr(args, "compile", False):  # Dreamer reads it (machine.compile_enabled)
        os.environ[COMPILE_VAR] = "1"
    result = COMMANDS[args.command](args)
    if distributed.rank() == 0:  # under torchrun, one line for the run
        print(json.dumps(result))
    return 0


def run(argv: list[str] | None = None) -> int:
    """``main`` as a shell command: bad input prints ``error: ...`` and exits 2, an interrupt
    exits 130 with what finished saved, instead of a traceback.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    try:
        return main(argv)
    except (ValueError, FileNotFoundError) as e:  # bad input: a message, not a traceback
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM between runs of suite / blackouts / ...
        print(f"interrupted{f': {e}' if str(e) else ''}; what finished is saved, the same "
              f"command goes on from there", file=sys.stderr)
        return 130
