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

import argparse
import dataclasses
import json
import os
import signal
import sys
import threading


def add_preset(parser: argparse.ArgumentParser) -> None:
    """The ``--preset``, ``--precision`` and ``--compile`` flags every training command shares.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    parser.add_argument("--preset", default=None, help="tiny, small, long or paper "
                        "(default: $MINIDREAMER_PRESET, else small)")
    parser.add_argument("--precision", default=None, help="float32, bfloat16 or auto: what the "
                        "updates compute in (default: $MINIDREAMER_PRECISION, else auto: bf16 "
                        "where this machine is measurably faster at it)")
    parser.add_argument("--compile", action="store_true", help="run the actor-critic's losses "
                        "through torch.compile (needs a C++ compiler; compiles for up to a minute "
                        "or two; on a 2-core CPU faster only with one thread: see machine.py)")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of both commands (``--help`` documents every flag).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    parser = argparse.ArgumentParser(prog="python -m minidreamer",
                                     description="Train and evaluate minidreamer agents.")
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train a Dreamer agent (resumes from --out)")
    train.add_argument("--env", required=True, help="env id, e.g. minidreamer/Catch-v0, "
                       "ALE/MsPacman-v5, CartPole-v1, any registered gymnasium id, or "
                       "module:EnvName-v0 (importing module registers it)")
    add_preset(train)
    train.add_argument("--steps", type=int, default=None, help="env steps in total "
                       "(default: the preset's)")
    train.add_argument("--out", required=True, help="run folder: checkpoint.pt, replay.npz, "
                       "metrics.csv, config.json")
    train.add_argument("--size", type=int, default=None, help="frame side, a power of two "
                       "(default: the preset's; for other envs the nearest to their frames)")
    train.add_argument("--seed", type=int, default=0, help="seed of envs, replay and torch")
    train.add_argument("--device", default=None, help="cpu or cuda (default: cuda if present)")
    train.add_argument("--dynamics", choices=("gru", "transformer"), default=None,
                       help="the world model's core (default: the preset's, gru)")
    train.add_argument("--memory-length", type=int, default=None,
                       help="transformer core: tokens each step attends to (default: preset's)")
    train.add_argument("--blackout-strategy", choices=("raw", "prior", "mask"), default=None,
                       help="transformer core: what blank frames do (default: raw)")
    train.add_argument("--blackout", default="none", help="sensor failures: none, fixed:START, "
                       "random:PROB:MIN:MAX or growing:PROB:WARMUP:STEPS_PER_FRAME:MAX")
    train.add_argument("--env-arg", action="append", default=[], metavar="KEY=INT",
                       help="extra env argument, e.g. --env-arg height=8 (repeatable)")
    train.add_argument("--no-decoder", action="store_true", help="the image loss does not "
                       "shape the latent (the Pacman study's decoder ablation)")
    train.add_argument("--set", nargs="+", default=[], metavar="PART.FIELD=VALUE", help=SET_HELP)
    train.add_argument("--replay", choices=REPLAY_CHOICES, default="uniform",
                       help="replayed segments: uniform (DreamerV3), from episode starts, or "
                       "uniform with the evaluation episodes stored too (default: uniform)")
    ev = sub.add_parser("eval", help="score a checkpoint over whole episodes")
    ev.add_argument("--checkpoint", required=True, help="path of a checkpoint.pt")
    ev.add_argument("--episodes", type=int, default=100, help="episodes to play (default 100)")
    ev.add_argument("--greedy", action="store_true", help="play the policy's mode, not samples")
    ev.add_argument("--device", default=None, help="cpu or cuda (default: cuda if present)")
    wm = sub.add_parser("worldmodels", help="World Models on VizDoom Take Cover: collect, "
                        "train V and M, evolve C in the dream at each temperature, score it")
    add_preset(wm)
    wm.add_argument("--out", required=True, help="run folder; stages already there are reused")
    wm.add_argument("--temperatures", type=float, nargs="+", default=None,
                    help="dream temperatures to evolve C at (default: the preset's)")
    wm.add_argument("--z-only", action="store_true", help="C sees z only (the ablation)")
    wm.add_argument("--generations", type=int, default=None,
                    help="CMA-ES generations per controller (default: the preset's)")
    wm.add_argument("--rounds", type=int, default=None,
                    help="rounds of the iterative procedure (C plays, M relearns, C re-evolves) "
                         "after the first temperature's C (default: the preset's)")
    wm.add_argument("--eval-episodes", type=int, default=None,
                    help="real episodes per controller (default: the preset's, 100)")
    wm.add_argument("--table", default=None, help="CSV to write the temperature table to "
                    "(default: OUT/temperatures.csv)")
    wm.add_argument("--seed", type=int, default=0, help="seed of rollouts, training and CMA-ES")
    wm.add_argument("--ship", default=None, help="copy the trained V and M (weights, configs, the "
                    "dreams' start latents, info.json) to this folder, e.g. data/worldmodels_long")
    wm.add_argument("--from", dest="from_dir", default=None, help="a folder of shipped V and M: "
                    "skip collection and training, evolve and score C in their dream")
    bo = sub.add_parser("blackouts", help="notebook 04's blank-inputs experiment at a chosen "
                        "budget: one transformer run per strategy, scored under the blackouts")
    add_preset(bo)
    bo.add_argument("--out", required=True, help="folder of the runs (one per strategy; "
                    "resumed when present)")
    bo.add_argument("--steps", type=int, default=None, help="env steps per run "
                    "(default: the preset's strategy_steps)")
    bo.add_argument("--strategies", nargs="+", choices=("raw", "prior", "mask"),
                    default=["raw", "prior", "mask"], help="blackout strategies to train")
    bo.add_argument("--schedule", default=None, help="the blackout schedule, e.g. "
                    "growing:0.1:1500:100:8 (default: the preset's growing schedule)")
    bo.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds to train each "
                    "strategy with, one run per seed and strategy (default: 0)")
    bo.add_argument("--control", action="store_true", help="also train, per seed, the same "
                    "agent on the same Catch without any blackout (strategy 'control')")
    bo.add_argument("--table", default=None, help="CSV of the results (default: OUT/table.csv)")
    ab = sub.add_parser("ablations", help="notebook 05's Pacman-study ablations: one run per "
                        "variant (decoder off, replay variants), scored after training")
    ab.add_argument("--env", default="ALE/MsPacman-v5", help="env id (default: ALE/MsPacman-v5)")
    add_preset(ab)
    ab.add_argument("--out", required=True, help="folder of the runs (one per variant; resumed "
                    "when present)")
    ab.add_argument("--steps", type=int, default=None, help="env steps per run (default: "
                    "the preset's ablation_steps)")
    ab.add_argument("--variants", nargs="+", choices=ABLATION_NAMES, default=list(ABLATION_NAMES),
                    help="variants to train (default: all)")
    ab.add_argument("--episodes", type=int, default=None, help="episodes scored per variant "
                    "(default: the preset's ablation_episodes)")
    ab.add_argument("--table", default=None, help="CSV of the results (default: OUT/table.csv)")
    su = sub.add_parser("suite", help="the default agent on every env of the suite at each "
                        "seed: one CSV row per env and seed (data/suite_small.csv)")
    add_preset(su)
    su.add_argument("--out", required=True, help="folder of the runs (resumed when present)")
    su.add_argument("--envs", nargs="+", default=None,
                    help="env ids of minidreamer.studies.suite.SUITE "
                    "(default: all)")
    su.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="(default: 0 1 2)")
    su.add_argument("--table", default=None, help="CSV of the results; rows already there are "
                    "kept (default: OUT/suite.csv)")
    su.add_argument("--set", nargs="+", default=[], metavar="PART.FIELD=VALUE", help=SET_HELP)
    return parser


def suite(args) -> dict:
    """``python -m minidreamer suite``: ``suite.from_args``.

    Introduced in: notebooks/06_your_env.ipynb
    """
    from minidreamer.studies.suite import from_args
    return from_args(args)


REPLAY_CHOICES = ("uniform", "episode-starts", "with-eval")  # RunConfig.replay, with dashes
SET_HELP = ("changes to the preset's agent or run, e.g. world_model.prior_heads=0 "
            "actor_critic.entropy=3e-4 run.train_ratio=64 (PART: world_model, rssm, "
            "actor_critic, transformer, run); kept in the run's config.json")
ABLATION_NAMES = ("baseline", "no_decoder", "episode_starts", "with_eval")  # pacman.ABLATIONS


def ablations(args) -> dict:
    """``python -m minidreamer ablations``: one run per variant, then a table row for each.

    Introduced in: notebooks/05_pacman.ipynb
    """
    import time

    from minidreamer import presets
    from minidreamer.studies import pacman

    if args.steps is not None and args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    if args.episodes is not None and args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    preset = presets.load_preset(args.preset)
    episodes = args.episodes or preset.pacman.ablation_episodes
    config, run = preset.dreamer_for(args.env)
    run = pacman.ablation_run(run, preset.pacman)
    if args.steps is not None:
        run = dataclasses.replace(run, steps=args.steps, checkpoint_every=args.steps)
    start = time.time()
    rows = pacman.run_ablations(config, run, args.out, args.variants, episodes)
    for row in rows:
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}),
              flush=True)
    return _write_table(args.table or os.path.join(args.out, "table.csv"), rows,
                        f"python -m minidreamer ablations --env {args.env} --preset {preset.name} "
                        f"--out {args.out} --steps {run.steps} --variants "
                        f"{' '.join(args.variants)} --episodes {episodes}", start)


def blackouts(args) -> dict:
    """``python -m minidreamer blackouts``: one run per seed and strategy, a table row for each.

    The table is rewritten after every row, so an interrupted call keeps what it finished (and a
    rerun reuses the finished runs in ``--out``).

    Introduced in: notebooks/04_transformer.ipynb
    """
    import time

    from minidreamer.studies import memory as X
    from minidreamer import presets
    from minidreamer.envs.blackout import blackout_spec, parse_blackout
    from minidreamer.training.evaluate import evaluate

    preset = presets.load_preset(args.preset)
    tr = preset.transformer
    steps = tr.strategy_steps if args.steps is None else args.steps
    if steps < 1:
        raise ValueError(f"--steps must be >= 1, got {steps}")
    if min(args.seeds) < 0:
        raise ValueError(f"--seeds must be >= 0, got {min(args.seeds)}")
    run = X.blackout_task(dataclasses.replace(tr, strategy_steps=steps))
    if args.schedule is not None:
        run = dataclasses.replace(run, blackout=parse_blackout(args.schedule))
    table = args.table or os.path.join(args.out, "table.csv")
    command = (f"python -m minidreamer blackouts --preset {preset.name} --out {args.out} "
               f"--steps {run.steps} --schedule {blackout_spec(run.blackout)} --strategies "
               f"{' '.join(args.strategies)} --seeds {' '.join(map(str, args.seeds))}"
               + " --control" * args.control)
    start, rows = time.time(), []
    for seed in args.seeds:
        for strategy in args.strategies + ["control"] * args.control:
            seeded, control = dataclasses.replace(run, seed=seed), strategy == "control"
            trained = dataclasses.replace(seeded, blackout=None) if control else seeded
            config = X.core(tr.agent, "transformer", tr.long_memory,
                            blackout="raw" if control else strategy)
            t0 = time.time()
            agent, summary = X.train(config, trained, os.path.join(args.out, f"{strategy}-{seed}"))
            # scored twice: under the final schedule (robustness), and without blackouts (did
            # training on blank frames harm what the agent learned?)
            returns = evaluate(agent, seeded, tr.eval_episodes, greedy=True, trained_steps=steps)
            clean = evaluate(agent, dataclasses.replace(seeded, blackout=None), tr.eval_episodes,
                             greedy=True)
            rows.append({"strategy": strategy, "seed": seed, "steps": summary["steps"],
                         "updates": summary["updates"], "train_minutes": summary["seconds"] / 60,
                         "episodes": len(returns), "return_mean": float(returns.mean()),
                         "caught": float((returns > 0).mean()),
                         "caught_clean": float((clean > 0).mean()),
                         "this_call_s": time.time() - t0})
            print(json.dumps({k: round(v, 3) if isinstance(v, float) else v
                              for k, v in rows[-1].items()}), flush=True)
            result = _write_table(table, rows, command, start)
    return result


def _write_table(path: str, rows: list[dict], command: str, start: float) -> dict:
    """A CSV whose first line is the command that made it and the call's wall time."""
    import csv
    import time

    with open(path, "w", newline="") as f:
        f.write(f"# {command} (this call: {time.time() - start:.0f} s; what was found in --out "
                f"was reused)\n")
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return {"table": path, "rows": len(rows)}


