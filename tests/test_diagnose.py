"""``python -m minidreamer diagnose``: the replay's rewards, the reward head's sign, the actor."""

import numpy as np
import pytest

from minidreamer.cli.main import main
from minidreamer.studies import diagnose as D


def stream(rewards, firsts):
    n = len(rewards)
    return {"obs": np.zeros((n, 2), np.float32), "action": np.zeros((n, 1), np.float32),
            "reward": np.asarray(rewards, np.float32), "is_first": np.isin(np.arange(n), firsts),
            "is_terminal": np.zeros(n, bool)}


def test_reward_accuracy_is_balanced_over_the_signs_and_needs_half_the_reward():
    target = np.array([1.0, 1.0, 1.0, -1.0])
    assert D.balanced_sign_accuracy(np.ones(4), target) == 0.5  # one sign for all: 0.5, not 0.75
    assert D.balanced_sign_accuracy(target * 0.6, target) == 1.0
    # a little of every reward is a miss: 0.003 predicted for a reward of 0.6
    assert D.balanced_sign_accuracy(np.full(3, 0.003), np.full(3, 0.6)) == 0.0
    assert D.balanced_sign_accuracy(np.array([0.4, 0.2]), np.array([0.6, 0.6])) == 0.5
    assert D.balanced_sign_accuracy(np.array([1.0, -1.0, 1.0, 1.0]), target) == pytest.approx(
        (2 / 3 + 0) / 2)
    assert D.balanced_sign_accuracy(np.zeros(2), np.array([1.0, 1.0])) == 0.0


def test_reward_events_skip_the_reward_every_step_has_and_balance_the_signs():
    rng = np.random.default_rng(0)
    # MountainCar: -1 at every step is no event
    assert D.rewarded_windows([stream(-np.ones(50), [0])], 4, 10, rng) == {}
    rewards = np.zeros(60)
    rewards[[10, 20, 30, 40]] = 1.0
    rewards[[15, 50]] = -1.0
    batch = D.rewarded_windows([stream(rewards, [0, 25])], 4, 4, rng)
    assert batch["obs"].shape == (4, 4, 2)
    ends = batch["reward"][:, -1]
    assert sorted(ends.tolist()) == [-1.0, -1.0, 1.0, 1.0]  # two of each, not four +
    summary = D.replay_summary([stream(rewards, [0, 25])])
    # the second episode is still running at the end of the stream: not a whole episode
    assert summary["episodes"] == 1 and summary["positive_steps"] == 4
    assert summary["negative_steps"] == 2 and summary["best_return"] == 1.0
    ended = stream(rewards, [0, 25])
    ended["is_terminal"][59] = True
    assert D.replay_summary([ended])["episodes"] == 2
    assert D.replay_summary([ended])["terminated"] == 1


def test_diagnose_reads_a_trained_run_folder(tmp_path, capsys):
    out = str(tmp_path / "catch")
    assert main(["train", "--env", "minidreamer/Catch-v0", "--preset", "tiny", "--out", out]) == 0
    capsys.readouterr()
    table = str(tmp_path / "d.csv")
    assert main(["diagnose", out, "--table", table]) == 0
    printed = capsys.readouterr().out
    assert "reward head, right on" in printed and "actor entropy" in printed
    from minidreamer.studies.tables import read_csv
    (row,) = read_csv(table)
    assert row["env"] == "minidreamer/Catch-v0" and row["seed"] == "0"
    assert row["settings"] == "default"
    assert row["command"] == f"python -m minidreamer diagnose {out} --table {table}"
    assert float(row["actor_entropy_uniform"]) == pytest.approx(np.log(3))
    result = D.diagnose(out)
    replay = result["replay"]
    # Catch ends every episode with +1 or -1: one reward event per terminated episode
    assert replay["episodes"] >= 1 and replay["terminated"] >= replay["episodes"] - 1
    assert replay["positive_steps"] + replay["negative_steps"] >= replay["terminated"]
    head = result["reward_head"]
    assert head["rewarded_windows"] == head["positive"] + head["negative"] > 0
    assert 0 <= head["sign_posterior"] <= 1 and 0 <= head["sign_one_step_ahead"] <= 1
    assert result["actor"]["entropy_uniform"] == pytest.approx(np.log(3))
    decoder = result["decoder"]  # Catch's ball and paddle are what differs from the usual frame
    assert 0 < decoder["object_share"] < 0.5 and decoder["object_contrast"] > 48 / 3
    assert 0 <= decoder["background_error"] and 0 <= decoder["object_error"] <= 255
    assert "decoder: error" in printed and float(row["decoder_object_share"]) > 0
    with pytest.raises(FileNotFoundError, match="no checkpoint.pt in"):
        D.diagnose(str(tmp_path / "nothing"))
