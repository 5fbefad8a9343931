"""Environments: one ``make_env`` for the tiny games, Atari and VizDoom; the ``Blackout`` wrapper.

Every environment made here returns ``uint8`` frames of shape ``(C, size, size)``, channels first
(C = 1 grey or 3 RGB), or ``float32`` vectors, so the same encoders and replay serve all of them:

- ``minidreamer/Catch-v0``, ``minidreamer/Dodge-v0``, ``minidreamer/Road-v0``: the numpy games of
  ``minidreamer.games``, registered when this module is imported (notebooks 00, 02, 03, 04).
- ``VizdoomTakeCover-v1``: the World Models experiment [WM] (notebook 01).
- ``ALE/<Game>-v5``: Atari with sticky actions [ALE], action repeat 4, 64x64 as in [DV3]
  (notebook 05: Pacman and MsPacman).
- any other gymnasium id, ``"module:EnvName-v0"`` included: adapted by ``adapt.make_gymnasium``
  with gymnasium's wrappers (frames to ``(C, size, size)``, vectors as ``float32 (n,)``, Box
  actions to [-1, 1]; notebook 06).

``Blackout`` blanks observations for stretches of frames, the sensor failures of [DwT], on a fixed,
random or growing schedule, and tells the agent in ``info["observed"]`` which frames were real
(notebook 04).

References:
    [WM]  Ha & Schmidhuber, "World Models", 2018, arXiv:1803.10122 (VizDoom Take Cover).
    [DwT] Zeng, Hsu, Lin, Wang et al., "Dreaming with Transformers", AAAI 2022 workshop
          (driving with sensor failures whose length grows with training).
    [ALE] Machado et al., "Revisiting the Arcade Learning Environment", 2018, arXiv:1709.06009
          (sticky actions, the v5 environments).
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", 2023, arXiv:2301.04104v1.

Introduced in: notebooks/00_start_here.ipynb
"""

import sys
from dataclasses import dataclass

import gymnasium
import numpy as np
from gymnasium import spaces

from minidreamer.adapt import make_gymnasium
from minidreamer.games import SIZES, check_size

GAMES = {"minidreamer/Catch-v0": "CatchEnv", "minidreamer/Dodge-v0": "DodgeEnv",
         "minidreamer/Road-v0": "RoadEnv"}
for _env_id, _cls in GAMES.items():
    if _env_id not in gymnasium.registry:  # re-importing (autoreload) must not re-register
        gymnasium.register(_env_id, entry_point=f"minidreamer.games:{_cls}")


# ----------------------------------------------------------------------------------------------
# Blackout schedules: each answers "a blackout of how many frames starts at this frame?"


@dataclass(frozen=True)
class FixedBlackout:
    """Blank episode steps ``t`` in ``[start, start + length)``; ``length=None`` blanks to the end.

    ``t = 0`` is the reset frame. ``FixedBlackout(start=1, length=None)`` shows Catch's ball only
    in the first frame, so the agent must remember its column.

    Introduced in: notebooks/00_start_here.ipynb
    """

    start: int
    length: int | None = None

    def __post_init__(self):
        if self.start < 0 or (self.length is not None and self.length < 0):
            raise ValueError(f"start={self.start}, length={self.length} must be >= 0")

    def length_limit(self, total_steps: int) -> int:
        return sys.maxsize if self.length is None else self.length

    def draw_length(self, t: int, rng: np.random.Generator, total_steps: int) -> int:
        return self.length_limit(total_steps) if t == self.start else 0


@dataclass(frozen=True)
class RandomBlackout:
    """On any step not in a blackout, start one with probability ``prob``, of uniform length.

    Lengths are drawn from ``[min_length, max_length]``. The reset frame is always observed, and at
    least one observed frame separates two blackouts, so no run of blank frames exceeds max_length.

    Introduced in: notebooks/00_start_here.ipynb
    """

    prob: float
    min_length: int = 1
    max_length: int = 25

    def __post_init__(self):
        if not 0.0 <= self.prob <= 1.0:
            raise ValueError(f"prob={self.prob} must lie in [0, 1]")
        if not 1 <= self.min_length <= self.max_length:
            raise ValueError(f"need 1 <= min_length={self.min_length} <= max_length="
                             f"{self.max_length}")

    def length_limit(self, total_steps: int) -> int:
        return self.max_length

    def draw_length(self, t: int, rng: np.random.Generator, total_steps: int) -> int:
        if t == 0 or rng.random() >= self.prob:
            return 0
        return int(rng.integers(self.min_length, self.length_limit(total_steps) + 1))


