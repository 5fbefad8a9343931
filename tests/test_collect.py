import numpy as np
import pytest
import torch
from gymnasium import spaces

from minidreamer.dreamer.rssm import RSSMConfig
from minidreamer.dreamer.world_model import WorldModel, WorldModelConfig
from minidreamer.envs.make import make_env
from minidreamer.envs.spaces import action_size, encode_action
from minidreamer.training.collect import collect
from minidreamer.training.fit import train_world_model
from minidreamer.training.replay import Replay, ReplayConfig


def test_collect_stores_terminal_and_reset_frames():
    env = make_env("minidreamer/Catch-v0", size=16, height=5)  # 4 steps an episode
    replay = Replay(ReplayConfig(capacity=100))
    returns = collect(env, replay, steps=8, seed=0, progress=False)
    assert len(returns) == 2 and len(replay) == 10  # 8 steps + 2 terminal frames
    d = {k: v[0, :10] for k, v in replay.data.items()}
    assert d["is_first"].tolist() == [1, 0, 0, 0, 0] * 2
    assert d["is_terminal"].tolist() == [0, 0, 0, 0, 1] * 2
    assert set(d["reward"][[4, 9]]) <= {-1.0, 1.0} and np.all(d["reward"][[0, 1, 2, 3]] == 0)
    assert np.all(d["action"][[0, 1, 2, 3]].sum(-1) == 1)  # one-hot actions
    assert np.all(d["action"][4] == 0)  # nothing is done after the last frame
    assert returns == d["reward"][[4, 9]].tolist()


def test_random_play_with_a_seed_collects_the_same_actions():
    def actions(seed):
        replay = Replay(ReplayConfig(capacity=100))
        collect(make_env("minidreamer/Catch-v0", size=16, height=5), replay, steps=40, seed=seed,
                progress=False)
        return replay.data["action"][0, :len(replay)]

    assert np.array_equal(actions(0), actions(0))
    assert not np.array_equal(actions(0), actions(1))


def test_actions_encode_and_bad_ones_are_refused():
    assert encode_action(spaces.Discrete(3), 2).tolist() == [0, 0, 1]
    with pytest.raises(ValueError, match="5 is not in Discrete"):
        encode_action(spaces.Discrete(3), 5)
    assert action_size(spaces.Box(-1, 1, (2,))) == 2
    with pytest.raises(ValueError, match="Discrete or 1-d Box"):
        action_size(spaces.MultiBinary(3))


def test_training_reduces_the_loss_and_stops_on_nan():
    torch.manual_seed(0)
    env = make_env("minidreamer/Catch-v0", size=16, height=6)
    replay = Replay(ReplayConfig(capacity=2000))
    collect(env, replay, steps=400, seed=0, progress=False)
    config = WorldModelConfig(cnn_depth=4, mlp_units=32, mlp_layers=1, num_bins=31, lr=3e-3)
    wm = WorldModel(config, (1, 16, 16), 3, RSSMConfig(32, 4, 4, 32))
    opt = torch.optim.Adam(wm.parameters(), config.lr)
    history = train_world_model(wm, opt, replay, 60, 8, 8, progress=False)
    assert np.mean([h["loss"] for h in history[-10:]]) < 0.7 * history[0]["loss"]
    with torch.no_grad():
        wm.reward_head.net[-1].bias.fill_(float("nan"))
    with pytest.raises(FloatingPointError, match=r"update 0: \['loss_reward'"):
        train_world_model(wm, opt, replay, 3, 8, 8, progress=False)
