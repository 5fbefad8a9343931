"""Your own env: any gymnasium id through make_env, train_agent, the CLI and eval; every
refusal names what to wrap the env in."""

import json
import os
import subprocess
import sys
import textwrap

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium import spaces

from minidreamer import presets
from minidreamer.cli.main import main
from minidreamer.dreamer.agent import Dreamer, load_checkpoint, save_checkpoint
from minidreamer.envs.adapt import nearest_size
from minidreamer.envs.make import make_env
from minidreamer.run_folder import load_run, setup_run
from minidreamer.training.evaluate import evaluate
from minidreamer.training.loop import train_agent
from minidreamer.training.run_config import RunConfig

# A user's env, as a user writes it: 64 x 64 RGB frames, channels last, Discrete(5). A bright
# square moves by the action; reward 1 when it sits on the target column.
USER_ENV = textwrap.dedent('''
    import gymnasium
    import numpy as np
    from gymnasium import spaces

    class Square(gymnasium.Env):
        def __init__(self, side=64, channels_first=False):
            shape = (3, side, side) if channels_first else (side, side, 3)
            self.observation_space = spaces.Box(0, 255, shape, np.uint8)
            self.action_space = spaces.Discrete(5)
            self.side, self.channels_first = side, channels_first

        def frame(self):
            f = np.zeros((self.side, self.side, 3), np.uint8)
            f[self.y:self.y + 8, self.x:self.x + 8] = (255, 128, 0)
            return f.transpose(2, 0, 1) if self.channels_first else f

        def reset(self, seed=None, options=None):
            super().reset(seed=seed)
            self.x, self.y, self.t = 0, int(self.np_random.integers(0, self.side - 8)), 0
            return self.frame(), {}

        def step(self, action):
            dx = (0, -4, 4, 0, 0)[int(action)]
            self.x = int(np.clip(self.x + dx, 0, self.side - 8))
            self.t += 1
            return self.frame(), float(self.x > self.side // 2), self.t >= 12, False, {}

    gymnasium.register("Square-v0", entry_point=Square)
''')


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """``usersquare.py`` on sys.path: the CLI names its env ``usersquare:Square-v0``."""
    (tmp_path / "usersquare.py").write_text(USER_ENV)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    yield "usersquare:Square-v0"
    sys.modules.pop("usersquare", None)
    gymnasium.registry.pop("Square-v0", None)


def test_a_channels_last_rgb_env_is_adapted(user_module):
    env = make_env(user_module)
    assert env.observation_space == spaces.Box(0, 255, (3, 64, 64), np.uint8)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, 64, 64) and obs[0].max() == 255 and obs[2].max() == 0  # orange
    assert make_env(user_module, size=32).reset(seed=0)[0].shape == (3, 32, 32)  # --size
    assert make_env(user_module, grey=True).reset(seed=0)[0].shape == (1, 64, 64)
    # 40 x 40 frames (MiniGrid's) go to the nearest allowed side; channels first are accepted
    obs, _ = make_env(user_module, side=40, channels_first=True).reset(seed=0)
    assert obs.shape == (3, 32, 32) and obs.max() > 0
    assert [nearest_size(s) for s in (5, 40, 48, 100, 1000)] == [8, 32, 64, 128, 256]


def test_user_env_trains_resumes_and_evaluates_through_train_agent(user_module, tmp_path):
    preset, agent, run = setup_run(user_module, "tiny")
    assert run.size is None and agent.world_model.obs_shape == (3, 64, 64)
    summary = train_agent(agent, run, str(tmp_path / "run"), progress=False)
    assert summary["steps"] == run.steps and summary["updates"] > 0
    returns = evaluate(agent, run, 3, greedy=True)
    assert returns.shape == (3,) and np.all((0 <= returns) & (returns <= 12))


