"""The precision setting (machine.py) and the bf16 paths of the update."""

import dataclasses

import numpy as np
import pytest
import torch

from minidreamer import machine
from minidreamer.blocks.categorical import OneHotCategorical
from minidreamer.dreamer.agent import Dreamer, load_checkpoint, save_checkpoint
from minidreamer.dreamer.world_model import batch_to_torch, world_model_loss
from minidreamer.envs.make import make_env
from minidreamer.training.collect import collect
from minidreamer.training.replay import Replay, ReplayConfig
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
    with pytest.raises(ValueError, match=r"'half' \(from \$MINIDREAMER_PRECISION\)"):
        catch_agent_and_replay()  # the agent decides its precision when it is built
    monkeypatch.delenv(machine.PRECISION_VAR)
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
    # layers. Seen over seeds 0-2: image, reward, critic and entropy within 1.6 %; the KL
    # (0.09-0.27 nats here, free nats 0) within 0.022 nats: the KL of two nearly equal
    # distributions is a small difference of logits, where rounding shows; continue, on the
    # posterior's and the prior's features (prior_heads), within 0.056 nats.
    for key in ("loss_image", "loss_reward", "critic_loss", "entropy"):
        assert m16[key] == pytest.approx(m32[key], rel=0.03), key
    for key in ("loss_dyn", "loss_rep"):
        assert m16[key] == pytest.approx(m32[key], abs=0.05), key
    assert m16["loss_cont"] == pytest.approx(m32["loss_cont"], abs=0.1)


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


def test_compile_is_off_unless_asked_and_a_bad_value_is_refused(monkeypatch):
    monkeypatch.delenv(machine.COMPILE_VAR, raising=False)
    assert machine.compile_enabled() is False
    assert machine.compile_enabled(True) is True
    monkeypatch.setenv(machine.COMPILE_VAR, "on")
    assert machine.compile_enabled() is True and machine.compile_enabled(False) is False
    monkeypatch.setenv(machine.COMPILE_VAR, "maybe")
    with pytest.raises(ValueError, match="MINIDREAMER_COMPILE='maybe'"):
        machine.compile_enabled()


def test_compile_without_a_cxx_compiler_says_so(monkeypatch):
    import shutil
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(RuntimeError, match="needs a C\\+\\+ compiler"):
        machine.compiled(lambda x: x)


def test_the_compiled_update_equals_the_plain_one_and_continuous_actors_stay_plain():
    # The compiled graph draws its random numbers with its own generator unless told to call
    # the plain ones (fallback_random): with it, both paths dream the same dream, and what may
    # differ is the order of float32 additions in fused kernels (~1e-7 relative per sum), so the
    # losses and the gradients (left in .grad by the update) agree to 1e-4 relative.
    import torch._inductor.config as inductor
    env = make_env("minidreamer/Catch-v0", size=16, height=6)
    replay = Replay(ReplayConfig(capacity=1000))
    collect(env, replay, 120, seed=0, progress=False)
    data = batch_to_torch(replay.sample(4, 8, np.random.default_rng(0)))
    results = []
    with inductor.patch(fallback_random=True):
        for compile in (False, True):
            torch.manual_seed(0)
            agent = Dreamer(TINY, env.observation_space, env.action_space, precision="float32",
                            compile=compile)
            _, _, post = world_model_loss(agent.world_model, **data)
            start = post.map(lambda x: x.detach().flatten(0, 1))
            torch.manual_seed(1)
            metrics = agent.actor_critic.update(agent.world_model, start,
                                                torch.ones(len(start.deter)))
            results.append((metrics, [p.grad for p in agent.actor_critic.parameters()]))
    (m0, p0), (m1, p1) = results
    assert agent.actor_critic.compiled_losses is not None  # it did compile
    for key in ("actor_loss", "critic_loss", "return", "entropy"):
        assert m1[key].item() == pytest.approx(m0[key].item(), rel=1e-4, abs=1e-6), key
    assert sum(g is not None for g in p0) == len(p0) - len(list(agent.actor_critic.critic.slow
                                                               .parameters()))  # all but slow's
    for a, b in zip(p0, p1):
        assert (a is None) == (b is None)
        if a is not None:
            assert torch.allclose(a, b, rtol=1e-4, atol=1e-7)
    road = make_env("minidreamer/Road-v0", size=16)
    plain = Dreamer(TINY, road.observation_space, road.action_space, compile=True)
    assert plain.actor_critic.compiled_losses is None  # continuous: not compiled
    with pytest.raises(ValueError, match="only a discrete actor"):
        plain.actor_critic.use_compiled()
