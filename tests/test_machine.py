"""The precision setting (machine.py) and the bf16 paths of the update."""

import dataclasses

import numpy as np
import pytest
import torch

from minidreamer import machine
from minidreamer.agent import Dreamer, load_checkpoint, save_checkpoint
from minidreamer.distributions import OneHotCategorical
from minidreamer.envs import make_env
from minidreamer.replay import Replay, ReplayConfig
from minidreamer.train import collect
from tests.test_agent import TINY, catch_agent_and_replay


def test_auto_resolves_to_a_valid_dtype_and_both_can_be_forced(monkeypatch):
    monkeypatch.delenv(machine.PRECISION_VAR, raising=False)
    auto = machine.precision()
    assert auto in (torch.float32, torch.bfloat16)
    # the probe's answer is cached per size, so the same size gives the same choice (a second
    # measurement on a loaded machine could land on the other side of the threshold)
    assert machine.precision("auto", "cpu", 512, 512) == (
        torch.bfloat16 if machine.bf16_speedup("cpu", 512, 512) >= machine.AUTO_MIN_SPEEDUP
        else torch.float32)
    assert machine.precision("float32") == torch.float32
    assert machine.precision("bfloat16") == torch.bfloat16
    monkeypatch.setenv(machine.PRECISION_VAR, "float32")
    assert machine.precision() == torch.float32
    monkeypatch.setenv(machine.PRECISION_VAR, "bfloat16")
    assert machine.precision() == torch.bfloat16
    assert "precision: bfloat16" in machine.describe()


def test_a_bad_precision_is_refused_with_its_name(monkeypatch):
    monkeypatch.setenv(machine.PRECISION_VAR, "half")
    with pytest.raises(ValueError, match=r"'half' \(from \$MINIDREAMER_PRECISION\).*float32"):
        machine.precision()
    with pytest.raises(ValueError, match="'fp8'"):
        machine.check_precision("fp8")
    env = catch_agent_and_replay()[2]
    with pytest.raises(ValueError, match="'fp16' is not one of float32, bfloat16, auto"):
        Dreamer(TINY, env.observation_space, env.action_space, precision="fp16")


def test_autocast_is_nothing_for_float32_and_bf16_matmuls_otherwise():
    a = torch.randn(4, 4)
    with machine.autocast(torch.float32, "cpu"):
        assert (a @ a).dtype == torch.float32
    with machine.autocast(torch.bfloat16, "cpu"):
        assert (a @ a).dtype == torch.bfloat16
    with pytest.raises(ValueError, match="float16"):
        machine.autocast(torch.float16, "cpu")


def _one_update(precision, env_id="minidreamer/Catch-v0", seed=0):
    """The agent and the metrics of one train_step on the same batch from the same weights."""
    env = make_env(env_id, size=16)
    env.action_space.seed(seed)  # the random actions of the replay too
    replay = Replay(ReplayConfig(capacity=1000))
    collect(env, replay, 200, seed=seed, progress=False)
    # free nats 0, so that the KL terms are not clipped to the same 1.0 in both precisions
    config = dataclasses.replace(TINY, world_model=dataclasses.replace(TINY.world_model,
                                                                       free_nats=0.0))
    torch.manual_seed(seed)
    agent = Dreamer(config, env.observation_space, env.action_space, precision=precision)
    batch = replay.sample(8, 8, np.random.default_rng(seed))
    torch.manual_seed(seed)  # the same random draws in both precisions
    return agent, agent.train_step(batch)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_bf16_update_gives_the_float32_losses_and_keeps_float32_parameters(monkeypatch, seed):
    # The latent "samples" are the probabilities themselves: the update is then a smooth function
    # of the weights, so the two precisions differ by rounding alone. (With one-hot draws, a draw
    # within rounding of a class boundary picks another class in one precision than in the
    # other, and an untrained model's near-uniform latents have many such draws.) Road: its
    # actor is a Normal whose draws are smooth in the weights too.
    monkeypatch.setattr(OneHotCategorical, "sample", lambda self: self.probs)
    agent32, m32 = _one_update("float32", "minidreamer/Road-v0", seed)
    agent16, m16 = _one_update("bfloat16", "minidreamer/Road-v0", seed)
    assert all(p.dtype == torch.float32 for p in agent16.parameters())
    assert all(v.dtype == torch.float32 for s in agent16.wm_opt.state.values() for v in s.values()
               if torch.is_tensor(v) and v.dim() > 0)
    # bf16 keeps 8 bits of mantissa: 2^-9 = 0.2 % relative rounding per product, over a few
    # layers. Seen over seeds 0-2: image, reward, critic and entropy within 1.6 %; continue
    # within 0.033 nats and the KL (0.09-0.27 nats here, free nats 0) within 0.022 nats: the KL
    # of two nearly equal distributions is a small difference of logits, where rounding shows.
    for key in ("loss_image", "loss_reward", "critic_loss", "entropy"):
        assert m16[key] == pytest.approx(m32[key], rel=0.03), key
    for key in ("loss_cont", "loss_dyn", "loss_rep"):
        assert m16[key] == pytest.approx(m32[key], abs=0.05), key


def test_a_bf16_update_of_the_discrete_agent_runs_and_stays_float32():
    agent16, m16 = _one_update("bfloat16")
    assert all(np.isfinite(v) for v in m16.values())
    assert all(p.dtype == torch.float32 for p in agent16.parameters())


def test_a_checkpoint_written_under_one_precision_loads_and_acts_under_the_other(tmp_path):
    agent16, _ = _one_update("bfloat16")
    path = str(tmp_path / "checkpoint.pt")
    save_checkpoint(agent16, path)
    _, _, env = catch_agent_and_replay()
    agent32 = Dreamer(agent16.config, env.observation_space, env.action_space,
                      precision="float32")
    load_checkpoint(agent32, path)
    for a, b in zip(agent16.parameters(), agent32.parameters()):
        assert torch.equal(a, b)
    obs = np.zeros((2, *env.observation_space.shape), np.uint8)
    assert agent32.act(obs, np.ones(2, bool)).shape == (2,)
    _, replay, _ = catch_agent_and_replay()
    metrics = agent32.train_step(replay.sample(4, 8, np.random.default_rng(1)))
    assert np.isfinite(metrics["loss"])


def test_the_auto_probe_leaves_the_global_random_stream_alone():
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    machine.bf16_speedup("cpu", 37, 24)  # a size no other test probes, so it really runs
    assert torch.equal(torch.rand(3), expected)
