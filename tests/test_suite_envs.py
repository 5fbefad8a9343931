"""The suite's own envs behave as their docstrings say, and the agent takes them as any env."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from minidreamer.envs.make import make_env
from minidreamer.studies.suite import SUITE
from minidreamer.studies.suite_envs import MOVES, CueRecall, GoalGrid


@pytest.mark.parametrize("env", [GoalGrid(), CueRecall()], ids=["GoalGrid", "CueRecall"])
def test_envs_pass_gymnasiums_checker_with_channels_last_frames(env):
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8


def walk_to_goal(env):
    """The moves from the agent's cell to the goal's: rows first, then columns."""
    (dr, dc) = env.goal - env.agent
    return [1 if dr > 0 else 0] * abs(dr) + [3 if dc > 0 else 2] * abs(dc)


def test_goal_grid_rewards_reaching_the_goal_less_the_later_it_is_reached():
    env = GoalGrid()
    env.reset(seed=3)
    moves = walk_to_goal(env)
    for i, a in enumerate(moves):
        _, reward, terminated, truncated, _ = env.step(a)
        assert terminated == (i == len(moves) - 1) and not truncated
    assert reward == pytest.approx(1 - 0.9 * len(moves) / env.max_steps)


def test_goal_grid_keeps_the_agent_in_the_grid_and_cuts_off_at_max_steps():
    env = GoalGrid(cells=4, max_steps=5)
    env.reset(seed=0)
    env.agent, env.goal = np.array([0, 0]), np.array([3, 3])
    for t in range(5):
        _, reward, terminated, truncated, _ = env.step(0)  # up, into the border
        assert (env.agent == [0, 0]).all() and reward == 0 and not terminated
        assert truncated == (t == 4)


def test_goal_grid_draws_new_places_per_seed_and_shows_them():
    env = GoalGrid()
    places = set()
    for seed in range(20):
        frame, _ = env.reset(seed=seed)
        places.add((*env.agent, *env.goal))
        row, col = env.agent * env.cell_px + 4
        assert tuple(frame[row, col]) == (50, 110, 255)
        assert not (env.agent == env.goal).all()
    assert len(places) > 15
    assert MOVES.shape == (4, 2)


def play_cue_recall(env, seed, answer):
    frames = [env.reset(seed=seed)[0]]
    total, steps, done = 0.0, 0, False
    while not done:
        action = answer(env) if steps == env.delay + 1 else 1 - answer(env)
        frame, reward, done, truncated, _ = env.step(action)
        frames.append(frame)
        total, steps = total + reward, steps + 1
    return frames, total, steps


def test_cue_recall_rewards_naming_the_cue_after_the_delay_and_nothing_before():
    env = CueRecall(delay=12)
    for seed in range(6):
        frames, total, steps = play_cue_recall(env, seed, answer=lambda e: e.cue)
        assert total == 1.0 and steps == 14  # cue, 12 blank frames, query, answer
        assert play_cue_recall(env, seed, answer=lambda e: 1 - e.cue)[1] == -1.0


def test_cue_recall_query_frame_does_not_tell_the_answer():
    env = CueRecall(delay=12)
    seen = {}
    for seed in range(20):
        frames, _, _ = play_cue_recall(env, seed, answer=lambda e: e.cue)
        seen.setdefault(env.cue, []).append(frames)
    assert set(seen) == {0, 1}
    red, blue = seen[0][0], seen[1][0]
    assert not np.array_equal(red[0], blue[0])  # the cue differs
    for t in range(1, 14):  # every later frame is the same for either cue
        assert np.array_equal(red[t], blue[t])
    assert red[1].max() == 0 and red[13].max() > 0  # blank during the delay, then the query


def test_envs_reject_bad_arguments_and_actions():
    with pytest.raises(ValueError, match="cells=1"):
        GoalGrid(cells=1)
    with pytest.raises(ValueError, match="delay=-1"):
        CueRecall(delay=-1)
    env = GoalGrid()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action 4"):
        env.step(4)


def test_crossing_draws_a_new_layout_each_episode():
    env = gymnasium.make("minidreamer.studies.suite_envs:MiniGrid-SimpleCrossingS9N1-RGB-v0")
    walls = set()
    for seed in range(8):
        frame, _ = env.reset(seed=seed)
        grey = (frame == 100).all(-1)  # MiniGrid draws walls grey
        walls.add(grey.tobytes())
    assert frame.shape == (72, 72, 3) and len(walls) > 3


@pytest.mark.parametrize("env_id", [e for e in SUITE if ":" in e and "suite_envs" in e])
def test_the_agent_takes_the_new_suite_envs_as_any_env(env_id):
    env = make_env(env_id, size=None)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, 64, 64) and obs.dtype == np.uint8


def test_steps_to_threshold_is_the_first_evaluation_that_reaches_it():
    from minidreamer.studies.suite import reward_threshold, steps_to_threshold

    steps, returns = [2000, 4000, 6000, 8000], [100.0, 480.0, 300.0, 500.0]
    assert steps_to_threshold(steps, returns, 475.0) == 4000
    assert steps_to_threshold(steps, returns, 501.0) == "never"
    assert steps_to_threshold(steps, returns, None) == ""
    assert reward_threshold("CartPole-v1") == 475.0 and reward_threshold("Pendulum-v1") is None
    assert reward_threshold("minidreamer.studies.suite_envs:GoalGrid-v0") is None