def worldmodels(args) -> dict:
    """``python -m minidreamer worldmodels``: ``cli.worldmodels.from_args``, then its table.

    Introduced in: notebooks/01_world_models.ipynb
    """
    import time

    from minidreamer.cli.worldmodels import from_args

    start = time.time()
    rows, command, table = from_args(args)
    return _write_table(table, rows, command, start)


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


def main(argv: list[str] | None = None) -> int:
    """Run ``train`` or ``eval``; bad input raises ValueError naming the value.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if threading.current_thread() is threading.main_thread():  # only it may set handlers
        signal.signal(signal.SIGTERM, sigterm_as_interrupt)
    args = build_parser().parse_args(argv)
    from minidreamer.machine import COMPILE_VAR, PRECISION_VAR, check_precision
    if getattr(args, "precision", None) is not None:  # every loop reads it (machine.precision)
        os.environ[PRECISION_VAR] = check_precision(args.precision, " (--precision)")
    if getattr(args, "compile", False):  # Dreamer reads it (machine.compile_enabled)
        os.environ[COMPILE_VAR] = "1"
    if args.command in ("worldmodels", "blackouts", "ablations", "suite"):
        command = {"worldmodels": worldmodels, "blackouts": blackouts, "ablations": ablations,
                   "suite": suite}
        print(json.dumps(command[args.command](args)))
        return 0
    from minidreamer.dreamer.agent import load_checkpoint
    from minidreamer.run_folder import load_run, setup_run, write_run_config
    from minidreamer.training.evaluate import evaluate
    from minidreamer.training.loop import train_agent

    from minidreamer.envs.blackout import parse_blackout

    if args.command == "train":
        from minidreamer.envs.games import SIZES
        if args.size is not None and args.size not in SIZES:
            raise ValueError(f"--size {args.size}: use a power of two in {SIZES}")
        core = {"dynamics": args.dynamics, "memory_length": args.memory_length,
                "blackout": args.blackout_strategy, "decoder": False if args.no_decoder else None}
        fields = {"env_kwargs": _env_kwargs(args.env_arg),
                  "blackout": parse_blackout(args.blackout),
                  "replay": args.replay.replace("-", "_"),
                  **({} if args.size is None else {"size": args.size})}
        preset, agent, run = setup_run(args.env, args.preset, args.device, args.seed, args.steps,
                                       core, fields, args.set)
        checkpoint = os.path.join(args.out, "checkpoint.pt")
        if os.path.exists(checkpoint):  # another env's or config's run: refused before
            load_checkpoint(agent, checkpoint)  # its config.json is overwritten
        write_run_config(args.out, preset.name, run, core, args.set)
        summary = train_agent(agent, run, args.out)
        print(json.dumps(summary))
        return 0
    if not os.path.exists(args.checkpoint):
        print(f"error: no checkpoint at {args.checkpoint!r}", file=sys.stderr)
        return 2
    agent, run, extra = load_run(args.checkpoint, args.device)
    # blackouts, if the run had them, at the schedule's level where training stopped
    returns = evaluate(agent, run, args.episodes, greedy=args.greedy,
                       trained_steps=int(extra.get("step", 0)))
    print(json.dumps({"env": run.env_id, "episodes": len(returns), "greedy": args.greedy,
                      "mean": float(returns.mean()), "std": float(returns.std()),
                      "positive": float((returns > 0).mean()),  # Catch: the fraction caught
                      "trained_steps": int(extra.get("step", 0))}))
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
