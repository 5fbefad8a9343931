"""Reward-free exploration: the disagreement, the cascade, frozen deployments, zero-shot tasks."""

import copy
import dataclasses

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from minidreamer import presets
from minidreamer.explore import deployments as D
from minidreamer.explore import rooms
from minidreamer.explore.ensemble import Ensemble, ExploreConfig, RewardScale
from minidreamer.explore.population import diversity
from minidreamer.training.collect import collect
from minidreamer.training.replay import Replay


def tiny_run(**explore):
    run = presets.load_preset("tiny").explore
    return dataclasses.replace(run, explore=dataclasses.replace(run.explore, **explore))


# ---- the world


def test_four_rooms_is_a_plain_gymnasium_env_whose_frames_tell_the_cell():
    env = rooms.FourRooms()
    check_env(env)
    for cell in rooms.free_cells():
        obs, _ = env.reset(options={"start": cell})
        assert tuple(rooms.cell_of(obs)) == cell
        assert tuple(rooms.cell_of(obs.transpose(2, 0, 1))) == cell  # channels first too
    assert len(rooms.free_cells()) == 53
    env.reset()
    obs, *_ = env.step(2)  # left from the corner: the border, it stays put
    assert tuple(rooms.cell_of(obs)) == rooms.START
    env.reset(options={"start": (2, 2)})
    assert tuple(rooms.cell_of(env.step(3)[0])) == (2, 2)  # right into the wall at column 3
    with pytest.raises(ValueError, match="not a free cell"):
        env.reset(options={"start": (3, 3)})
    with pytest.raises(ValueError, match="not one of"):
        rooms.FourRooms(task="kitchen")


def test_a_task_pays_one_on_its_target_and_nothing_else_and_the_world_pays_nothing():
    target = rooms.TARGETS["top-left"]
    env, free = rooms.FourRooms(task="top-left"), rooms.FourRooms()
    env.reset(options={"start": (1, 2)})
    free.reset(options={"start": (1, 2)})
    obs, reward, terminated, truncated, _ = env.step(1)  # down onto (2, 2)
    assert reward == 1.0 and not terminated and free.step(1)[1] == 0.0
    assert rooms.task_reward(obs, "top-left") == 1.0 and rooms.task_reward(obs, "top-right") == 0
    assert env.step(3)[1] == 1.0  # right: the wall, so it stays on the target
    assert tuple(rooms.cell_of(obs)) == target


# ---- Plan2Explore's disagreement


def test_disagreement_is_zero_for_identical_members_and_grows_with_their_spread():
    torch.manual_seed(0)
    ensemble = Ensemble(ExploreConfig(members=4, units=8, layers=1), 6, 5)
    for member in ensemble.members[1:]:
        member.load_state_dict(ensemble.members[0].state_dict())
    deter = torch.randn(3, 7, 6)
    assert ensemble.disagreement(deter).shape == (3, 7)
    assert torch.allclose(ensemble.disagreement(deter), torch.zeros(3, 7))
    spreads = []
    for scale in (0.01, 0.1, 1.0):
        spread = copy.deepcopy(ensemble)
        with torch.no_grad():
            for k, member in enumerate(spread.members):
                member.net[-1].bias += scale * k
        spreads.append(float(spread.disagreement(deter).mean().detach()))
    assert 0 < spreads[0] < spreads[1] < spreads[2]


def test_the_ensemble_learns_its_targets_and_the_reward_scale_makes_rewards_of_order_one():
    torch.manual_seed(0)
    ensemble = Ensemble(ExploreConfig(members=2, units=16, layers=1, lr=1e-2), 4, 3)
    deter = torch.randn(8, 5, 4)
    target = torch.zeros(8, 5, 1, 3)
    target[..., 0, 0] = 1.0
    losses = [ensemble.update(deter, target) for _ in range(100)]
    assert losses[-1] < 0.1 * losses[0]
    scale = RewardScale()
    out = scale(torch.full((10,), 0.02))
    assert torch.allclose(out, torch.ones(10))


# ---- CASCADE


def test_diversity_is_the_mean_distance_to_the_k_nearest_earlier_final_states():
    finals = torch.tensor([[0.0, 0.0], [10.0, 0.0]])
    earlier = torch.tensor([[1.0, 0.0], [3.0, 0.0], [0.0, 4.0]])
    assert torch.allclose(diversity(finals, earlier, 2), torch.tensor([2.0, 8.0]))
    assert torch.equal(diversity(finals, None, 2), torch.zeros(2))
    # k beyond the pool: all of it
    assert torch.allclose(diversity(finals, earlier, 10),
                          torch.tensor([(1 + 3 + 4) / 3, (9 + 7 + 116 ** 0.5) / 3]))


def _update_metrics(agent, population, batch, seed=0):
    torch.manual_seed(seed)
    terms, post, start, start_cont = agent.world_model_step(copy.deepcopy(batch))
    return population.update(agent.world_model, start, start_cont, post)


def _setup(cascade):
    run = tiny_run(population=3, cascade=cascade)
    agent, population, env = D.new_explorer(run.agent, run.explore, seed=0)
    replay = Replay()
    collect(env, replay, 60, None, seed=0, progress=False)
    batch = replay.sample(4, 8, np.random.default_rng(0))
    return agent, population, batch


def _perturbed(population, i):
    out = copy.deepcopy(population)
    with torch.no_grad():
        for p in out.explorers[i].actor.parameters():
            p.add_(torch.randn_like(p))
    return out


