"""Write docs/results.md from the result tables in data/ (``make results``).

    python docs/make_results.py            # rewrites docs/results.md
    python docs/make_results.py --check    # exits 1 if docs/results.md is not what it would write

First the suite's summary (``suite_summary``: per env, the default agent's seeds beside the
Stable-Baselines3 baseline's at the same env steps), then one section per ``data/*.csv``, ``## <file stem>`` (so ``results.md#suite_small`` links to it): the
table's one-line description (``DESCRIPTIONS``, the same sentence as its row of data/README.md),
the table itself, and below it the distinct (command, machine, date) of its rows. Columns that
hold lists of numbers are left out of the table and named under it. The output depends on the
CSV files alone (sorted, no timestamps), so regenerating it gives the same bytes.
"""

from __future__ import annotations

import argparse
import csv
import math
import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
PROVENANCE = ("command", "machine", "date")

DESCRIPTIONS = {
    "blackout_strategies_small": "Notebook 04's blank-inputs experiment at four seeds: how much "
    "the transformer agent catches under growing blackouts with each strategy (raw, prior, "
    "mask), and a control trained without blackouts.",
    "cartpole_pair_curves_small": "Learning curves of three CartPole runs with DreamerV3's "
    "entropy bonus and train ratio 64: evaluations every 2000 env steps, the actor's entropy and "
    "the return scale, copied from each run's metrics.csv.",
    "cartpole_probes_small": "The default agent on CartPole (and a few Catch and Road rows) with "
    "one or two settings changed, each against the default's seeds.",
    "default_lead_small": "The entropy bonus 3e-4 (and train ratio 64 for the gymnasium envs) "
    "tried on the rest of the suite: Pendulum, MiniGrid, Catch, Dodge and Road.",
    "explore_probes_small": "Where notebook 07's explorers go (`benchmarks/explore.py`): after "
    "each of three reward-free deployments under `small`, the four-rooms world's coverage, the "
    "cells each explorer visited, how far its episodes got and its policy entropy, for random "
    "play and Plan2Explore with settings changed.",
    "memory7_eval500_small": "The memory-7 checkpoints (occluded Catch, height 9) of both cores "
    "scored again over 500 greedy episodes from each of two evaluation seeds.",
    "precision_catch_small": "Catch under `small` in float32 and in bfloat16, three seeds, "
    "before and after the precision setting existed: training time and scores.",
    "precision_worldmodels_small": "Notebook 01's V and M under `small` in float32 and in "
    "bfloat16, two seeds: the last 100 updates' losses and each stage's wall time.",
    "prior_heads_probes_small": "The reward and continue heads also trained on the prior's "
    "features (`world_model.prior_heads=1`) on the memory task: the world model alone and the "
    "whole agent, both cores.",
    "ranks_catch_small": "Catch under `small` trained data-parallel on two ranks (`torchrun "
    "--nproc-per-node 2`), 6000 env steps per rank, three seeds, scored over 100 sampled and 100 "
    "greedy episodes.",
    "reward_probe_small": "The default agent's world model fitted offline to 10,000 steps of "
    "random play (`benchmarks/reward_probe.py`), no actor: every few hundred updates, whether its "
    "reward head predicts the rewarded steps and how far its decoder is from drawing what moves, with "
    "and without the conv norm, on the pixel navigation env, Catch and the memory env.",
    "scale_cpu": "Throughput with one process and with two on one machine "
    "(`benchmarks/scale.py`): the small Catch agent's env steps and updates per second with one "
    "rank and two, and CMA-ES candidates scored per minute with one worker and two.",
    "suite_baselines_small": "Stable-Baselines3's model-free agents (DQN, SAC, PPO, or a "
    "recurrent PPO for the memory task; rl-baselines3-zoo's settings) on the suite's envs at the suite's "
    "env steps and seeds, 100 sampled and 100 greedy episodes a row.",
    "suite_conv_norm0_small": "The default agent without its conv layers' channel norm "
    "(`--set world_model.conv_norm=0`) at the suite's budgets: on the first suite's pixel envs "
    "and the pixel navigation env at seed 0, and on the pixel navigation env with frames at "
    "32 x 32 (`run.size=32`) at three seeds.",
    "suite_diagnosis_small": "What the default agent's runs on the wider suite's envs show when "
    "they do not learn (`python -m minidreamer diagnose`): the rewards and successes in the "
    "replay, whether the reward head predicts at least half of each reward with its sign, the "
    "actor's entropy, the return scale, and the decoder's error on what moves.",
    "suite_prior_heads0_small": "The suite of the default agent before `prior_heads = 1` became "
    "its default: six envs, three to five seeds.",
    "suite_threshold_small": "The default agent rerun on the suite's envs that have gymnasium's "
    "`reward_threshold` (CartPole-v1's 475), to record when its evaluations during training "
    "first reached it: three seeds, scored as the suite scores them.",
    "suite_small": "The suite of the default agent: six envs it was not tuned for and three of "
    "the wider suite (MountainCar, CueRecall, GoalGrid), three to five seeds, 100 sampled and 100 "
    "greedy episodes a row.",
    "transformer_long_memory_small": "The world model alone on occluded Catch with longer hidden "
    "spans (memory 15 and 31): the ball's column read from h at every hidden step, GRU against "
    "transformer.",
    "transformer_memory_small": "Whole agents on the memory task (occluded Catch at memory 7, 15 "
    "and 31, and plain Catch): how much each core catches and what its h remembers.",
    "transformer_probes_small": "Screens of the transformer core's settings (GTrXL gates, their "
    "bias, the learning-rate warm-up) with the world model alone on occluded Catch of height 9.",
    "transformer_warm_start_small": "A warm start at memory 7: an M = 1 parent's weights loaded "
    "into an M = 16 agent, against the same agent from scratch.",
    "worldmodels_rounds_small": "Notebook 01's World Models recipe at three seeds with two rounds "
    "of the iterative procedure: dream and real-game survival after each round.",
    "worldmodels_shipped_seeds": "Controllers evolved only in the dream of the shipped V and M "
    "(`data/worldmodels_long/`), one row per CMA-ES seed, scored over 100 real episodes.",
    "worldmodels_spread_small": "One round of the iterative procedure played by C and noisy "
    "copies of it (`--round-spread`), at spreads 0.1 and 0.2 and five seeds.",
    "worldmodels_temperatures_long": "The dream temperature swept on the shipped V and M: a "
    "controller evolved at each temperature, scored in the dream and in the real game.",
    "worldmodels_temperatures_small": "The dream temperature swept with notebook 01's V and M "
    "under `small`: a controller evolved at each temperature, scored in the dream and the real "
    "game.",
}

