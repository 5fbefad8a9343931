import numpy as np
import pytest

from minidreamer.training.replay import Replay, ReplayConfig


def fill(replay, steps, episode_len=5, streams=1, image=(1, 8, 8)):
    """Write `steps` steps per stream; `t` counts the writes so consecutiveness can be checked."""
    for t in range(steps):
        replay.add(
            obs=np.full((streams, *image), t % 256, np.uint8),
            t=np.full(streams, t, np.int64) + 10_000 * np.arange(streams),
            is_first=np.full(streams, t % episode_len == 0),
        )


def test_segments_are_consecutive_and_shaped():
    r = Replay(ReplayConfig(capacity=200), streams=2)
    fill(r, 60, streams=2)
    b = r.sample(16, 7, np.random.default_rng(0))
    assert b["obs"].shape == (16, 7, 1, 8, 8) and b["obs"].dtype == np.uint8
    assert b["t"].shape == (16, 7) and b["stream"].shape == (16,)
    assert np.all(np.diff(b["t"], axis=1) == 1)  # consecutive steps of one stream
    assert np.all(b["t"][:, 0] // 10_000 == b["stream"])


def test_uniform_sampling_hits_every_window_equally():
    # 20 stored steps, T = 5 -> 16 windows; 32,000 draws -> ~2000 each (sd ~ 43).
    r = Replay(ReplayConfig(capacity=20))
    fill(r, 20)
    b = r.sample(32_000, 5, np.random.default_rng(1))
    counts = np.bincount(b["t"][:, 0], minlength=16)
    assert len(counts) == 16
    assert np.all(np.abs(counts - 2000) < 250), counts


def test_ring_buffer_drops_oldest_and_never_crosses_the_write_head():
    r = Replay(ReplayConfig(capacity=30))
    fill(r, 100)  # steps 70..99 remain
    assert len(r) == 30
    b = r.sample(5000, 6, np.random.default_rng(2))
    assert b["t"].min() == 70 and b["t"].max() == 99
    assert np.all(np.diff(b["t"], axis=1) == 1)
    assert set(np.unique(b["t"][:, 0])) == set(range(70, 95))  # all 25 windows, no others


def test_from_episode_starts_variant():
    r = Replay(ReplayConfig(capacity=100, from_episode_starts=True))
    fill(r, 43, episode_len=5)
    b = r.sample(2000, 8, np.random.default_rng(3))
    assert np.all(b["is_first"][:, 0])
    # episode starts are 0, 5, ..., 40; those with 8 steps after them: 0..35
    assert set(np.unique(b["t"][:, 0])) == set(range(0, 36, 5))


def test_eval_episodes_only_when_configured():
    plain = Replay(ReplayConfig(capacity=100), streams=1)
    step = dict(obs=np.zeros((1, 1, 8, 8), np.uint8), t=np.zeros(1, np.int64),
                is_first=np.ones(1, bool))
    plain.add(**step)
    assert plain.add_eval(**step) is False and len(plain) == 1

    r = Replay(ReplayConfig(capacity=100, include_eval=True), streams=1)
    for t in range(20):
        r.add(obs=np.zeros((1, 1, 8, 8), np.uint8), t=np.array([t]), is_first=np.array([t == 0]))
        assert r.add_eval(obs=np.zeros((1, 1, 8, 8), np.uint8), t=np.array([1000 + t]),
                          is_first=np.array([t == 0]))
    b = r.sample(1000, 4, np.random.default_rng(4))
    assert set(np.unique(b["stream"])) == {0, 1}
    assert np.all((b["t"][:, 0] >= 1000) == (b["stream"] == 1))


def test_not_enough_data_says_how_many_steps_are_needed():
    r = Replay(ReplayConfig(capacity=100), streams=4)
    with pytest.raises(ValueError, match="holds 0 steps"):
        r.sample(4, 16)
    fill(r, 10, streams=4)
    with pytest.raises(ValueError, match=r"holds 40 steps.*at least 16 consecutive.*about 24 more"):
        r.sample(4, 16)


def test_bad_input():
    with pytest.raises(ValueError, match="capacity must be a positive int, got 0"):
        ReplayConfig(capacity=0)
    r = Replay(ReplayConfig(capacity=10), streams=2)
    with pytest.raises(ValueError, match=r"expected shape \(2,\)"):
        r.add(reward=np.zeros(3))
    r.add(reward=np.zeros(2))
    with pytest.raises(ValueError, match="fields are"):
        r.add(rew=np.zeros(2))


def test_memory_is_bounded_and_stated():
    r = Replay(ReplayConfig(capacity=1000), streams=4)
    r.add(obs=np.zeros((4, 1, 32, 32), np.uint8))
    assert r.nbytes == 1000 * 32 * 32  # uint8: one byte a pixel, capacity split over streams


def test_save_and_load_round_trip(tmp_path):
    r = Replay(ReplayConfig(capacity=50), streams=2)
    fill(r, 37, streams=2)
    path = str(tmp_path / "replay.npz")
    r.save(path)
    back = Replay(ReplayConfig(capacity=50), streams=2)
    back.load(path)
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    a, b = r.sample(8, 4, rng_a), back.sample(8, 4, rng_b)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    with pytest.raises(ValueError, match="streams, capacity"):
        Replay(ReplayConfig(capacity=60), streams=2).load(path)


def test_save_writes_the_filled_steps_only_and_loads_old_full_files(tmp_path):
    r = Replay(ReplayConfig(capacity=2000), streams=2)
    r.add(obs=np.full((2, 1, 32, 32), 7, np.uint8), is_first=np.ones(2, bool))
    for _ in range(9):
        r.add(obs=np.full((2, 1, 32, 32), 9, np.uint8), is_first=np.zeros(2, bool))
    path = str(tmp_path / "replay.npz")
    r.save(path)
    with np.load(path) as f:
        assert f["data_obs"].shape == (2, 10, 1, 32, 32)  # not the 1000 slots of each stream
    back = Replay(ReplayConfig(capacity=2000), streams=2)
    back.load(path)
    assert back.data["obs"].shape == r.data["obs"].shape and len(back) == len(r) == 20
    assert np.array_equal(back.data["obs"], r.data["obs"])
    back.add(obs=np.full((2, 1, 32, 32), 5, np.uint8), is_first=np.zeros(2, bool))  # room left
    assert back.data["obs"][:, 10].max() == 5
    # a file of the earlier format held every slot; it loads the same way
    fields = {f"data_{k}": v for k, v in r.data.items()}
    np.savez(path, head=r.head, filled=r.filled, streams=r.streams, capacity=2000, **fields)
    old = Replay(ReplayConfig(capacity=2000), streams=2)
    old.load(path)
    assert np.array_equal(old.data["obs"], r.data["obs"])
