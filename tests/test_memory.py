"""Notebook 04's plumbing: blackout flags through training, the memory task, warm starts."""

import dataclasses
import json
import os

import numpy as np
import pytest
import torch

from minidreamer import presets
from minidreamer.cli.main import main
from minidreamer.dreamer.agent import save_checkpoint
from minidreamer.dreamer.world_model import world_model_loss
from minidreamer.envs.blackout import (FixedBlackout, GrowingBlackout, RandomBlackout,
                                       blackout_spec, parse_blackout)
from minidreamer.envs.make import make_env
from minidreamer.studies import memory as X
from minidreamer.training.evaluate import evaluate
from minidreamer.training.loop import read_metrics, train_agent
from minidreamer.training.run_config import RunConfig, make_envs

TINY = presets.load_preset("tiny").transformer


def test_blackout_specs_round_trip_and_bad_ones_are_named():
    for schedule in (None, FixedBlackout(1), FixedBlackout(2, 3), RandomBlackout(0.1, 1, 5),
                     GrowingBlackout(0.05, 1000, 200, 8)):
        # repr, not ==: test_envs re-imports envs, and dataclass equality needs the same class
        assert repr(parse_blackout(blackout_spec(schedule))) == repr(schedule)
    with pytest.raises(ValueError, match=r"blackout 'dark'.*fixed:START"):
        parse_blackout("dark")
    with pytest.raises(ValueError, match=r"growing takes PROB:WARMUP_STEPS:STEPS_PER_FRAME"):
        parse_blackout("growing:0.1")
    with pytest.raises(ValueError, match=r"prob=2.0 must lie in \[0, 1\]"):
        parse_blackout("random:2")


def test_occluded_catch_shows_the_ball_only_where_it_starts_and_lands():
    env = make_env("minidreamer/Catch-v0", size=16, height=5, occluded=True)
    plain = make_env("minidreamer/Catch-v0", size=16, height=5)
    obs, info = env.reset(seed=3)
    assert np.array_equal(plain.reset(seed=3)[0], obs) and 0 <= info["ball_col"] < 5
    lit = []
    for _ in range(4):
        a, b = env.step(1)[0], plain.step(1)[0]
        lit.append(((a > 0).sum(), (b > 0).sum()))
    assert all(a < b for a, b in lit[:-1])  # falling: the paddle alone
    assert np.array_equal(a, b)  # landed: ball and paddle drawn again


def test_run_config_takes_one_env_kwargs_per_env_and_names_bad_ones():
    run = RunConfig(size=16, num_envs=2, env_kwargs=({"height": 3}, {"height": 6}))
    envs = make_envs(run, 4)
    assert [e.unwrapped.height for e in envs.envs] == [3, 6, 3, 6]
    with pytest.raises(ValueError, match=r"env_kwargs must be a dict or 2 dicts"):
        RunConfig(num_envs=2, env_kwargs=({"height": 3},))
    with pytest.raises(ValueError, match=r"blackout must be None or a schedule"):
        RunConfig(blackout="fixed:1")


def test_blackout_flags_reach_the_replay_and_the_schedule_resumes(tmp_path):
    run = dataclasses.replace(X.blackout_task(TINY), steps=60, prefill=20, eval_every=60)
    agent = X.make_agent(X.core(TINY.agent, "transformer", blackout="mask"), run)
    train_agent(agent, run, str(tmp_path), progress=False)
    replay = np.load(tmp_path / "replay.npz")
    observed = next(replay[k] for k in replay.files if k.endswith("observed"))
    assert observed.dtype == bool and observed.any() and not observed.all()
    assert read_metrics(str(tmp_path))["blackout_limit"][-1] == run.blackout.length_limit(30)
    envs = make_envs(run, 2, trained_steps=60)  # a resumed run's envs continue the schedule
    assert all(e.total_steps == 30 for e in envs.envs)


def test_masked_strategies_leave_blank_frames_out_of_the_image_loss():
    run = X.blackout_task(TINY)
    for strategy, ignored in (("raw", False), ("prior", True), ("mask", True)):
        agent = X.make_agent(X.core(TINY.agent, "transformer", blackout=strategy), run)
        B, T = 2, 6
        obs = torch.zeros(B, T, *agent.world_model.obs_shape, dtype=torch.uint8)
        batch = {"obs": obs, "action": torch.eye(3)[torch.zeros(B, T, dtype=torch.long)],
                 "reward": torch.zeros(B, T), "is_first": torch.zeros(B, T, dtype=torch.bool),
                 "is_terminal": torch.zeros(B, T, dtype=torch.bool),
                 "observed": torch.ones(B, T, dtype=torch.bool)}
        batch["is_first"][:, 0] = True
        batch["observed"][:, 3:] = False
        torch.manual_seed(0)
        blank = world_model_loss(agent.world_model, **batch)[1]["loss_image"]
        batch["obs"] = batch["obs"].clone()
        batch["obs"][:, 4] = 255  # what a blanked frame holds must not matter ...
        torch.manual_seed(0)
        bright = world_model_loss(agent.world_model, **batch)[1]["loss_image"]
        assert torch.isclose(blank, bright).item() == ignored, strategy


def test_warm_start_loads_the_short_memory_weights(tmp_path):
    run = X.memory_task(TINY)
    short = X.make_agent(X.core(TINY.agent, "transformer", memory_length=1), run)
    path = str(tmp_path / "short.pt")
    save_checkpoint(short, path)
    long = X.start(X.core(TINY.agent, "transformer", TINY.long_memory), run, str(tmp_path / "l"),
                   warm_start=path)
    assert long.world_model.dynamics.config.memory_length == TINY.long_memory
    for (k, a), b in zip(short.state_dict().items(), long.state_dict().values()):
        assert torch.equal(a, b), k


