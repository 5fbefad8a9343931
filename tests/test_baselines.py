"""The suite's baselines: which SB3 agent each kind of env gets, and a clear error without SB3.

Training one needs the optional dependency (``pip install -e '.[baselines]'``); those tests are
skipped without it, the rest run everywhere.
"""

import sys

import numpy as np
import pytest

from minidreamer.cli.main import main
from minidreamer.studies import baselines
from minidreamer.studies.suite import SUITE

GRID = "minidreamer.studies.suite_envs:GoalGrid-v0"
CUE = "minidreamer.studies.suite_envs:CueRecall-v0"


def test_each_kind_of_env_gets_its_algorithm_and_the_zoos_settings():
    algo, source, settings = baselines.baseline_for("CartPole-v1", 20_000)
    assert algo == "DQN" and settings["train_freq"] == 256 and "zoo" in source
    assert baselines.baseline_for("Pendulum-v1", 20_000)[:1] == ("SAC",)
    assert baselines.baseline_for(CUE, 20_000)[0] == "RecurrentPPO"
    # continuous actions on frames: PPO, not SAC's gradient step of a CNN every env step
    algo, _, settings = baselines.baseline_for("minidreamer/Road-v0", 12_000)
    assert algo == "PPO" and settings["n_steps"] == 128
    algo, _, settings = baselines.baseline_for(GRID, 30_000)
    # frames: the zoo's Atari DQN, learning from a tenth of the budget instead of 100,000 steps
    assert algo == "DQN" and settings["learning_starts"] == 3000
    assert settings["learning_rate"] == baselines.ZOO_DQN_FRAMES["learning_rate"]


def test_every_suite_env_has_a_baseline():
    for env_id in SUITE:
        assert baselines.baseline_for(env_id, 1000)[0] in ("DQN", "SAC", "PPO", "RecurrentPPO")


def test_small_frames_and_channels_first_frames_reach_sb3_channels_last_and_large_enough():
    env = baselines.baseline_env("minidreamer/Catch-v0")
    obs, _ = env.reset(seed=0)
    assert obs.shape[-1] in (1, 3) and min(obs.shape[:2]) >= 36


def test_linear_schedules_decay_from_the_zoos_value_to_zero():
    schedule = baselines._schedule("lin_2.5e-4")
    assert schedule(1.0) == pytest.approx(2.5e-4) and schedule(0.0) == 0.0
    assert baselines._schedule(0.3) == 0.3


def test_without_stable_baselines3_the_error_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    with pytest.raises(ImportError, match=r"pip install -e '\.\[baselines\]'"):
        baselines.make_model("DQN", "CartPole-v1", {}, seed=0)


def test_unknown_envs_and_bad_seeds_are_refused(tmp_path):
    table = str(tmp_path / "b.csv")
    with pytest.raises(ValueError, match="not in the suite"):
        main(["baselines", "--preset", "tiny", "--table", table, "--envs", "Nope-v0"])
    with pytest.raises(ValueError, match="--seeds"):
        main(["baselines", "--preset", "tiny", "--table", table, "--envs", "CartPole-v1",
              "--seeds", "-1"])


def test_baselines_command_writes_one_row_per_env_and_seed_and_keeps_them(tmp_path):
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("sb3_contrib")
    from minidreamer.studies.tables import read_csv

    table = str(tmp_path / "b.csv")
    argv = ["baselines", "--preset", "tiny", "--table", table, "--envs", "CartPole-v1", CUE,
            "--seeds", "0", "1"]
    assert main(argv) == 0
    rows = read_csv(table)
    assert [(r["env"], r["seed"]) for r in rows] == [
        ("CartPole-v1", "0"), ("CartPole-v1", "1"), (CUE, "0"), (CUE, "1")]
    assert {r["algo"] for r in rows} == {"DQN", "RecurrentPPO"}
    assert all(r["command"].startswith("python -m minidreamer baselines") for r in rows)
    assert all(int(r["steps"]) == 60 for r in rows)  # tiny: the "*" entry's 60 env steps
    # scored as it trains where the env has a reward_threshold (CartPole's 475), not reached
    assert [(r["threshold"], r["threshold_steps"]) for r in rows] == [("475.0", "never")] * 2 + [
        ("", "")] * 2
    first = open(table).read()
    assert main(argv) == 0 and open(table).read() == first  # nothing retrained
    # random play's rows join the same table, beside (not over) the trained ones
    assert main(argv[:-3] + ["--seeds", "0", "--random"]) == 0
    rows = read_csv(table)
    randoms = [r for r in rows if r["algo"] == "random"]
    assert [(r["env"], r["seed"], r["steps"]) for r in randoms] == [
        ("CartPole-v1", "0", "0"), (CUE, "0", "0")]
    assert len(rows) == 6 and "--random" in randoms[0]["command"]
    # CartPole: at least 8 steps of reward 1 an episode; CueRecall: +1 or -1 once an episode
    assert float(randoms[0]["return_mean"]) >= 8
    assert -1 <= float(randoms[1]["return_mean"]) <= 1 and randoms[1]["greedy_mean"] == ""


def test_continuous_frames_train_a_ppo_row(tmp_path):
    pytest.importorskip("stable_baselines3")
    from minidreamer.studies.tables import read_csv

    table = str(tmp_path / "b.csv")
    assert main(["baselines", "--preset", "tiny", "--table", table, "--envs",
                 "minidreamer/Road-v0", "--seeds", "0"]) == 0
    (row,) = read_csv(table)
    assert row["algo"] == "PPO" and row["hyperparameters"] == "zoo ppo atari"
    assert int(row["episodes"]) > 0 and row["greedy_mean"] != ""


def test_random_policy_samples_one_action_per_env_and_is_seeded():
    import gymnasium

    a = baselines.RandomPolicy(gymnasium.spaces.Discrete(5), seed=3)
    b = baselines.RandomPolicy(gymnasium.spaces.Discrete(5), seed=3)
    acts = [a.predict(np.zeros((2, 4)))[0] for _ in range(5)]
    assert all(x.shape == (2,) for x in acts)
    assert [b.predict(np.zeros((2, 4)))[0].tolist() for _ in range(5)] == [x.tolist() for x in acts]


def test_the_evaluation_curve_scores_the_model_every_so_many_steps():
    pytest.importorskip("stable_baselines3")
    model = baselines.make_model("DQN", "CartPole-v1", {"learning_starts": 10}, seed=0)
    callback, curve = baselines.evaluation_curve("CartPole-v1", every=20, episodes=2)
    model.learn(total_timesteps=60, callback=callback)
    assert [step for step, _ in curve] == [20, 40, 60]
    assert all(mean >= 8 for _, mean in curve)  # CartPole pays 1 a step, 8 steps at the least


def test_scoring_during_training_does_not_change_what_is_trained():
    pytest.importorskip("stable_baselines3")
    import torch

    settings = {"learning_starts": 10, "train_freq": 4, "exploration_fraction": 0.5}
    trained = []
    for evaluate in (False, True):
        model = baselines.make_model("DQN", "CartPole-v1", dict(settings), seed=0)
        callback = baselines.evaluation_curve("CartPole-v1", every=40, episodes=2)[0] \
            if evaluate else None
        model.learn(total_timesteps=200, callback=callback)
        trained.append(torch.cat([p.detach().flatten() for p in model.policy.parameters()]))
    assert torch.equal(trained[0], trained[1])  # epsilon and random actions drew the same