INTRO = (
    "# Results\n\n"
    "Generated by `make results` (`docs/make_results.py`) from the tables in `data/`; do not edit "
    "by hand. Each section is one CSV file: what it holds, every row of it, and the commands, "
    "machines and dates that made its rows (the columns `command`, `machine` and `date` of the "
    "file). [data/README.md](../data/README.md) lists every file in `data/` with its size and "
    "the command that makes it; the notebooks and the study reports in `docs/studies/` say what "
    "the numbers show.\n"
)


def is_list(value: str) -> bool:
    """A value that is a list of numbers, e.g. ``0.98 0.91 0.85``."""
    parts = value.split()
    if len(parts) < 3:
        return False
    try:
        [float(p) for p in parts]
    except ValueError:
        return False
    return True


def cell(value: str) -> str:
    """A table cell. A float written with five or more decimals is shown to four significant
    digits, never in exponent form (3.816202516766668 -> 3.816, 12345.678 -> 12346); the CSV
    keeps every digit."""
    if re.fullmatch(r"-?\d+\.\d{5,}", value):
        number = float(value)
        digits = 4 if abs(number) < 1 else max(0, 3 - int(math.log10(abs(number))))
        value = f"{number:.{digits}f}"
    return value.replace("|", "\\|").replace("\n", " ")


def section(path: pathlib.Path) -> str:
    stem = path.stem
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        fields, rows = list(reader.fieldnames or []), list(reader)
    data = [c for c in fields if c not in PROVENANCE]
    wide = [c for c in data if any(is_list(r[c]) for r in rows)]
    shown = [c for c in data if c not in wide]
    out = [f"## {stem}", "", DESCRIPTIONS.get(stem, "(no description: add one to "
                                                    "DESCRIPTIONS in docs/make_results.py)"),
           "", f"`data/{path.name}`, {len(rows)} rows.", "",
           "| " + " | ".join(shown) + " |", "|" + "---|" * len(shown)]
    out += ["| " + " | ".join(cell(r[c]) for c in shown) + " |" for r in rows]
    if wide:
        out += ["", "Left out of the table (lists of numbers, in the CSV): "
                + ", ".join(f"`{c}`" for c in wide) + "."]
    made = list(dict.fromkeys(tuple(r.get(k, "") or "unknown" for k in PROVENANCE)
                              for r in rows))
    out += ["", "Made by:", ""]
    out += [f"- `{cell(c)}` — {m}, {d}" for c, m, d in made]
    return "\n".join(out) + "\n"