def test_warm_start_of_the_world_model_alone_keeps_a_fresh_actor_and_critic(tmp_path):
    run = X.memory_task(TINY)
    short = X.make_agent(X.core(TINY.agent, "transformer", memory_length=1), run)
    with torch.no_grad():  # a trained parent's actor and critic differ from a fresh one's
        for p in short.actor_critic.parameters():
            p.add_(1.0)
    path = str(tmp_path / "short.pt")
    save_checkpoint(short, path)
    config = X.core(TINY.agent, "transformer", TINY.long_memory)
    long = X.start(config, run, str(tmp_path / "l"), warm_start=path,
                   warm_parts=("world_model",))
    fresh = X.make_agent(config, run)
    for (k, a), b in zip(short.world_model.state_dict().items(),
                         long.world_model.state_dict().values()):
        assert torch.equal(a, b), k
    for (k, a), b in zip(fresh.actor_critic.state_dict().items(),
                         long.actor_critic.state_dict().values()):
        assert torch.equal(a, b), k
    assert not long.actor_critic.actor_opt.state_dict()["state"]
    for p in short.world_model.parameters():  # a parent whose Adam has taken a step
        p.grad = torch.zeros_like(p)
    short.wm_opt.step()
    save_checkpoint(short, path)
    inherits = X.start(config, run, str(tmp_path / "a"), warm_start=path)
    assert int(next(iter(inherits.wm_opt.state_dict()["state"].values()))["step"]) == 1
    weights = X.start(config, run, str(tmp_path / "w"), warm_start=path, warm_optimisers=False)
    assert not weights.wm_opt.state_dict()["state"]  # fresh Adam: the core's warm-up runs again
    assert all(torch.equal(a, b) for a, b in zip(short.world_model.parameters(),
                                                 weights.world_model.parameters()))
    with pytest.raises(ValueError, match="parts=\\('critic',\\): name one or both of"):
        X.start(config, run, str(tmp_path / "m"), warm_start=path, warm_parts=("critic",))


def test_memory_task_trains_every_core_and_scores_each_height(tmp_path):
    run = dataclasses.replace(X.memory_task(TINY), steps=40, prefill=20, eval_every=40)
    for dynamics, memory in (("gru", None), ("transformer", 1)):
        agent, summary = X.train(X.core(TINY.agent, dynamics, memory), run,
                                 str(tmp_path / dynamics), progress=False)
        rates = X.success_rates(agent, run, TINY.heights, episodes=4)
        assert rates.shape == (len(TINY.heights),) and ((0 <= rates) & (rates <= 1)).all()
        assert X.seconds_per_update(str(tmp_path / dynamics)) > 0
        again, second = X.train(X.core(TINY.agent, dynamics, memory), run,
                                str(tmp_path / dynamics), progress=False)  # finished: loads
        assert second["updates"] == summary["updates"]
    with pytest.raises(ValueError, match=r"heights=\(3,\): give one height >= 2 per env"):
        dataclasses.replace(TINY, heights=(3,))


def test_cli_trains_a_transformer_under_blackouts_and_evaluates_it(tmp_path, capsys):
    out = str(tmp_path / "run")
    argv = ["train", "--env", "minidreamer/Catch-v0", "--preset", "tiny", "--out", out,
            "--dynamics", "transformer", "--memory-length", "2", "--blackout-strategy", "prior",
            "--blackout", "random:0.3:1:2", "--env-arg", "height=5"]
    assert main(argv) == 0
    saved = json.load(open(os.path.join(out, "config.json")))
    assert saved["run"]["blackout"] == "random:0.3:1:2" and saved["core"]["memory_length"] == 2
    capsys.readouterr()
    assert main(["eval", "--checkpoint", f"{out}/checkpoint.pt", "--episodes", "2"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["episodes"] == 2
    with pytest.raises(ValueError, match=r"--env-arg 'height': write KEY=INT"):
        main(argv[:-1] + ["height"])


def test_memory_check_reads_only_h_and_scores_held_out_episodes():
    # A transformer with M = 1 builds h_t from step t-1 alone: from step 2 on, nothing of frame
    # 0 (the only frame that shows the ball before it lands) can be in h_t, so a read-out that
    # is held out and reads only h must stay near chance (1 in 5) there. Margin: chance + 5
    # standard errors of 300 held-out episodes.
    run = X.memory_task(TINY)
    agent = X.make_agent(X.core(TINY.agent, "transformer", memory_length=1), run, seed=0)
    check = X.memory_check(agent, run, height=6, episodes=600)
    assert len(check["column"]) == 5 and 0.0 <= check["landing"] <= 1.0
    assert max(check["column"][1:]) < 0.2 + 5 * (0.2 * 0.8 / 300) ** 0.5, check
    # the read-out itself: a column written into the features is read back, noise is not
    g = torch.Generator().manual_seed(0)
    column = torch.randint(0, 5, (600,), generator=g)
    noise = torch.randn(600, 32, generator=g)
    written = torch.cat([torch.nn.functional.one_hot(column, 5).float(), noise], 1)
    assert X._held_out_accuracy(written, column, 5) > 0.95
    assert X._held_out_accuracy(noise, column, 5) < 0.2 + 5 * (0.2 * 0.8 / 300) ** 0.5