def test_user_env_through_the_cli_with_the_module_form(user_module, tmp_path, capsys):
    out = str(tmp_path / "cli")
    assert main(["train", "--env", user_module, "--preset", "tiny", "--out", out,
                 "--size", "32"]) == 0
    capsys.readouterr()
    assert main(["eval", "--checkpoint", f"{out}/checkpoint.pt", "--episodes", "2"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["env"] == user_module and result["episodes"] == 2
    agent, run, _ = load_run(f"{out}/checkpoint.pt", "cpu")
    assert run.size == 32 and agent.world_model.obs_shape == (3, 32, 32)


def test_the_module_form_in_a_fresh_process(user_module, tmp_path):
    """``python -m minidreamer train --env module:Env-v0`` as a user types it."""
    out = str(tmp_path / "proc")
    env = {**os.environ, "MINIDREAMER_PRESET": "tiny"}
    done = subprocess.run([sys.executable, "-m", "minidreamer", "train", "--env", user_module,
                           "--out", out, "--steps", "40"], env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert json.loads(done.stdout.strip().splitlines()[-1])["steps"] == 40


@pytest.mark.parametrize("env_id, obs_shape, action", [
    ("CartPole-v1", (4,), spaces.Discrete(2)),
    ("Pendulum-v1", (3,), spaces.Box(-1.0, 1.0, (1,), np.float32)),
])
def test_vector_and_box_action_envs_train_and_evaluate(env_id, obs_shape, action, tmp_path):
    preset, agent, run = setup_run(env_id, "tiny")
    env = make_env(env_id)
    assert env.observation_space.shape == obs_shape and env.action_space == action
    assert env.observation_space.dtype == np.float32
    summary = train_agent(agent, run, str(tmp_path / "run"), progress=False)
    assert summary["updates"] > 0
    assert np.isfinite(evaluate(agent, run, 2, greedy=False)).all()


def test_box_actions_are_rescaled_onto_the_env_bounds():
    env = make_env("Pendulum-v1")  # torque in [-2, 2]
    env.reset(seed=0)
    env.step(np.array([1.0], np.float32))
    assert env.unwrapped.last_u == pytest.approx(2.0)  # the actor's +1 is the env's +2
    env.step(np.array([-0.5], np.float32))
    assert env.unwrapped.last_u == pytest.approx(-1.0)


class Spaces(gymnasium.Env):
    """An env of given spaces whose steps are never called (the refusals happen at make)."""

    def __init__(self, observation_space, action_space=spaces.Discrete(2)):
        self.observation_space, self.action_space = observation_space, action_space


@pytest.mark.parametrize("obs, action, match", [
    (spaces.Dict({"image": spaces.Box(0, 255, (7, 7, 3), np.uint8)}), None, "ImgObsWrapper"),
    (spaces.Dict({"a": spaces.Box(-1, 1, (2,))}), None, "FlattenObservation"),
    (spaces.Tuple((spaces.Box(-1, 1, (2,)), spaces.Discrete(3))), None, "FlattenObservation"),
    (spaces.Discrete(7), None, "FlattenObservation"),
    (spaces.Box(0.0, 1.0, (32, 32, 3), np.float32), None, "uint8 in 0..255"),
    (spaces.Box(0, 255, (32, 32, 5), np.uint8), None, "neither 1 nor 3 channels"),
    (spaces.Box(-1, 1, (3,)), spaces.MultiDiscrete([2, 3]), "Discrete\\(n\\) or a 1-d Box"),
    (spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (2, 2)), "Discrete\\(n\\) or a 1-d Box"),
    (spaces.Box(-1, 1, (3,)), spaces.Box(-np.inf, np.inf, (2,)), "finite bounds"),
    (spaces.Box(-1, 1, (3,)), spaces.Discrete(3, start=1), "must start at 0"),
])
def test_refusals_name_the_space_and_the_wrapper(obs, action, match):
    kwargs = {"observation_space": obs, **({} if action is None else {"action_space": action})}
    gymnasium.register("RefusedSpaces-v0", entry_point=Spaces, kwargs=kwargs)
    try:
        with pytest.raises(ValueError, match=match) as e:
            make_env("RefusedSpaces-v0")
        assert "RefusedSpaces-v0" in str(e.value)
    finally:
        gymnasium.registry.pop("RefusedSpaces-v0")


def test_bad_ids_and_sizes_are_named(user_module, tmp_path):
    with pytest.raises(ValueError, match="gymnasium cannot make 'nomodule:Env-v0'.*nomodule"):
        make_env("nomodule:Env-v0")
    with pytest.raises(ValueError, match="size=48"):
        make_env(user_module, size=48)
    with pytest.raises(ValueError, match="RunConfig.size must be None or a power of two"):
        RunConfig(env_id=user_module, size=24)
    with pytest.raises(ValueError, match="--size 48: use a power of two"):
        main(["train", "--env", user_module, "--preset", "tiny", "--size", "48",
              "--out", str(tmp_path / "bad")])
    assert not os.path.exists(tmp_path / "bad" / "checkpoint.pt")


def test_a_checkpoint_of_another_envs_spaces_is_refused_by_name(user_module, tmp_path):
    _, agent, run = setup_run(user_module, "tiny")
    path = str(tmp_path / "checkpoint.pt")
    save_checkpoint(agent, path, step=0)
    other = Dreamer(agent.config, spaces.Box(0, 255, (3, 32, 32), np.uint8), agent.action_space)
    with pytest.raises(ValueError, match=r"observation shape: \(3, 64, 64\) -> \(3, 32, 32\)"):
        load_checkpoint(other, path)
    five = Dreamer(agent.config, spaces.Box(0, 255, (3, 64, 64), np.uint8), spaces.Discrete(4))
    with pytest.raises(ValueError, match="action_space: Discrete\\(5\\) -> Discrete\\(4\\)"):
        load_checkpoint(five, path)
    assert os.path.exists(path)  # refused, not touched
    data = torch.load(path, weights_only=True)
    assert data["obs_shape"] == [3, 64, 64]


def test_one_default_agent_for_every_env_but_atari():
    """One set of hyperparameters; the entries of small set budgets only (ALE keeps the
    config its shipped checkpoints were trained with)."""
    for name in ("tiny", "small"):
        p = presets.load_preset(name)
        default, run = p.dreamer_for("AnyUser/Env-v0")
        assert run.env_id == "AnyUser/Env-v0" and run.size is None
        for env_id in ("minidreamer/Catch-v0", "minidreamer/Dodge-v0", "minidreamer/Road-v0",
                       "CartPole-v1", "minidreamer.studies.suite:MiniGrid-DoorKey-5x5-RGB-v0"):
            assert p.dreamer_for(env_id)[0] == default, (name, env_id)




def test_training_another_env_into_a_run_folder_loses_nothing(tmp_path):
    out = str(tmp_path / "run")
    assert main(["train", "--env", "minidreamer/Catch-v0", "--preset", "tiny", "--out", out]) == 0
    before = {f: (tmp_path / "run" / f).read_bytes() for f in ("config.json", "checkpoint.pt")}
    with pytest.raises(ValueError, match="(?s)another env.s spaces.*observation shape"):
        main(["train", "--env", "CartPole-v1", "--preset", "tiny", "--out", out])
    assert {f: (tmp_path / "run" / f).read_bytes() for f in before} == before
