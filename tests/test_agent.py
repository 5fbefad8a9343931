import dataclasses

import numpy as np
import pytest
import torch
from gymnasium import spaces

from minidreamer.dreamer.actor_critic import ActorCriticConfig
from minidreamer.dreamer.agent import AgentConfig, Dreamer, load_checkpoint, save_checkpoint
from minidreamer.dreamer.rssm import RSSMConfig
from minidreamer.dreamer.world_model import WorldModelConfig
from minidreamer.envs.make import make_env
from minidreamer.training.collect import collect
from minidreamer.training.loop import read_metrics, train_agent
from minidreamer.training.run_config import RunConfig
from minidreamer.training.replay import Replay, ReplayConfig

TINY = AgentConfig(WorldModelConfig(cnn_depth=4, mlp_units=16, mlp_layers=1, num_bins=31),
                   RSSMConfig(deter_size=16, stoch_vars=2, stoch_classes=4, hidden=16),
                   ActorCriticConfig(imag_horizon=4, units=16, layers=1, num_bins=31))


def catch_agent_and_replay(size=16):
    env = make_env("minidreamer/Catch-v0", size=size, height=6)
    replay = Replay(ReplayConfig(capacity=1000))
    collect(env, replay, 200, seed=0, progress=False)
    return Dreamer(TINY, env.observation_space, env.action_space), replay, env


def test_one_update_changes_every_parameter_group():
    torch.manual_seed(0)
    agent, replay, _ = catch_agent_and_replay()
    before = {k: v.clone() for k, v in agent.state_dict().items()}
    metrics = agent.train_step(replay.sample(4, 8, np.random.default_rng(0)))
    assert {"loss_image", "actor_loss", "critic_loss", "entropy"} <= set(metrics)
    groups = {"world_model.encoder", "world_model.dynamics", "world_model.decoder",
              "world_model.reward_head", "world_model.cont_head", "actor_critic.actor",
              "actor_critic.critic.net", "actor_critic.critic.slow"}
    for group in groups:
        changed = [not torch.equal(before[k], v) for k, v in agent.state_dict().items()
                   if k.startswith(group) and v.dtype.is_floating_point]
        assert changed and any(changed), group


def test_the_discrete_update_refuses_start_states_that_are_not_one_hot():
    torch.manual_seed(0)
    agent, _, _ = catch_agent_and_replay()
    wm, ac = agent.world_model, agent.actor_critic
    start = wm.dynamics.initial(5)
    start = type(start)(start.deter, torch.rand_like(start.stoch), start.logits)  # not one-hot
    with pytest.raises(ValueError, match="not one-hot"):
        ac.update(wm, start, torch.ones(5))


def test_continuous_actions_learn_through_the_dynamics():
    torch.manual_seed(0)
    env = make_env("minidreamer/Road-v0", size=16)
    replay = Replay(ReplayConfig(capacity=1000))
    collect(env, replay, 100, seed=0, progress=False)
    agent = Dreamer(TINY, env.observation_space, env.action_space)
    metrics = agent.train_step(replay.sample(4, 8, np.random.default_rng(0)))
    assert np.isfinite(metrics["actor_loss"])
    action = agent.act(np.zeros((3, 1, 16, 16), np.uint8), np.ones(3, bool))
    assert action.shape == (3, 1) and np.all(np.abs(action) <= 1)


def test_resume_gives_the_same_next_update(tmp_path):
    torch.manual_seed(0)
    agent, replay, env = catch_agent_and_replay()
    agent.train_step(replay.sample(4, 8, np.random.default_rng(0)))
    path = str(tmp_path / "ckpt.pt")
    save_checkpoint(agent, path, step=123)
    batch = replay.sample(4, 8, np.random.default_rng(1))
    torch.manual_seed(7)
    agent.train_step(batch)
    other = Dreamer(TINY, env.observation_space, env.action_space)
    assert load_checkpoint(other, path) == {"step": 123}
    torch.manual_seed(7)
    other.train_step(batch)
    for (k, a), b in zip(agent.state_dict().items(), other.state_dict().values()):
        assert torch.equal(a, b), k


def test_checkpoint_of_another_config_is_refused(tmp_path):
    agent, _, env = catch_agent_and_replay()
    path = str(tmp_path / "ckpt.pt")
    save_checkpoint(agent, path)
    bigger = AgentConfig(TINY.world_model, RSSMConfig(32, 2, 4, 16), TINY.actor_critic)
    with pytest.raises(ValueError, match=r"rssm.deter_size: 16 -> 32"):
        load_checkpoint(Dreamer(bigger, env.observation_space, env.action_space), path)
    with pytest.raises(ValueError, match=r"action_space"):
        load_checkpoint(Dreamer(TINY, env.observation_space, spaces.Discrete(4)), path)


