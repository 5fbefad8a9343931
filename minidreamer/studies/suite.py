"""The suite: one default agent, one set of hyperparameters, on envs nobody tuned it for.

``python -m minidreamer suite`` trains the preset's agent on each env of ``SUITE`` at each seed
(through ``folder.setup_run`` and ``run.train_agent``, exactly what ``train`` does), scores it over
the run's ``final_eval_episodes`` (100 under ``small``), and writes one CSV row per env and seed.
Importing this module registers ``MiniGrid-DoorKey-5x5-RGB-v0``: the MiniGrid task from pixels,
the way a user brings an env with a wrapper of its own (the CLI names it
``minidreamer.studies.suite:MiniGrid-DoorKey-5x5-RGB-v0``, gymnasium's ``module:id`` form).

References:
    [MG] Chevalier-Boisvert et al., "Minigrid & Miniworld", 2023, arXiv:2306.13831.

Introduced in: notebooks/06_your_env.ipynb
"""

from __future__ import annotations

import dataclasses
import os
import time

import gymnasium
import numpy as np

from minidreamer.studies.tables import read_csv, write_csv


def pixel_minigrid(env_id: str = "MiniGrid-DoorKey-5x5-v0", tile_size: int = 8,
                   **kwargs) -> gymnasium.Env:
    """A MiniGrid env seen from above as RGB frames, ``(5 * 8, 5 * 8, 3)`` for a 5x5 grid [MG].

    MiniGrid's observations are a ``Dict`` of a symbolic partial view, a direction and a
    mission; its ``RGBImgObsWrapper`` draws the whole grid and ``ImgObsWrapper`` keeps the frame.

    Introduced in: notebooks/06_your_env.ipynb
    """
    try:
        import minigrid  # noqa: F401  (registers the MiniGrid-* ids)
        from minigrid.wrappers import ImgObsWrapper, RGBImgObsWrapper
    except ImportError as e:
        raise ImportError("MiniGrid is not installed: pip install -r environment.txt") from e
    return ImgObsWrapper(RGBImgObsWrapper(gymnasium.make(env_id, **kwargs), tile_size=tile_size))


if "MiniGrid-DoorKey-5x5-RGB-v0" not in gymnasium.registry:
    # 10 * 5 * 5 = 250 steps, MiniGrid's own limit for this grid [MG]; reward 1 - 0.9 t / 250
    gymnasium.register("MiniGrid-DoorKey-5x5-RGB-v0", entry_point=pixel_minigrid,
                       max_episode_steps=250)

# env id -> its budget, in multiples of the preset's env steps for it (small: 20k for the
# gymnasium envs, the tiny games' notebook budgets). Budgets, not hyperparameters: every env gets
# the preset's one default agent (presets.small's "*" entry; the tiny games' entries too).
# The second half are kinds the first lacked (minidreamer.studies.suite_envs): sparse reward
# in classic control, pixel navigation, pixel memory, a layout drawn anew each episode, a second
# Atari game at a fifth of the preset's Atari budget.
SUITE = {"CartPole-v1": 1, "Pendulum-v1": 1,
         "minidreamer.studies.suite:MiniGrid-DoorKey-5x5-RGB-v0": 2,
         "minidreamer/Catch-v0": 1, "minidreamer/Dodge-v0": 1, "minidreamer/Road-v0": 1,
         "MountainCar-v0": 1, "minidreamer.studies.suite_envs:GoalGrid-v0": 1.5,
         "minidreamer.studies.suite_envs:CueRecall-v0": 1,
         "minidreamer.studies.suite_envs:MiniGrid-SimpleCrossingS9N1-RGB-v0": 2.5,
         "ALE/Boxing-v5": 0.2}
COLUMNS = ("env", "seed", "steps", "updates", "train_minutes", "episodes", "return_mean",
           "return_std", "positive", "greedy_mean", "greedy_std", "threshold", "threshold_steps",
           "settings")


