"""The command line's parser: every command and flag, with its help text.

Introduced in: notebooks/03_dreamer.ipynb
"""

from __future__ import annotations

import argparse

REPLAY_CHOICES = ("uniform", "episode-starts", "with-eval")  # RunConfig.replay, with dashes
SET_HELP = ("changes to the preset's agent or run, e.g. world_model.prior_heads=0 "
            "actor_critic.entropy=3e-4 run.train_ratio=64 (PART: world_model, rssm, "
            "actor_critic, transformer, run); kept in the run's config.json")
ABLATION_NAMES = ("baseline", "no_decoder", "episode_starts", "with_eval")  # pacman.ABLATIONS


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
    """The argument parser of every command (``--help`` documents every flag).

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
    ev.add_argument("--seed", type=int, default=10_000, help="seed of the first env's first "
                    "episode (default 10000, as every evaluation during training)")
    ev.add_argument("--device", default=None, help="cpu or cuda (default: cuda if present)")
    dg = sub.add_parser("diagnose", help="why a run has not learned: the rewards its replay "
                        "holds, the reward head's sign on them, the actor's entropy, the return "
                        "scale")
    dg.add_argument("folders", nargs="+", help="run folders (of train --out, or suite's "
                    "OUT/<env>/seed<k>)")
    dg.add_argument("--table", default=None, help="also write one CSV row per folder here")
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
    wm.add_argument("--workers", type=int, default=None, help="processes that score each "
                    "generation's candidates and the real episodes, e.g. one per core (the same "
                    "controller as one process; under torchrun the ranks are the workers)")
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
    ex = sub.add_parser("explore", help="notebook 07's experiment: reward-free exploration "
                        "(random, plan2explore, population, cascade) in FourRooms-v0 over "
                        "deployments, each task scored zero-shot, beside a task-trained agent: "
                        "one CSV row per method, seed, deployment and task")
    add_preset(ex)
    ex.add_argument("--out", required=True, help="folder of the task-trained reference's runs")
    ex.add_argument("--methods", nargs="+", default=None, help="among random plan2explore "
                    "population cascade task-trained (default: all)")
    ex.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="(default: 0 1 2)")
    ex.add_argument("--table", default=None, help="CSV of the results; rows already there are "
                    "kept (default: OUT/explore.csv)")
    ba = sub.add_parser("baselines", help="a Stable-Baselines3 agent (DQN, SAC or recurrent "
                        "PPO, rl-baselines3-zoo's settings) on suite envs at the suite's steps: "
                        "one CSV row per env and seed (data/suite_baselines_small.csv); needs "
                        "pip install -e '.[baselines]'")
    add_preset(ba)
    ba.add_argument("--envs", nargs="+", default=None,
                    help="env ids of minidreamer.studies.suite.SUITE (default: all)")
    ba.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="(default: 0 1 2)")
    ba.add_argument("--table", required=True, help="CSV of the results; rows already there are "
                    "kept")
    ba.add_argument("--random", action="store_true", help="random play's rows instead (algo "
                    "'random', the reference each row is read against)")
    return parser
