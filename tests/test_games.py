"""Tests of the tiny numpy games: the gymnasium contract, seeding, rewards and solvability."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from minidreamer.envs.games import CatchEnv, DodgeEnv, RoadEnv
import minidreamer.envs  # noqa: F401  (registers the minidreamer/* ids)

IDS = ["minidreamer/Catch-v0", "minidreamer/Dodge-v0", "minidreamer/Road-v0"]


def rollout(env, seed, actions):
    """Observations, rewards and termination flags of one seeded episode (stops at its end)."""
    obs, _ = env.reset(seed=seed)
    frames, rewards, dones = [obs], [], []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        frames.append(obs)
        rewards.append(r)
        dones.append(term)
        if term or trunc:
            break
    return np.stack(frames), np.array(rewards), np.array(dones)


def random_actions(env, n, seed=0):
    rng = np.random.default_rng(seed)
    if isinstance(env.action_space, gymnasium.spaces.Discrete):
        return [int(a) for a in rng.integers(3, size=n)]
    return list(rng.uniform(-1, 1, (n, 1)).astype(np.float32))


@pytest.mark.parametrize("env_id", IDS)
def test_check_env(env_id):
    check_env(gymnasium.make(env_id).unwrapped, skip_render_check=False)
    check_env(gymnasium.make(env_id, render_mode="rgb_array", size=16).unwrapped)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_trajectory(env_id):
    env_a, env_b = gymnasium.make(env_id), gymnasium.make(env_id)
    actions = random_actions(env_a, 60)
    obs_a, rew_a, done_a = rollout(env_a, 7, actions)
    obs_b, rew_b, done_b = rollout(env_b, 7, actions)
    np.testing.assert_array_equal(obs_a, obs_b)
    np.testing.assert_array_equal(rew_a, rew_b)
    np.testing.assert_array_equal(done_a, done_b)
    obs_c, _, _ = rollout(env_b, 8, actions)  # another seed: another trajectory
    assert obs_c.shape != obs_a.shape or not np.array_equal(obs_c, obs_a)


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("size", [16, 32, 64])
def test_observation_dtype_and_shape(env_id, size):
    env = gymnasium.make(env_id, size=size)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.uint8 and obs.shape == (1, size, size) == env.observation_space.shape
    obs, *_ = env.step(env.action_space.sample())
    assert obs.dtype == np.uint8 and obs.shape == (1, size, size)
    assert obs.max() == 255  # the ball, the agent or the car is always drawn


@pytest.mark.parametrize("cls", [CatchEnv, DodgeEnv, RoadEnv])
@pytest.mark.parametrize("size", [0, 12, 48, 512, 32.0])
def test_bad_size_raises(cls, size):
    with pytest.raises(ValueError, match=f"size={size!r}"):
        cls(size=size)


@pytest.mark.parametrize("action", [3, -1, 1.5])
def test_bad_discrete_action_raises(action):
    env = CatchEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=f"action={action!r}"):
        env.step(action)


@pytest.mark.parametrize("steer", [1.5, -2.0, float("nan")])
def test_bad_steer_raises(steer):
    env = RoadEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"outside Box\(-1, 1"):
        env.step(np.array([steer], np.float32))


def catch_episode(env, seed, toward):
    obs, info = env.reset(seed=seed)
    u, steps, total = env.unwrapped, 0, 0.0
    while True:
        direction = int(np.sign(info["ball_col"] - u.paddle_col)) * (1 if toward else -1)
        if not toward and direction == 0:
            direction = 1 if u.paddle_col < u.width - 1 else -1  # step off the ball's column
        obs, r, term, trunc, info = env.step(direction + 1)
        steps, total = steps + 1, total + r
        if term or trunc:
            return steps, total, term


@pytest.mark.parametrize("height", [5, 10, 20])
def test_catch_oracle_wins_and_avoider_loses(height):
    env = gymnasium.make("minidreamer/Catch-v0", height=height)
    for seed in range(20):
        steps, total, term = catch_episode(env, seed, toward=True)
        assert (steps, total, term) == (height - 1, 1.0, True)
        assert catch_episode(env, seed, toward=False)[1] == -1.0


def test_catch_frame_shows_ball_and_paddle():
    env = CatchEnv(size=32, height=8, width=4)  # cells of exactly 4 x 8 pixels
    obs, info = env.reset(seed=3)
    grid = obs[0, ::4, ::8]  # one pixel per cell -> (8, 4)
    expected = np.zeros((8, 4), np.uint8)
    expected[0, info["ball_col"]] = expected[7, 4 // 2] = 255
    np.testing.assert_array_equal(grid, expected)
    np.testing.assert_array_equal(env.render(), np.repeat(obs[0][:, :, None], 3, axis=2))



def test_catch_rows_draw_a_tall_board_in_fewer_rows():
    # height 15 (14 steps) drawn in 8 rows of 4 pixels: the ball starts in row 0, is hidden while
    # it falls, and lands in the paddle's row, where a board drawn in its own rows has it too
    env = CatchEnv(size=32, height=15, width=4, occluded=True, rows=8)
    obs, info = env.reset(seed=3)
    expected = np.zeros((8, 4), np.uint8)
    expected[0, info["ball_col"]] = expected[7, 4 // 2] = 255
    np.testing.assert_array_equal(obs[0, ::4, ::8], expected)
    for t in range(14):
        obs, reward, terminated, *_ = env.step(1)
        assert terminated == (t == 13)  # the episode's length is set by height, not rows
        if t < 13:  # hidden: the paddle alone
            assert obs[0, :28].max() == 0
    assert obs[0, 28:, ::8][0, info["ball_col"]] == 255
    unhidden = CatchEnv(size=32, height=15, width=4, rows=8)
    unhidden.reset(seed=3)
    drawn = [int(np.flatnonzero(unhidden.step(1)[0][0, :, 0::8].any(1))[0]) // 4
             for _ in range(7)]
    assert drawn == [r * 7 // 14 for r in range(1, 8)]  # row r drawn at r * (rows-1) // (height-1)
    for rows in (1, 16, 2.5):
        with pytest.raises(ValueError, match="the board is drawn in 2 .. height=15 rows"):
            CatchEnv(height=15, rows=rows)

def dodge_heuristic(obs):
    """Pick a move from which some sequence of moves stays clear for three more steps."""
    grid = obs[0, ::4, ::4] == 160  # size 32 on an 8 x 8 grid -> one pixel per cell
    agent = int(np.flatnonzero(obs[0, -1, ::4] == 255)[0])

    def safe(p, c, depth):
        if p[-1, c] or p[-2, c]:
            return False
        fallen = np.zeros_like(p)
        fallen[1:] = p[:-1]
        return depth == 0 or any(safe(fallen, d, depth - 1)
                                 for d in (c - 1, c, c + 1) if 0 <= d < p.shape[1])

    for a in (1, 0, 2):
        if 0 <= agent + a - 1 < grid.shape[1] and safe(grid, agent + a - 1, 3):
            return a
    return 1


def test_dodge_heuristic_outlives_random():
    env = gymnasium.make("minidreamer/Dodge-v0")
    rng = np.random.default_rng(0)
    lengths = {"random": [], "heuristic": []}
    for seed in range(15):
        for name in lengths:
            obs, _ = env.reset(seed=seed)
            for t in range(1, 201):
                a = int(rng.integers(3)) if name == "random" else dodge_heuristic(obs)
                obs, r, term, trunc, _ = env.step(a)
                assert r == (0.0 if term else 1.0)
                if term or trunc:
                    break
            assert trunc == (not term and t == 200)  # truncation is reported as truncation
            lengths[name].append(t)
    assert 5 < np.mean(lengths["random"]) < 60
    assert np.mean(lengths["heuristic"]) > 150


def test_dodge_hit_when_projectile_falls_into_agent():
    env = DodgeEnv(spawn_prob=0.0)
    env.reset(seed=0)
    env.projectiles[-2, env.agent_col] = True  # right above the agent
    _, r, term, trunc, _ = env.step(1)
    assert (r, term, trunc) == (0.0, True, False)
    env.reset(seed=0)
    env.projectiles[-2, env.agent_col] = True
    _, r, term, _ = env.step(2)[:4]  # sidestep: the projectile lands beside the agent
    assert (r, term) == (1.0, False)
    _, r, term, _ = env.step(0)[:4]  # step back into its cell before it drops off
    assert (r, term) == (0.0, True)


def road_episode(env, steer_fn, seed=1):
    env.reset(seed=seed)
    for t in range(1, 1000):
        _, r, term, trunc, _ = env.step(np.array([steer_fn(env.unwrapped)], np.float32))
        if term or trunc:
            return t, r, term, trunc


def test_road_full_steer_and_random_crash():
    env = gymnasium.make("minidreamer/Road-v0")
    t, r, term, trunc = road_episode(env, lambda u: 1.0)
    assert term and not trunc and r == 0.0 and t < 10
    rng = np.random.default_rng(0)
    lengths = [road_episode(env, lambda u: rng.uniform(-1, 1), seed)[0] for seed in range(20)]
    assert np.mean(lengths) < 50


def test_road_centre_follower_reaches_the_limit():
    def follow(u):  # steer toward the road centre two rows ahead of the car
        return np.clip((u.track[u.t + u.CAR_ROW + 2] - u.car_x) / u.steer_speed, -1, 1)

    env = gymnasium.make("minidreamer/Road-v0", max_steps=300)
    for seed in range(5):
        t, r, term, trunc = road_episode(env, follow, seed)
        assert (t, r, term, trunc) == (300, 1.0, False, True)