def reward_threshold(env_id: str) -> float | None:
    """The return at which gymnasium counts ``env_id`` solved (its registered
    ``reward_threshold``: CartPole-v1 475, MountainCar-v0 -110), or None where it names none.

    Introduced in: notebooks/06_your_env.ipynb
    """
    from minidreamer.envs.adapt import gymnasium_make

    if env_id.startswith("ALE/"):
        import ale_py

        gymnasium.register_envs(ale_py)
    env = gymnasium_make(env_id)  # made, not looked up: "module:Id" registers on import
    threshold = env.spec.reward_threshold if env.spec is not None else None
    env.close()
    return threshold


def steps_to_threshold(steps, returns, threshold: float | None) -> int | str:
    """The env steps of the first evaluation whose mean return reaches ``threshold``: ``""``
    without a threshold, ``"never"`` when no evaluation reached it.

    Introduced in: notebooks/06_your_env.ipynb
    """
    if threshold is None:
        return ""
    reached = [int(s) for s, r in zip(steps, returns) if r >= threshold]
    return reached[0] if reached else "never"


def suite_row(env_id: str, seed: int, preset_name: str | None, out_dir: str,
              budget: float = 1.0, progress: bool = True, settings: list[str] | None = None
              ) -> dict:
    """Train (or resume) one env at one seed in ``out_dir`` and score it: one row of the table.

    ``budget``: env steps in multiples of the preset's for this env. ``settings``: changes to
    the preset's agent (``folder.apply_settings``, the CLI's ``--set``), the same for every env.

    ``return_*``: sampled actions (the policy as trained), ``greedy_*``: its mode; ``positive``:
    the fraction of sampled episodes with a return above 0 (Catch's catches, MiniGrid's
    successes). Scores are over ``final_eval_episodes`` episodes, on evaluation seeds that are
    not the training seed. ``threshold_steps``: when the evaluations during training (every
    ``eval_every`` steps, ``eval_episodes`` sampled episodes) first reached the env's
    ``reward_threshold`` (``steps_to_threshold``).

    Introduced in: notebooks/06_your_env.ipynb
    """
    from minidreamer.run_folder import setup_run, write_run_config
    from minidreamer.training.evaluate import evaluate
    from minidreamer.training.loop import read_metrics, train_agent

    preset, agent, run = setup_run(env_id, preset_name, seed=seed, settings=settings)
    if budget != 1:
        run = dataclasses.replace(run, steps=int(run.steps * budget))
    write_run_config(out_dir, preset.name, run, {}, settings)
    summary = train_agent(agent, run, out_dir, progress=progress)
    if summary["interrupted"]:
        raise KeyboardInterrupt(f"suite interrupted in {out_dir}; run it again to resume")
    n = run.final_eval_episodes
    sampled = evaluate(agent, run, n, greedy=False, trained_steps=summary["steps"])
    greedy = evaluate(agent, run, n, greedy=True, trained_steps=summary["steps"])
    threshold, curve = reward_threshold(env_id), read_metrics(out_dir)
    return {"env": env_id, "seed": seed, "steps": summary["steps"], "updates": summary["updates"],
            "train_minutes": summary["seconds"] / 60, "episodes": len(sampled),
            "return_mean": float(sampled.mean()), "return_std": float(sampled.std()),
            "positive": float((sampled > 0).mean()), "greedy_mean": float(greedy.mean()),
            "greedy_std": float(greedy.std()), "threshold": "" if threshold is None else threshold,
            "threshold_steps": steps_to_threshold(curve["step"], curve["eval_sampled"], threshold),
            "settings": " ".join(settings or []) or "default"}


def write_rows(path: str, rows: list[dict], command: str) -> None:
    """The table (rewritten after every row): each row ends with the command that made it, the
    machine and the date (``tables.write_csv``; rows read back keep their own).

    Introduced in: notebooks/06_your_env.ipynb
    """
    write_csv(path, rows, command, COLUMNS)


