"""What a user would pick instead: a Stable-Baselines3 agent on each suite env, at the same steps.

``python -m minidreamer baselines`` trains, for each env and seed, the model-free agent a user
reaching for Stable-Baselines3 [SB3] would train, with the hyperparameters rl-baselines3-zoo
publishes for that env where it has them [Zoo], for the same env steps our suite row had
(``suite.SUITE``'s budget times the preset's steps), and scores it over the same number of
episodes, sampled and greedy, on evaluation seeds that are not the training seed. One CSV row per
env and seed (``BASELINE_COLUMNS``), each ending with its command, machine and date.

Which agent (``baseline_for``), by the kind of env, as the issue of choosing one reads to a user:

- a discrete action space: DQN [DQN]; vectors with the zoo's MLP settings for the env, frames
  with the zoo's Atari settings and its ``CnnPolicy`` (Nature CNN);
- a continuous one: SAC [SAC], the zoo's settings for the env, on vectors; on frames PPO [PPO]
  with the zoo's Atari settings (SAC takes a gradient step of its CNN every env step: one seed
  of ``Road``'s 12,000 steps had not finished after 25 minutes of one core; PPO trains in
  under one);
- an env whose observations do not tell the answer (``CueRecall``: the cue is gone when the
  answer is asked): recurrent PPO from sb3-contrib, the zoo's ``ppo_lstm`` Atari settings.

DEPARTURE from [Zoo]: its Atari DQN starts learning after 100,000 steps and explores over 10 % of
10 M, settings for a 10 M-step budget; at the suite's 20,000-50,000 steps it would never learn.
Here ``learning_starts`` is capped at a tenth of the budget (``exploration_fraction`` is already
relative to it). Frames of a side under 36 (the Nature CNN's smallest input) are resized to 64.

The zoo's settings are copied from its ``hyperparams/*.yml`` as published on 2026-04-23.

References:
    [SB3] Raffin et al., "Stable-Baselines3: Reliable Reinforcement Learning Implementations",
          JMLR 22(268), 2021.
    [Zoo] Raffin, "RL Baselines3 Zoo", github.com/DLR-RM/rl-baselines3-zoo.
    [DQN] Mnih et al., "Human-level control through deep reinforcement learning", Nature 2015.
    [SAC] Haarnoja et al., "Soft Actor-Critic Algorithms and Applications", arXiv:1812.05905.
    [PPO] Schulman et al., "Proximal Policy Optimization Algorithms", arXiv:1707.06347.

Introduced in: notebooks/06_your_env.ipynb
"""

from __future__ import annotations

import os
import time

import gymnasium
import numpy as np

from minidreamer.studies.tables import read_csv, write_csv

BASELINE_COLUMNS = ("env", "seed", "steps", "algo", "hyperparameters", "train_minutes",
                    "episodes", "return_mean", "return_std", "positive", "greedy_mean",
                    "greedy_std", "threshold", "threshold_steps")

# [Zoo] hyperparams/dqn.yml, the envs it tunes that the suite has
ZOO_DQN = {
    "CartPole-v1": dict(learning_rate=2.3e-3, batch_size=64, buffer_size=100_000,
                        learning_starts=1000, gamma=0.99, target_update_interval=10,
                        train_freq=256, gradient_steps=128, exploration_fraction=0.16,
                        exploration_final_eps=0.04, policy_kwargs=dict(net_arch=[256, 256])),
    "MountainCar-v0": dict(learning_rate=4e-3, batch_size=128, buffer_size=10_000,
                           learning_starts=1000, gamma=0.98, target_update_interval=600,
                           train_freq=16, gradient_steps=8, exploration_fraction=0.2,
                           exploration_final_eps=0.07, policy_kwargs=dict(net_arch=[256, 256])),
}
# [Zoo] hyperparams/dqn.yml "atari" (its AtariWrapper and 4-frame stack only for ALE ids)
ZOO_DQN_FRAMES = dict(buffer_size=100_000, learning_rate=1e-4, batch_size=32,
                      learning_starts=100_000, target_update_interval=1000, train_freq=4,
                      gradient_steps=1, exploration_fraction=0.1, exploration_final_eps=0.01)