def read(path: pathlib.Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def short(x: float) -> str:
    """Three significant figures or so, the way a per-seed list reads: 443, 21.1, 0.95."""
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.1f}" if abs(x) >= 10 else f"{x:.2f}"


def suite_summary(root: pathlib.Path = ROOT) -> str:
    """Per env of ``suite_small.csv`` (default agent) and ``suite_baselines_small.csv``: each
    seed's sampled mean and the mean over seeds, side by side at the same env steps."""
    ours = [r for r in read(root / "data" / "suite_small.csv")
            if (r.get("settings") or "default") == "default"]
    rows = read(root / "data" / "suite_baselines_small.csv")
    base = [r for r in rows if r["algo"] != "random"]
    randoms = [r for r in rows if r["algo"] == "random"]
    out = ["## suite_summary", "", "The default agent beside what a user would pick instead: a "
           "Stable-Baselines3 agent with rl-baselines3-zoo's settings, at the same env steps "
           "(`python -m minidreamer baselines`), and random play (`--random`). Each seed's mean "
           "return over the row's sampled episodes, then the mean over seeds; the rows are in "
           "[suite_small](#suite_small)"
           + (" and [suite_baselines_small](#suite_baselines_small)." if base else
              ". No baseline has been run yet (`python -m minidreamer baselines --preset small "
              "--table data/suite_baselines_small.csv`)."),
           "", "| env | env steps | ours, per seed | ours, mean | baseline | baseline, per seed |"
           " baseline, mean | random |", "|---|---|---|---|---|---|---|---|"]
    for env in dict.fromkeys([r["env"] for r in ours] + [r["env"] for r in base]):
        cols = [f"`{env.split(':')[-1]}`"]
        mine, theirs, chance = ([r for r in rows if r["env"] == env]
                                for rows in (ours, base, randoms))
        cols.append(" / ".join(dict.fromkeys(r["steps"] for r in mine + theirs)))
        for rows, named in ((mine, False), (theirs, True)):
            means = [float(r["return_mean"]) for r in rows]
            if named:
                cols.append(" / ".join(dict.fromkeys(r["algo"] for r in rows)) or "—")
            cols += [" · ".join(short(m) for m in means) or "—",
                     short(sum(means) / len(means)) if means else "—"]
        chance = [float(r["return_mean"]) for r in chance]
        cols.append(short(sum(chance) / len(chance)) if chance else "—")
        out.append("| " + " | ".join(cols) + " |")
    timed = root / "data" / "suite_threshold_small.csv"  # reruns that record the threshold
    return "\n".join(out + threshold_table(ours + (read(timed) if timed.exists() else []),
                                            base)) + "\n"


def threshold_table(ours: list[dict], base: list[dict]) -> list[str]:
    """The envs with gymnasium's ``reward_threshold``: when each seed's evaluations during
    training first reached it (rows made before the column existed are left out; reruns of
    ours that record it are in ``suite_threshold_small.csv``)."""
    timed = [r for r in ours + base if r.get("threshold")]
    if not timed:
        return []
    out = ["", "Steps to the env's registered `reward_threshold` (gymnasium's \"solved\"): the "
           "env steps of the first evaluation during training (the preset's `eval_episodes` "
           "sampled episodes every `eval_every` steps) whose mean reached it, per seed.", "",
           "| env | threshold | ours, per seed | baseline, per seed |", "|---|---|---|---|"]
    for env in dict.fromkeys(r["env"] for r in timed):
        cells = [" · ".join(r["threshold_steps"] for r in rows if r["env"] == env
                            and r.get("threshold")) or "—" for rows in (ours, base)]
        threshold = next(r["threshold"] for r in timed if r["env"] == env)
        out.append(f"| `{env.split(':')[-1]}` | {short(float(threshold))} | "
                   + " | ".join(cells) + " |")
    return out


def render(root: pathlib.Path = ROOT) -> str:
    """The text of docs/results.md, from ``root/data/*.csv``."""
    sections = [section(p) for p in sorted((root / "data").glob("*.csv"))]
    return "\n".join([INTRO, suite_summary(root)] + sections)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare, do not write")
    args = parser.parse_args()
    target = ROOT / "docs" / "results.md"
    text = render()
    if args.check:
        same = target.exists() and target.read_text() == text
        print("docs/results.md is up to date" if same else "docs/results.md differs: make results")
        return 0 if same else 1
    target.write_text(text)
    print(f"wrote {target.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
