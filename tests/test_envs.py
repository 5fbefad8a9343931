"""Tests of registration, the Blackout wrapper and its schedules, and make_env for every family."""

import importlib
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from minidreamer.envs.blackout import Blackout, FixedBlackout, GrowingBlackout, RandomBlackout
from minidreamer.envs.make import make_env
import minidreamer.envs as envs


def test_reimport_does_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when an id is registered twice
        importlib.reload(envs)
    assert all(env_id in gymnasium.registry for env_id in envs.GAMES)


@pytest.mark.parametrize("env_id", sorted(envs.GAMES))
def test_check_env_under_blackout(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # check_env warns that the env is wrapped: it is on purpose
        check_env(Blackout(gymnasium.make(env_id), RandomBlackout(0.3, 1, 4)))
        check_env(Blackout(gymnasium.make(env_id), FixedBlackout(start=1)))


def blackout_run(schedule, steps, seed=0, **kwargs):
    """Flags and frames from a Blackout Dodge and the same Dodge unwrapped, in lockstep."""
    wrapped = Blackout(gymnasium.make("minidreamer/Dodge-v0", **kwargs), schedule)
    plain = gymnasium.make("minidreamer/Dodge-v0", **kwargs)
    obs_w, info = wrapped.reset(seed=seed)
    obs_p, _ = plain.reset(seed=seed)
    flags, frames_w, frames_p = [info["observed"]], [obs_w], [obs_p]
    actions = np.random.default_rng(seed).integers(3, size=steps)
    for a in actions:
        obs_w, _, term, trunc, info = wrapped.step(int(a))
        obs_p = plain.step(int(a))[0]
        if term or trunc:  # same seed and actions so far: unseeded resets stay in lockstep
            obs_w, info = wrapped.reset()
            obs_p, _ = plain.reset()
        flags.append(info["observed"])
        frames_w.append(obs_w)
        frames_p.append(obs_p)
    return np.array(flags), np.stack(frames_w), np.stack(frames_p), wrapped


def runs_of_false(flags):
    """Lengths of the maximal runs of False in a bool sequence."""
    edges = np.diff(np.concatenate([[0], (~flags).astype(int), [0]]))
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


def test_fixed_blackout_shows_only_the_first_frame():
    env = Blackout(gymnasium.make("minidreamer/Catch-v0"), FixedBlackout(start=1, length=None))
    plain = gymnasium.make("minidreamer/Catch-v0")
    obs, info = env.reset(seed=5)
    np.testing.assert_array_equal(obs, plain.reset(seed=5)[0])
    flags, done = [info["observed"]], False
    while not done:
        obs, _, term, trunc, info = env.step(1)
        real = plain.step(1)[0]
        done = term or trunc
        flags.append(info["observed"])
        assert real.any() and not obs.any()
    assert flags == [True] + [False] * 9


def test_fixed_blackout_window():
    flags, frames_w, frames_p, _ = blackout_run(FixedBlackout(start=2, length=3), 8)
    assert flags.tolist() == [True, True, False, False, False, True, True, True, True]
    assert not frames_w[~flags].any()
    np.testing.assert_array_equal(frames_w[flags], frames_p[flags])


def test_random_blackout_respects_lengths():
    # One endless episode, so no run of blank frames is cut short by a reset.
    endless = dict(spawn_prob=0.0, max_steps=10**6)
    flags, frames_w, frames_p, _ = blackout_run(RandomBlackout(0.2, 3, 6), 3000, 1, **endless)
    lengths = runs_of_false(flags)
    assert len(lengths) > 50 and lengths.min() >= 3 and lengths.max() <= 6
    assert set(lengths.tolist()) == {3, 4, 5, 6}  # every allowed length occurs
    assert not frames_w[~flags].any()
    np.testing.assert_array_equal(frames_w[flags], frames_p[flags])


def test_random_blackout_is_seeded():
    a = blackout_run(RandomBlackout(0.2, 1, 5), 300, seed=3)[0]
    b = blackout_run(RandomBlackout(0.2, 1, 5), 300, seed=3)[0]
    c = blackout_run(RandomBlackout(0.2, 1, 5), 300, seed=4)[0]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_growing_blackout_schedule():
    schedule = GrowingBlackout(prob=0.3, warmup_steps=500, steps_per_frame=100, max_length=5)
    assert [schedule.length_limit(n) for n in (0, 499, 500, 599, 600, 899, 10**6)] == \
        [0, 0, 1, 1, 2, 4, 5]
    flags, _, _, env = blackout_run(schedule, 2000, 2, spawn_prob=0.0, max_steps=10**6)
    assert env.total_steps == 2000 and env.max_blackout_length == 5
    assert flags[:501].all()  # nothing blanked during the warmup
    later = runs_of_false(flags[1000:])
    assert later.max() == 5 and later.min() >= 1


@pytest.mark.parametrize("make, match", [
    (lambda: RandomBlackout(1.5, 1, 3), "prob=1.5"),
    (lambda: RandomBlackout(0.1, -1, 3), "min_length=-1"),
    (lambda: RandomBlackout(0.1, 4, 3), "max_length=3"),
    (lambda: FixedBlackout(start=-2), "start=-2"),
    (lambda: FixedBlackout(start=0, length=-1), "length=-1"),
    (lambda: GrowingBlackout(-0.1, 10, 10), "prob=-0.1"),
    (lambda: GrowingBlackout(0.1, 10, 0), "steps_per_frame=0"),
])
def test_schedule_validation(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_make_env_tiny_games_and_action_repeat():
    env = make_env("minidreamer/Catch-v0", size=32, action_repeat=3)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (1, 32, 32) and obs.dtype == np.uint8
    assert env.unwrapped.ball_row == 0
    calls = [env.step(1) for _ in range(3)]  # 9 game steps: the episode
    assert [c[2] for c in calls] == [False, False, True] and calls[-1][1] in (-1.0, 1.0)
    assert env.unwrapped.ball_row == 9


@pytest.mark.parametrize("env_id, size, match", [
    ("minidreamer/Catch-v0", 48, "size=48"),
    ("ALE/MsPacman-v5", 84, "size=84"),
    ("CartPole-v1", 48, "size=48"),
    ("Nope-v0", 64, "gymnasium cannot make 'Nope-v0'"),
    ("minidreamer/Nope-v0", 64, "minidreamer/Nope-v0"),
    ("ALE/NoSuchGame-v5", 64, "ALE/NoSuchGame-v5"),
    ("VizdoomNoSuch-v1", 64, "VizdoomNoSuch-v1"),
])
def test_make_env_bad_arguments(env_id, size, match):
    with pytest.raises(ValueError, match=match):
        make_env(env_id, size=size)


def step_a_few(env, n=20):
    obs, _ = env.reset(seed=0)
    for _ in range(n):
        obs, reward, term, trunc, _ = env.step(env.action_space.sample())
        assert obs.dtype == np.uint8 and obs.shape == env.observation_space.shape
        if term or trunc:
            obs, _ = env.reset()
    return obs


@pytest.mark.parametrize("env_id", ["ALE/MsPacman-v5", "ALE/Pacman-v5"])
def test_make_env_atari(env_id):
    env = make_env(env_id, size=64)
    assert env.observation_space.shape == (1, 64, 64)
    assert step_a_few(env).std() > 0  # a real picture of the maze, not a blank
    env.close()


def test_make_env_atari_colour():
    env = make_env("ALE/MsPacman-v5", size=32, grey=False)
    assert step_a_few(env, 3).shape == (3, 32, 32)
    env.close()


def test_make_env_vizdoom():
    pytest.importorskip("vizdoom")
    env = make_env("VizdoomTakeCover-v1", size=64)
    assert env.observation_space.shape == (1, 64, 64)
    assert step_a_few(env).std() > 0
    env.close()
    env = make_env("VizdoomTakeCover-v1", size=64, grey=False)
    assert step_a_few(env, 3).shape == (3, 64, 64)
    env.close()


def test_random_returns_are_seeded_and_plausible():
    from minidreamer.envs.make import random_returns

    a = random_returns("minidreamer/Catch-v0", 200, seed=3, progress=False, size=16)
    b = random_returns("minidreamer/Catch-v0", 200, seed=3, progress=False, size=16)
    assert a.shape == (200,) and np.array_equal(a, b)
    assert set(np.unique(a)) <= {-1.0, 1.0}
    assert -0.9 < a.mean() < -0.3  # a random paddle rarely ends under the ball
    with pytest.raises(ValueError, match="episodes must be a positive int, got 0"):
        random_returns("minidreamer/Catch-v0", 0)