@pytest.mark.parametrize("cascade", [0.5, 0.0])
def test_explorer_i_depends_on_the_explorers_before_it_and_on_none_after(cascade):
    agent, population, batch = _setup(cascade)
    rewards = [f"explorer{i}_imagined_reward" for i in range(3)]
    base = _update_metrics(copy.deepcopy(agent), copy.deepcopy(population), batch)
    after = _update_metrics(copy.deepcopy(agent), _perturbed(population, 2), batch)
    assert [base[k] for k in rewards[:2]] == [after[k] for k in rewards[:2]]  # none after it
    before = _update_metrics(copy.deepcopy(agent), _perturbed(population, 0), batch)
    assert before[rewards[0]] != base[rewards[0]]  # explorer 0 itself changed
    if cascade > 0:  # explorer 1's diversity is measured against explorer 0's dreams
        assert before[rewards[1]] != base[rewards[1]]
    else:  # a naive population: explorer 1 does not look at explorer 0
        assert before[rewards[1]] == base[rewards[1]]


def test_explorers_with_a_uniform_start_play_every_move_alike_before_any_training():
    for uniform in (True, False):
        run = tiny_run(population=2, uniform_start=uniform)
        _, population, _ = D.new_explorer(run.agent, run.explore, seed=0)
        features = torch.randn(16, population.explorers[0].actor.net.net[0].in_features)
        probs = [explorer.actor(features).probs for explorer in population.explorers]
        flat = all(torch.allclose(p, torch.full_like(p, 0.25)) for p in probs)
        assert flat == uniform  # random weights favour some moves over others


# ---- deployments and zero-shot


def test_policies_and_world_model_do_not_change_during_a_deployment():
    run = tiny_run()
    agent, population, env = D.new_explorer(run.agent, run.explore, seed=0)
    before = copy.deepcopy(population.state_dict()), copy.deepcopy(agent.state_dict())
    replay = Replay()
    D.deploy(agent, population, env, replay, 30, seed=0)
    assert len(replay) >= 30
    for saved, now in zip(before, (population.state_dict(), agent.state_dict())):
        assert all(torch.equal(saved[k], now[k]) for k in saved)


def test_zero_shot_steps_no_real_env_with_a_task_reward_before_its_evaluation(monkeypatch):
    steps, scoring = [], [False]
    real_step, real_score = rooms.FourRooms.step, D.score

    def step(self, action):
        steps.append((self.task, scoring[0]))
        return real_step(self, action)

    def score(*args, **kwargs):
        scoring[0] = True
        try:
            return real_score(*args, **kwargs)
        finally:
            scoring[0] = False

    monkeypatch.setattr(rooms.FourRooms, "step", step)
    monkeypatch.setattr(D, "score", score)
    rows = D.run_method(tiny_run(), "cascade", seed=0)
    assert any(task is not None for task, _ in steps)  # the evaluations did happen
    assert all(during for task, during in steps if task is not None)
    assert all(task is None for task, during in steps if not during)
    assert len(rows) == 2 * len(rooms.TARGETS)


def test_every_method_runs_under_tiny_and_reports_each_deployment_and_task():
    run = tiny_run()
    for method in D.METHODS:
        rows = D.run_method(run, method, seed=1)
        assert [(r["deployment"], r["task"]) for r in rows] == [
            (d, t) for d in (1, 2) for t in rooms.TARGETS]
        for r in rows:
            assert r["method"] == method and r["env_steps"] == r["deployment"] * run.steps
            assert 0 < r["coverage"] <= 1 and np.isfinite(r["model_error"])
            assert 0 <= r["task_return"] <= rooms.MAX_STEPS
        coverages = [r["coverage"] for r in rows]
        assert coverages == sorted(coverages)  # the replay only grows
    with pytest.raises(ValueError, match="not one of"):
        D.run_method(run, "curious", seed=0)


def test_the_cli_writes_a_row_per_method_seed_deployment_and_task_and_resumes(tmp_path, capsys):
    from minidreamer.cli.main import main
    from minidreamer.studies.tables import read_csv

    table = tmp_path / "explore.csv"
    argv = ["explore", "--preset", "tiny", "--out", str(tmp_path), "--table", str(table),
            "--methods", "random", "task-trained", "--seeds", "0"]
    assert main(argv) == 0
    rows = read_csv(str(table))
    assert [r["method"] for r in rows] == ["random"] * 8 + ["task-trained"] * 4
    assert all(r["command"].startswith("python -m minidreamer explore") for r in rows)
    reference = [r for r in rows if r["method"] == "task-trained"]
    assert all(int(r["env_steps"]) >= 80 for r in reference)  # the explorers' 2 x 40 steps
    assert main(argv) == 0  # done already: nothing is run again
    assert len(read_csv(str(table))) == 12
    with pytest.raises(ValueError, match="methods must be among"):
        main(["explore", "--preset", "tiny", "--out", str(tmp_path), "--methods", "greedy"])


def test_the_maps_count_visits_and_draw_the_disagreement_over_the_free_cells():
    import matplotlib

    matplotlib.use("Agg")
    from minidreamer.explore import maps

    run = tiny_run()
    agent, population, env = D.new_explorer(run.agent, run.explore, seed=0)
    replay = Replay()
    paths = D.deploy(agent, population, env, replay, 50, seed=0)
    assert len(paths) == run.explore.population
    counts = maps.visits(paths)
    assert np.nansum(counts) == len(replay)  # every stored frame, on the cell it shows
    assert np.isnan(counts[rooms.wall_map()]).all()
    assert all((episode[0] == rooms.START).all() for explorer in paths for episode in explorer)
    disagreement = maps.disagreement_map(agent, population)
    free = ~rooms.wall_map()
    assert np.isfinite(disagreement[free]).all() and (disagreement[free] > 0).all()
    assert np.isnan(disagreement[~free]).all()
    assert maps.draw_maps({"a": counts, "b": disagreement}, "t").axes
    assert maps.draw_paths(paths, "t").axes