def test_a_checkpoint_older_than_a_config_field_loads_as_it_was_made(tmp_path):
    """A field added after a checkpoint was written takes the value that reproduces how it was
    made (BEFORE_FIELD: DreamerV3's centred pixels), not today's default."""
    agent, _, env = catch_agent_and_replay()
    path = str(tmp_path / "ckpt.pt")
    centred = dataclasses.replace(TINY, world_model=dataclasses.replace(TINY.world_model,
                                                                        pixel_offset=0.5))
    save_checkpoint(Dreamer(centred, env.observation_space, env.action_space), path)
    data = torch.load(path, weights_only=True)
    del data["config"]["world_model"]["pixel_offset"]  # as written before the field existed
    torch.save(data, path)
    load_checkpoint(Dreamer(centred, env.observation_space, env.action_space), path)
    with pytest.raises(ValueError, match=r"world_model.pixel_offset: 0.5 -> 0.0"):
        load_checkpoint(Dreamer(TINY, env.observation_space, env.action_space), path)
    data["config"]["world_model"]["retired_field"] = 3  # a field this code does not know
    torch.save(data, path)
    with pytest.raises(ValueError, match=r"world_model.retired_field: 3 -> None"):
        load_checkpoint(Dreamer(centred, env.observation_space, env.action_space), path)


def test_a_checkpoint_with_a_removed_option_loads_only_at_the_value_the_code_still_means(
        tmp_path):
    agent, _, env = catch_agent_and_replay()
    path = str(tmp_path / "ckpt.pt")
    save_checkpoint(agent, path)
    data = torch.load(path, weights_only=True)
    data["config"]["world_model"]["terminal_weight"] = 1.0  # the plain loss: what the code does
    data["config"]["actor_critic"]["replay_value"] = 0.0
    torch.save(data, path)
    load_checkpoint(Dreamer(TINY, env.observation_space, env.action_space), path)
    data["config"]["actor_critic"]["replay_value"] = 0.3  # a loss the code no longer has
    torch.save(data, path)
    with pytest.raises(ValueError, match=r"no longer has: actor_critic.replay_value"):
        load_checkpoint(Dreamer(TINY, env.observation_space, env.action_space), path)


def test_unsupported_spaces_are_rejected():
    obs = spaces.Dict({"image": spaces.Box(0, 255, (1, 16, 16), np.uint8)})
    with pytest.raises(ValueError, match="Dict"):
        Dreamer(TINY, obs, spaces.Discrete(3))
    with pytest.raises(ValueError, match="MultiBinary"):
        Dreamer(TINY, spaces.Box(0, 1, (4,)), spaces.MultiBinary(2))


def test_tiny_training_run_end_to_end_and_resume(tmp_path):
    torch.manual_seed(0)
    env = make_env("minidreamer/Catch-v0", size=16)
    run = RunConfig(size=16, num_envs=2, steps=200, prefill=60, train_ratio=16, batch_size=4,
                    seq_len=8, eval_every=100, eval_episodes=2, checkpoint_every=100)
    agent = Dreamer(TINY, env.observation_space, env.action_space)
    out = str(tmp_path / "run")
    summary = train_agent(agent, run, out, progress=False)
    assert summary["steps"] == 200 and summary["updates"] == 140 * 16 // 32  # after prefill
    metrics = read_metrics(out)
    assert list(metrics["step"]) == [100, 200]
    # storage conventions: the terminal frame is not first; the frame after it is a reset frame
    with np.load(f"{out}/replay.npz") as f:
        first, term = f["data_is_first"][:, :200 // 2], f["data_is_terminal"][:, :200 // 2]
    assert not np.any(first & term) and term.sum() > 0
    assert np.all(first[:, 1:][term[:, :-1]])
    assert np.all(np.abs(metrics["eval_sampled"]) <= 1)
    longer = RunConfig(**{**run.__dict__, "steps": 300})
    again = Dreamer(TINY, env.observation_space, env.action_space)
    summary = train_agent(again, longer, out, progress=False)  # resumes at 200
    assert summary["steps"] == 300 and list(read_metrics(out)["step"]) == [100, 200, 300]


def test_evaluation_resets_the_state_on_reset_frames():
    """``first`` reaches the agent on each reset frame (gymnasium's autoreset step), as in training."""
    from minidreamer.training.evaluate import evaluate

    class Recorder:
        state = prev_action = None
        flags = []

        def reset_state(self):
            pass

        def act(self, obs, first, greedy=False, observed=None):
            self.flags.append(first.copy())
            return np.zeros(len(first), dtype=np.int64)

    agent = Recorder()
    returns = evaluate(agent, RunConfig(env_id="minidreamer/Catch-v0", size=16), 30, greedy=True)
    flags = np.array(agent.flags)  # (calls, 10 envs), 3 episodes each
    # Catch of the default 10 rows: 9 steps an episode, then the step that returns the reset frame
    assert len(returns) == 30 and len(flags) >= 27
    assert flags[:, 0].nonzero()[0].tolist() == [0, 10, 20]


def test_a_truncated_checkpoint_is_named_with_what_to_do(tmp_path):
    agent, _, _ = catch_agent_and_replay()
    path = str(tmp_path / "checkpoint.pt")
    save_checkpoint(agent, path)
    with open(path, "rb") as f:
        data = f.read()
    with open(path, "wb") as f:
        f.write(data[: len(data) // 2])  # a copy cut short, as a full disk or a kill leaves it
    with pytest.raises(ValueError, match=r"checkpoint .*checkpoint.pt' cannot be read .*truncated "
                                         r"or corrupt\. Delete it to start the run again"):
        load_checkpoint(agent, path)
    with open(path, "wb") as f:
        f.write(b"")
    with pytest.raises(ValueError, match="cannot be read"):
        load_checkpoint(agent, path)
