"""The commands of the notebooks' larger experiments: ``suite`` (notebook 06), ``ablations``
(notebook 05) and ``blackouts`` (notebook 04), each writing a table whose rows end with the
command that made them, the machine and the date (``studies.tables``).

Introduced in: notebooks/04_transformer.ipynb
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

from minidreamer import presets
from minidreamer.envs.blackout import blackout_spec, parse_blackout
from minidreamer.studies import memory as X
from minidreamer.studies import pacman
from minidreamer.studies.tables import write_csv
from minidreamer.studies.suite import from_args as suite_from_args
from minidreamer.training.evaluate import evaluate


def suite(args) -> dict:
    """``python -m minidreamer suite``: ``studies.suite.from_args``.

    Introduced in: notebooks/06_your_env.ipynb
    """
    return suite_from_args(args)


def baselines(args) -> dict:
    """``python -m minidreamer baselines``: ``studies.baselines.run_baselines``.

    Introduced in: notebooks/06_your_env.ipynb
    """
    from minidreamer.studies.baselines import run_baselines
    from minidreamer.studies.suite import SUITE, summarise

    name = presets.load_preset(args.preset).name
    envs = args.envs or list(SUITE)
    command = (f"python -m minidreamer baselines --preset {name} --table {args.table} "
               f"--envs {' '.join(envs)} --seeds {' '.join(map(str, args.seeds))}"
               + (" --random" if args.random else ""))
    rows = run_baselines(envs, args.seeds, name, args.table, command, args.random)
    return {"table": args.table, "rows": len(rows),
            "summary": summarise([r for r in rows if (r["algo"] == "random") == args.random])}


def explore(args) -> dict:
    """``python -m minidreamer explore``: ``studies.explore.run_explore``.

    Introduced in: notebooks/07_explore.ipynb
    """
    from minidreamer.studies.explore import METHODS, run_explore

    name = presets.load_preset(args.preset).name
    methods, table = args.methods or list(METHODS), args.table or os.path.join(args.out,
                                                                              "explore.csv")
    command = (f"python -m minidreamer explore --preset {name} --out {args.out} --table {table}"
               f" --methods {' '.join(methods)} --seeds {' '.join(map(str, args.seeds))}")
    rows = run_explore(methods, args.seeds, name, args.out, table, command)
    return {"table": table, "rows": len(rows)}


def ablations(args) -> dict:
    """``python -m minidreamer ablations``: one run per variant, then a table row for each.

    Introduced in: notebooks/05_pacman.ipynb
    """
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
    rows = pacman.run_ablations(config, run, args.out, args.variants, episodes)
    for row in rows:
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}),
              flush=True)
    return write_table(args.table or os.path.join(args.out, "table.csv"), rows,
                        f"python -m minidreamer ablations --env {args.env} --preset {preset.name} "
                        f"--out {args.out} --steps {run.steps} --variants "
                        f"{' '.join(args.variants)} --episodes {episodes}")


def blackouts(args) -> dict:
    """``python -m minidreamer blackouts``: one run per seed and strategy, a table row for each.

    The table is rewritten after every row, so an interrupted call keeps what it finished (and a
    rerun reuses the finished runs in ``--out``).

    Introduced in: notebooks/04_transformer.ipynb
    """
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
    rows = []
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
            result = write_table(table, rows, command)
    return result


def write_table(path: str, rows: list[dict], command: str) -> dict:
    """The rows as a CSV, each ending with ``command``, the machine and the date.

    Introduced in: notebooks/04_transformer.ipynb
    """
    write_csv(path, rows, command)
    return {"table": path, "rows": len(rows)}
