"""What a training run trains on and for how long (``RunConfig``), and the envs and replay it
builds from that.

Introduced in: notebooks/03_dreamer.ipynb
"""

from __future__ import annotations

import dataclasses

import gymnasium
import numpy as np

from minidreamer.envs.blackout import Blackout, FixedBlackout, GrowingBlackout, RandomBlackout
from minidreamer.envs.games import SIZES
from minidreamer.envs.make import make_env
from minidreamer.training.replay import Replay, ReplayConfig


REPLAY_MODES = ("uniform", "episode_starts", "with_eval")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """What to train on and for how long.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    env_id: str = "minidreamer/Catch-v0"
    size: int | None = 32  # frame side (a power of two); None: the env's nearest (adapt.py)
    num_envs: int = 4  # envs collecting side by side
    steps: int = 20_000  # env steps in total, all envs together
    prefill: int = 1000  # random env steps before the agent acts and trains
    train_ratio: float = 32.0  # replayed steps per env step; [DV3] 512 on Atari 100k
    batch_size: int = 16  # B
    seq_len: int = 16  # T; [DV3] 64
    replay_capacity: int = 100_000  # steps
    # [Pacman] replay variants (replay.py): "uniform" segments (DreamerV3), "episode_starts"
    # (segments begin at an episode's first step), "with_eval" (uniform, and the evaluation
    # episodes are stored and replayed too).
    replay: str = "uniform"
    eval_every: int = 1000  # env steps between evaluations
    eval_episodes: int = 10  # episodes per evaluation (sampled, and again greedy)
    final_eval_episodes: int = 100  # episodes of the final evaluation (notebook 03, CLI eval)
    checkpoint_every: int = 5000  # env steps between checkpoints
    seed: int = 0
    # Extra arguments of make_env: one dict for every env, or a tuple of num_envs dicts, one per
    # env (notebook 04 trains one agent on Catch of several heights side by side).
    env_kwargs: dict | tuple = dataclasses.field(default_factory=dict)
    blackout: FixedBlackout | RandomBlackout | GrowingBlackout | None = None  # envs.Blackout

    def __post_init__(self):
        for name in ("num_envs", "steps", "batch_size", "seq_len", "eval_every",
                     "eval_episodes", "final_eval_episodes", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"RunConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.size is not None and self.size not in SIZES:
            raise ValueError(f"RunConfig.size must be None or a power of two in {SIZES}, got "
                             f"{self.size!r}")
        if self.train_ratio <= 0 or self.prefill < 0:
            raise ValueError(f"RunConfig: need train_ratio > 0 and prefill >= 0, got "
                             f"{self.train_ratio}, {self.prefill}")
        if self.replay not in REPLAY_MODES:
            raise ValueError(f"RunConfig.replay must be one of {', '.join(REPLAY_MODES)}, got "
                             f"{self.replay!r}")
        kwargs = self.env_kwargs
        if not (isinstance(kwargs, dict) or (isinstance(kwargs, (tuple, list)) and len(kwargs)
                                             == self.num_envs and all(isinstance(k, dict)
                                                                      for k in kwargs))):
            raise ValueError(f"RunConfig.env_kwargs must be a dict or {self.num_envs} dicts (one "
                             f"per env), got {kwargs!r}")
        if self.blackout is not None and not hasattr(self.blackout, "draw_length"):
            raise ValueError(f"RunConfig.blackout must be None or a schedule of envs "
                             f"(FixedBlackout, RandomBlackout, GrowingBlackout), got "
                             f"{self.blackout!r}")

    def kwargs_of(self, i: int) -> dict:
        """make_env's extra arguments for env ``i`` (envs beyond num_envs cycle through them)."""
        kwargs = self.env_kwargs
        return kwargs if isinstance(kwargs, dict) else kwargs[i % len(kwargs)]


def make_replay(run: RunConfig) -> Replay:
    """The run's replay: one stream per env, sampled as ``run.replay`` says.

    Introduced in: notebooks/05_pacman.ipynb
    """
    config = ReplayConfig(capacity=run.replay_capacity,
                          from_episode_starts=run.replay == "episode_starts",
                          include_eval=run.replay == "with_eval")
    return Replay(config, streams=run.num_envs)


def make_envs(run: RunConfig, n: int, trained_steps: int = 0) -> gymnasium.vector.SyncVectorEnv:
    """``n`` copies of the run's env in a vector env (autoreset on the step after an end).

    With ``run.blackout`` each env is wrapped in ``envs.Blackout``, its step count set to its
    share of ``trained_steps`` (so a growing schedule picks up where a resumed run left off, and
    evaluation sees the blackouts training sees now).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    def make(i):
        env = make_env(run.env_id, size=run.size, **run.kwargs_of(i))
        if run.blackout is not None:
            env = Blackout(env, run.blackout)
            env.total_steps = trained_steps // run.num_envs
        return env

    return gymnasium.vector.SyncVectorEnv([lambda i=i: make(i) for i in range(n)])


def observed_flags(run: RunConfig, info: dict, n: int) -> np.ndarray | None:
    """The ``Blackout`` flags of a vector env's step (None without blackouts), shape ``(n,)``.

    Introduced in: notebooks/04_transformer.ipynb
    """
    if run.blackout is None:
        return None
    return np.asarray(info["observed"], bool).reshape(n)