# [Zoo] hyperparams/sac.yml
ZOO_SAC = {"Pendulum-v1": dict(learning_rate=1e-3)}
# [Zoo] hyperparams/ppo.yml "atari" (without its 4-frame stack for our own envs);
# lin_x: linear decay from x to 0 over the budget
ZOO_PPO_FRAMES = dict(n_envs=8, n_steps=128, n_epochs=4, batch_size=256,
                      learning_rate="lin_2.5e-4", clip_range="lin_0.1", vf_coef=0.5, ent_coef=0.01)
# [Zoo] hyperparams/ppo_lstm.yml "atari": the same, with an LSTM in the policy
ZOO_PPO_LSTM_FRAMES = dict(ZOO_PPO_FRAMES, policy_kwargs=dict(enable_critic_lstm=False,
                                                              lstm_hidden_size=128))
# envs whose frames do not show what the reward depends on (the baseline needs a memory)
NEEDS_MEMORY = ("minidreamer.studies.suite_envs:CueRecall-v0",)


def _is_frames(space: gymnasium.Space) -> bool:
    return isinstance(space, gymnasium.spaces.Box) and len(space.shape) == 3


def baseline_for(env_id: str, steps: int) -> tuple[str, str, dict]:
    """``(algorithm, where its settings come from, its settings)`` for ``env_id`` at ``steps``.

    Introduced in: notebooks/06_your_env.ipynb
    """
    from minidreamer.envs.adapt import gymnasium_make

    if env_id in NEEDS_MEMORY:
        return "RecurrentPPO", "zoo ppo_lstm atari", dict(ZOO_PPO_LSTM_FRAMES)
    if env_id.startswith("ALE/"):
        frames, action_space = True, gymnasium.spaces.Discrete(2)
    else:
        probe = gymnasium_make(env_id)
        frames, action_space = _is_frames(probe.observation_space), probe.action_space
        probe.close()
    if isinstance(action_space, gymnasium.spaces.Box) and frames:
        return "PPO", "zoo ppo atari", dict(ZOO_PPO_FRAMES)
    if isinstance(action_space, gymnasium.spaces.Box):
        return "SAC", ("zoo sac " + env_id) if env_id in ZOO_SAC else "SAC defaults", \
            dict(ZOO_SAC.get(env_id, {}))
    if not isinstance(action_space, gymnasium.spaces.Discrete):
        raise ValueError(f"{env_id}: no baseline for action space {action_space}; the suite's "
                         "baselines take Discrete (DQN) or Box (SAC, PPO) actions")
    if frames:
        settings = dict(ZOO_DQN_FRAMES, learning_starts=min(100_000, steps // 10))
        return "DQN", "zoo dqn atari, learning_starts capped", settings
    if env_id in ZOO_DQN:
        return "DQN", "zoo dqn " + env_id, dict(ZOO_DQN[env_id])
    return "DQN", "DQN defaults", {}


class _ChannelsLast(gymnasium.ObservationWrapper):
    """``(C, H, W)`` frames (the tiny games') as ``(H, W, C)``, the layout SB3's CNNs expect."""

    def __init__(self, env: gymnasium.Env):
        super().__init__(env)
        c, h, w = env.observation_space.shape
        self.observation_space = gymnasium.spaces.Box(0, 255, (h, w, c), np.uint8)

    def observation(self, obs):
        return np.moveaxis(obs, 0, -1)


def baseline_env(env_id: str) -> gymnasium.Env:
    """The env as the baseline sees it: channels-last frames at least 36 a side, or vectors.

    ALE games come raw: ``vec_envs`` puts the zoo's AtariWrapper (84 x 84 grey, 4 frames a
    step, a lost life ends its episode) over the Monitor that scores whole games.

    Introduced in: notebooks/06_your_env.ipynb
    """
    from minidreamer.envs.adapt import gymnasium_make

    if env_id.startswith("ALE/"):
        import ale_py

        gymnasium.register_envs(ale_py)
        return gymnasium.make(env_id)
    env = gymnasium_make(env_id)
    if _is_frames(env.observation_space):
        shape = env.observation_space.shape
        if shape[0] in (1, 3) and shape[-1] not in (1, 3):
            env = _ChannelsLast(env)
        if min(env.observation_space.shape[:2]) < 36:
            env = gymnasium.wrappers.ResizeObservation(env, (64, 64))
    return env


def vec_envs(env_id: str, n_envs: int, seed: int):
    """``n_envs`` copies of ``baseline_env`` in SB3's vector env, each under a Monitor.

    Introduced in: notebooks/06_your_env.ipynb
    """
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecFrameStack

    if not env_id.startswith("ALE/"):
        return make_vec_env(lambda: baseline_env(env_id), n_envs=n_envs, seed=seed)
    from stable_baselines3.common.atari_wrappers import AtariWrapper

    # [Zoo] atari: AtariWrapper, then a stack of 4 frames
    return VecFrameStack(make_vec_env(lambda: baseline_env(env_id), n_envs=n_envs, seed=seed,
                                      wrapper_class=AtariWrapper), 4)


def _schedule(value):
    """The zoo's ``lin_x`` strings as SB3 schedules (progress goes from 1 to 0)."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress: progress * start
    return value


def make_model(algo: str, env_id: str, settings: dict, seed: int):
    """The SB3 model of ``algo`` on ``env_id``'s training envs, with ``settings``.

    Introduced in: notebooks/06_your_env.ipynb
    """
    try:
        import stable_baselines3 as sb3
    except ImportError as e:
        raise ImportError("the baselines need Stable-Baselines3 and sb3-contrib, an optional "
                          "dependency: pip install -e '.[baselines]' (make baselines-setup)") from e
    settings = {k: _schedule(v) for k, v in settings.items()}
    env = vec_envs(env_id, settings.pop("n_envs", 1), seed)
    frames = _is_frames(env.observation_space)
    if algo == "RecurrentPPO":
        from sb3_contrib import RecurrentPPO

        policy = "CnnLstmPolicy" if frames else "MlpLstmPolicy"
        return RecurrentPPO(policy, env, seed=seed, verbose=0, **settings)
    cls = {"DQN": sb3.DQN, "SAC": sb3.SAC, "PPO": sb3.PPO}[algo]
    return cls("CnnPolicy" if frames else "MlpPolicy", env, seed=seed, verbose=0, **settings)


def score(model, env_id: str, episodes: int, greedy: bool, seed: int = 10_000) -> np.ndarray:
    """Returns of ``episodes`` whole episodes of ``model`` (the policy's mode with ``greedy``),
    as the Monitor under any wrapper counts them (an Atari game, not a life). Not greedy,
    DQN acts epsilon-greedily at its final epsilon, the policy it explored with.

    Introduced in: notebooks/06_your_env.ipynb
    """
    env = vec_envs(env_id, 1, seed)
    returns, state = [], None
    obs, start = env.reset(), np.ones(1, bool)
    while len(returns) < episodes:
        action, state = model.predict(obs, state=state, episode_start=start,
                                      deterministic=greedy)
        obs, _, start, infos = env.step(action)
        if "episode" in infos[0]:
            returns.append(float(infos[0]["episode"]["r"]))
    env.close()
    return np.array(returns)


class RandomPolicy:
    """Uniform random actions, with ``predict`` as SB3's models have it (for ``score``).

    Introduced in: notebooks/06_your_env.ipynb
    """

    def __init__(self, action_space: gymnasium.Space, seed: int):
        self.action_space = action_space
        self.action_space.seed(seed)

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        return np.stack([self.action_space.sample() for _ in range(len(obs))]), None


def random_row(env_id: str, seed: int, episodes: int) -> dict:
    """Random play's returns on ``env_id`` (the reference every row is read against), scored
    as ``baseline_row`` scores a trained model; it has no mode, so no greedy columns.

    Introduced in: notebooks/06_your_env.ipynb
    """
    probe = baseline_env(env_id)
    space = probe.action_space
    probe.close()
    sampled = score(RandomPolicy(space, seed), env_id, episodes, greedy=False,
                    seed=10_000 + 1000 * seed)
    return {"env": env_id, "seed": seed, "steps": 0, "algo": "random",
            "hyperparameters": "uniform actions", "train_minutes": 0.0,
            "episodes": len(sampled), "return_mean": float(sampled.mean()),
            "return_std": float(sampled.std()), "positive": float((sampled > 0).mean()),
            "greedy_mean": "", "greedy_std": "", "threshold": "", "threshold_steps": ""}


def evaluation_curve(env_id: str, every: int, episodes: int) -> tuple[object, list]:
    """An SB3 callback that scores the model as it trains, every ``every`` env steps, over
    ``episodes`` sampled episodes (``score``; DQN at its exploration rate of the moment), as our
    training loop's evaluations do; and the list of ``(env step, mean return)`` it fills.

    Introduced in: notebooks/06_your_env.ipynb
    """
    import random

    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    curve = []

    class Curve(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps >= (len(curve) + 1) * every:
                # the random streams training draws from (DQN's epsilon and its random
                # actions, SB3's sampling) are put back as they were: evaluating must not change
                # what is trained (left to draw from them, it changed DQN's CartPole policy)
                space = self.model.action_space.np_random.bit_generator
                states = (random.getstate(), np.random.get_state(), torch.get_rng_state(),
                          space.state)
                returns = score(self.model, env_id, episodes, greedy=False)
                random.setstate(states[0])
                np.random.set_state(states[1])
                torch.set_rng_state(states[2])
                space.state = states[3]
                curve.append((self.num_timesteps, float(returns.mean())))
            return True

    return Curve(), curve


def baseline_row(env_id: str, seed: int, steps: int, episodes: int, every: int = 2000,
                 eval_episodes: int = 5) -> dict:
    """Train the baseline for ``env_id`` at ``seed`` for ``steps`` env steps and score it.

    Where the env has a ``reward_threshold`` (``suite.reward_threshold``), the model is also
    scored every ``every`` steps over ``eval_episodes`` episodes, and ``threshold_steps`` says
    when that first reached it (``suite.steps_to_threshold``).

    Introduced in: notebooks/06_your_env.ipynb
    """
    from minidreamer.studies.suite import reward_threshold, steps_to_threshold

    algo, source, settings = baseline_for(env_id, steps)
    threshold = reward_threshold(env_id)
    callback, curve = evaluation_curve(env_id, every, eval_episodes) if threshold is not None \
        else (None, [])
    t0 = time.time()
    model = make_model(algo, env_id, settings, seed)
    model.learn(total_timesteps=steps, callback=callback)
    minutes = (time.time() - t0) / 60  # the evaluations' time included, as in our runs'
    sampled = score(model, env_id, episodes, greedy=False)
    greedy = score(model, env_id, episodes, greedy=True)
    return {"env": env_id, "seed": seed, "steps": steps, "algo": algo, "hyperparameters": source,
            "train_minutes": minutes, "episodes": len(sampled),
            "return_mean": float(sampled.mean()), "return_std": float(sampled.std()),
            "positive": float((sampled > 0).mean()), "greedy_mean": float(greedy.mean()),
            "greedy_std": float(greedy.std()), "threshold": "" if threshold is None else threshold,
            "threshold_steps": steps_to_threshold([s for s, _ in curve], [r for _, r in curve],
                                                  threshold)}


def run_baselines(envs: list[str], seeds: list[int], preset_name: str | None, table: str,
                  command: str, random: bool = False) -> list[dict]:
    """Every env at every seed, at the suite's steps for the preset; rows already in ``table``
    are kept, so an interrupted run goes on where it stopped. ``random``: random play's rows
    (``random_row``) instead of a trained baseline's.

    Introduced in: notebooks/06_your_env.ipynb
    """
    from minidreamer import presets
    from minidreamer.studies.suite import SUITE, check_envs_and_seeds

    check_envs_and_seeds(envs, seeds)
    preset = presets.load_preset(preset_name)
    rows = read_csv(table) if os.path.exists(table) else []
    key = lambda r: (r["env"], int(r["seed"]), r["algo"] == "random")  # noqa: E731
    done = {key(r) for r in rows}
    for env_id in envs:
        _, run = preset.dreamer_for(env_id)
        steps = int(run.steps * SUITE[env_id])
        for seed in seeds:
            if (env_id, seed, random) in done:
                continue
            row = (random_row(env_id, seed, run.final_eval_episodes) if random else
                   baseline_row(env_id, seed, steps, run.final_eval_episodes, run.eval_every,
                                run.eval_episodes))
            rows = [r for r in (read_csv(table) if os.path.exists(table) else [])
                    if key(r) != key(row)] + [row]
            write_csv(table, rows, command, BASELINE_COLUMNS)
            print(f"{env_id} seed {seed}: {row['algo']} {row['return_mean']:.2f} ± "
                  f"{row['return_std']:.2f} over {row['episodes']} episodes "
                  f"({row['train_minutes']:.1f} min)", flush=True)
    return rows