@dataclass(frozen=True)
class GrowingBlackout:
    """Random blackouts whose longest possible length grows with the agent's experience [DwT].

    The limit is 0 (no blackouts) for the wrapper's first ``warmup_steps`` steps, counted over all
    episodes, then 1, growing by one frame every ``steps_per_frame`` steps up to ``max_length``.
    Lengths are uniform in ``[1, limit]``; otherwise as ``RandomBlackout``.

    Introduced in: notebooks/00_start_here.ipynb
    """

    prob: float
    warmup_steps: int
    steps_per_frame: int
    max_length: int = 25

    def __post_init__(self):
        if not 0.0 <= self.prob <= 1.0:
            raise ValueError(f"prob={self.prob} must lie in [0, 1]")
        if self.warmup_steps < 0 or self.steps_per_frame < 1 or self.max_length < 0:
            raise ValueError(f"warmup_steps={self.warmup_steps} (>= 0), steps_per_frame="
                             f"{self.steps_per_frame} (>= 1), max_length={self.max_length} (>= 0)")

    def length_limit(self, total_steps: int) -> int:
        if total_steps < self.warmup_steps:
            return 0
        return min(self.max_length, 1 + (total_steps - self.warmup_steps) // self.steps_per_frame)

    def draw_length(self, t: int, rng: np.random.Generator, total_steps: int) -> int:
        limit = self.length_limit(total_steps)
        if t == 0 or limit == 0 or rng.random() >= self.prob:
            return 0
        return int(rng.integers(1, limit + 1))


class Blackout(gymnasium.Wrapper, gymnasium.utils.RecordConstructorArgs):
    """Blank the observation (all zeros) on a schedule; ``info["observed"]`` is True on real frames.

    ``total_steps`` counts this wrapper's steps over its life (for ``GrowingBlackout``);
    ``max_blackout_length`` is the schedule's current limit, for plotting it.

    Introduced in: notebooks/00_start_here.ipynb
    """

    def __init__(self, env: gymnasium.Env,
                 schedule: FixedBlackout | RandomBlackout | GrowingBlackout):
        # RecordConstructorArgs lets env.spec rebuild the wrapper (check_env and vector envs do).
        gymnasium.utils.RecordConstructorArgs.__init__(self, schedule=schedule)
        gymnasium.Wrapper.__init__(self, env)
        self.schedule = schedule
        self.total_steps = 0
        self.t = 0  # episode step; 0 is the reset frame
        self._remaining = 0  # blank frames still to come in the current blackout
        self._was_observed = True
        # Its own generator: drawing from the env's would change the game's random events.
        self._rng = np.random.default_rng()

    @property
    def max_blackout_length(self) -> int:
        """The longest blackout the schedule can start now.

        Introduced in: notebooks/00_start_here.ipynb
        """
        return self.schedule.length_limit(self.total_steps)

    def _mask(self, obs: np.ndarray, info: dict):
        if self._remaining == 0 and self._was_observed:
            self._remaining = self.schedule.draw_length(self.t, self._rng, self.total_steps)
        observed = self._remaining == 0
        if not observed:
            self._remaining -= 1
            obs = np.zeros_like(obs)
        self._was_observed = observed
        return obs, {**info, "observed": observed}

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            # (seed, 1), not seed: the env seeds its own generator with the same number.
            self._rng = np.random.default_rng((seed, 1))
        obs, info = self.env.reset(seed=seed, options=options)
        self.t, self._remaining, self._was_observed = 0, 0, True
        return self._mask(obs, info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        obs, info = self._mask(obs, info)
        self.total_steps += 1  # after the mask: the first warmup_steps steps see a limit of 0
        return obs, reward, terminated, truncated, info


SCHEDULES = {"fixed": (FixedBlackout, "START[:LENGTH]"),
             "random": (RandomBlackout, "PROB[:MIN_LENGTH:MAX_LENGTH]"),
             "growing": (GrowingBlackout, "PROB:WARMUP_STEPS:STEPS_PER_FRAME[:MAX_LENGTH]")}


def parse_blackout(spec: str) -> FixedBlackout | RandomBlackout | GrowingBlackout | None:
    """A schedule from a command-line spec: ``none``, ``fixed:1``, ``random:0.1:1:5``, ...

    The fields after the name are the schedule's own, in order (see ``SCHEDULES``).

    Introduced in: notebooks/04_transformer.ipynb
    """
    name, *fields = spec.split(":")
    if name == "none" and not fields:
        return None
    usage = "; ".join(f"{k}:{form}" for k, (_, form) in SCHEDULES.items())
    if name not in SCHEDULES:
        raise ValueError(f"blackout {spec!r}: use none or one of {usage}")
    cls = SCHEDULES[name][0]
    kinds = [f.type for f in cls.__dataclass_fields__.values()]
    try:
        values = [(float if "float" in str(k) else int)(v) for k, v in zip(kinds, fields)]
        if not 1 <= len(fields) <= len(kinds):
            raise TypeError
        return cls(*values)
    except (TypeError, ValueError) as e:
        why = str(e) or "wrong number of fields"
        raise ValueError(f"blackout {spec!r}: {name} takes {SCHEDULES[name][1]} ({why})")


def blackout_spec(schedule: FixedBlackout | RandomBlackout | GrowingBlackout | None) -> str:
    """The inverse of ``parse_blackout`` (a run folder's ``config.json`` stores this string).

    Introduced in: notebooks/04_transformer.ipynb
    """
    if schedule is None:
        return "none"
    # by class name, not isinstance: a re-imported module (autoreload) has new class objects
    name = next((k for k, (cls, _) in SCHEDULES.items()
                 if type(schedule).__name__ == cls.__name__), None)
    if name is None:
        raise ValueError(f"not a blackout schedule: {schedule!r}")
    values = [getattr(schedule, f) for f in schedule.__dataclass_fields__]
    return ":".join([name] + ["" if v is None else str(v) for v in values]).rstrip(":")


# ----------------------------------------------------------------------------------------------
# make_env: one preprocessing path for the three families


class ChannelsFirst(gymnasium.ObservationWrapper):
    """``(H, W, C)`` -> ``(C, H, W)`` observations, as a view (no copy).

    Introduced in: notebooks/00_start_here.ipynb
    """

    def __init__(self, env: gymnasium.Env):
        super().__init__(env)
        h, w, c = env.observation_space.shape
        self.observation_space = spaces.Box(0, 255, (c, h, w), np.uint8)

    def observation(self, obs: np.ndarray) -> np.ndarray:
        return obs.transpose(2, 0, 1)  # (H, W, C) -> (C, H, W)


def make_atari(env_id: str, size: int = 64, action_repeat: int | None = None, grey: bool = True,
               **kwargs) -> gymnasium.Env:
    """An ALE game as the agent sees it: ``(C, size, size)`` uint8, 4 frames per step.

    Sticky actions as ALE v5 (probability 0.25), the game's minimal action set, the last two
    frames max-pooled, a life lost is *not* an episode end (the agent learns what losing one
    costs from the reward and the frames), grey by default (``grey=False``: RGB).

    Introduced in: notebooks/05_pacman.ipynb
    """
    import ale_py

    gymnasium.register_envs(ale_py)
    if env_id not in gymnasium.registry:
        some = sorted(k for k in gymnasium.registry if k.startswith("ALE/"))[:8]
        raise ValueError(f"unknown Atari id {env_id!r}; valid ids look like {some}")
    # [ALE] sticky actions: with probability 0.25 ALE repeats the previous action, per frame.
    # frameskip=1 here because AtariPreprocessing does the skipping (and max-pools the last two
    # frames to remove flicker). NOTE: Atari100k numbers are often reported without sticky
    # actions; pass repeat_action_probability=0.0 to compare with those.
    ale_kwargs = dict(frameskip=1, repeat_action_probability=0.25, full_action_space=False)
    try:
        env = gymnasium.make(env_id, **{**ale_kwargs, **kwargs})
    except Exception as e:  # ale_py raises several types for a missing ROM or a bad mode
        raise RuntimeError(f"could not create {env_id!r}: {e}") from e
    # noop_max=0: sticky actions already make the start states random [ALE].
    env = gymnasium.wrappers.AtariPreprocessing(
        env, noop_max=0, frame_skip=action_repeat or 4, screen_size=size,
        grayscale_obs=grey, grayscale_newaxis=True, terminal_on_life_loss=False)
    return ChannelsFirst(env)


def _make_vizdoom(env_id: str, size: int, action_repeat: int | None, grey: bool, **kwargs):
    try:
        from vizdoom import gymnasium_wrapper  # noqa: F401  (registers the Vizdoom* ids)
    except ImportError as e:
        raise ImportError("VizDoom is not installed: pip install -r environment.txt") from e
    if env_id not in gymnasium.registry:
        some = sorted(k for k in gymnasium.registry if k.startswith("Vizdoom"))[:8]
        raise ValueError(f"unknown VizDoom id {env_id!r}; valid ids look like {some}")
    # frame_skip=1 scores like [WM] (+1 per tic survived: random play ~210 on Take Cover).
    # VizDoom hides its window itself; render_mode None keeps it headless.
    env = gymnasium.make(env_id, frame_skip=action_repeat or 1, **kwargs)
    screen = env.observation_space["screen"]  # (240, 320, 3) uint8
    env = gymnasium.wrappers.TransformObservation(env, lambda obs: obs["screen"], screen)
    env = gymnasium.wrappers.ResizeObservation(env, (size, size))  # cv2 INTER_AREA
    if grey:
        env = gymnasium.wrappers.GrayscaleObservation(env, keep_dim=True)
    return ChannelsFirst(env)


def make_env(env_id: str, size: int | None = None, action_repeat: int | None = None,
             grey: bool | None = None, **kwargs) -> gymnasium.Env:
    """Make any environment for the agent: ``uint8 (C, size, size)`` frames or float vectors.

    The tiny games, ``ALE/<Game>-v5`` and ``Vizdoom<Task>-v1`` have their own preprocessing
    (``size`` 64 unless given, grey unless ``grey=False``; the tiny games are always grey). Any
    other id goes through ``adapt.make_gymnasium``: gymnasium's wrappers, listed in one table
    there (frames resized to ``size`` or the nearest allowed side, the env's own channels unless
    ``grey=True``, Box actions rescaled to [-1, 1]). ``action_repeat`` defaults to each family's
    convention: 4 for Atari, else 1. Extra keyword arguments go to ``gymnasium.make`` (e.g.
    ``height=20`` for Catch).

    Shapes: observations ``(C, size, size)`` uint8, or ``(n,)`` float32 for vector envs.

    Introduced in: notebooks/00_start_here.ipynb
    """
    family = env_id in GAMES or env_id.startswith(("ALE/", "Vizdoom"))
    if size is not None or family:
        try:
            check_size(64 if size is None else size)
        except ValueError:
            raise ValueError(f"make_env(size={size!r}): pass a power of two in {SIZES}, "
                             "e.g. size=64")
    if not family:
        return make_gymnasium(env_id, size, action_repeat, grey, **kwargs)
    size, grey = 64 if size is None else size, True if grey is None else grey
    if env_id in GAMES:
        env = gymnasium.make(env_id, size=size, **kwargs)
        if action_repeat is not None and action_repeat > 1:
            env = gymnasium.wrappers.RepeatAction(env, action_repeat)
        return env
    if env_id.startswith("ALE/"):
        return make_atari(env_id, size, action_repeat, grey, **kwargs)
    return _make_vizdoom(env_id, size, action_repeat, grey, **kwargs)


def random_returns(env_id: str, episodes: int, seed: int = 0, progress: bool = True,
                   **make_kwargs) -> np.ndarray:
    """Scores of ``episodes`` whole episodes of uniformly random actions: every agent's floor.

    The env is made with ``make_env(env_id, **make_kwargs)`` and seeded once, so the same seed
    gives the same scores.

    Shapes: returns ``(episodes,)`` float64.

    Introduced in: notebooks/00_start_here.ipynb
    """
    from tqdm.auto import trange

    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    env = make_env(env_id, **make_kwargs)
    env.action_space.seed(seed)
    returns = np.zeros(episodes)
    for i in trange(episodes, desc=f"random {env_id}", disable=not progress, leave=False):
        env.reset(seed=seed if i == 0 else None)
        done = False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            returns[i] += reward
            done = terminated or truncated
    env.close()
    return returns