def _key(row: dict) -> tuple:
    return row["env"], int(row["seed"]), row.get("settings") or "default"


def read_rows(path: str) -> list[dict]:
    """The rows of a suite table (none if there is no file yet).

    Introduced in: notebooks/06_your_env.ipynb
    """
    return read_csv(path) if os.path.exists(path) else []


def check_envs_and_seeds(envs: list[str], seeds: list[int]) -> None:
    """Refuse, by name, envs that are not in ``SUITE`` and seeds below 0.

    Introduced in: notebooks/06_your_env.ipynb
    """
    unknown = [e for e in envs if e not in SUITE]
    if unknown:
        raise ValueError(f"suite envs {unknown} are not in the suite; choose from {list(SUITE)}")
    if not seeds or min(seeds) < 0:
        raise ValueError(f"--seeds must be integers >= 0, got {seeds}")


def run_suite(envs: list[str], seeds: list[int], preset_name: str | None, out_dir: str,
              table: str, command: str, progress: bool = True,
              settings: list[str] | None = None) -> list[dict]:
    """Every env at every seed (``OUT/<env>/seed<k>``, resumed when present), row by row.

    Rows of an env that ``table`` already holds for the same seed and ``settings`` are kept,
    not retrained, so an interrupted suite goes on where it stopped. Give each set of
    ``settings`` its own ``out_dir``: a run folder resumes whatever agent it holds.

    Introduced in: notebooks/06_your_env.ipynb
    """
    check_envs_and_seeds(envs, seeds)
    label = " ".join(settings or []) or "default"
    rows = read_rows(table)
    done = {_key(r) for r in rows}
    for env_id in envs:
        for seed in seeds:
            if (env_id, seed, label) in done:
                continue
            folder = os.path.join(out_dir, env_id.replace("/", "_").replace(":", "_"),
                                  f"seed{seed}")
            t0 = time.time()
            row = suite_row(env_id, seed, preset_name, folder, SUITE[env_id], progress, settings)
            # rows another call wrote meanwhile (calls side by side on one table) are kept
            rows = [r for r in read_rows(table) if _key(r) != _key(row)] + [row]
            write_rows(table, rows, command)
            print(f"{env_id} seed {seed}: {float(rows[-1]['return_mean']):.2f} ± "
                  f"{float(rows[-1]['return_std']):.2f} sampled over {rows[-1]['episodes']} "
                  f"episodes ({time.time() - t0:.0f} s)", flush=True)
    return rows


def summarise(rows: list[dict]) -> dict[str, dict]:
    """Per env: seeds, and the mean, min and max over seeds of each seed's sampled mean.

    Introduced in: notebooks/06_your_env.ipynb
    """
    out = {}
    for env_id in dict.fromkeys(r["env"] for r in rows):
        means = np.array([float(r["return_mean"]) for r in rows if r["env"] == env_id])
        out[env_id] = {"seeds": len(means), "mean": float(means.mean()),
                       "min": float(means.min()), "max": float(means.max())}
    return out


def from_args(args) -> dict:
    """``python -m minidreamer suite``: every env and seed of ``args``, the table, a summary.

    Introduced in: notebooks/06_your_env.ipynb
    """
    from minidreamer import presets

    name = presets.load_preset(args.preset).name
    envs, table = args.envs or list(SUITE), args.table or os.path.join(args.out, "suite.csv")
    command = (f"python -m minidreamer suite --preset {name} --out {args.out} --table {table} "
               f"--envs {' '.join(envs)} --seeds {' '.join(map(str, args.seeds))}"
               + (f" --set {' '.join(args.set)}" if args.set else ""))
    rows = run_suite(envs, args.seeds, name, args.out, table, command, settings=args.set)
    return {"table": table, "rows": len(rows), "summary": summarise(rows)}
