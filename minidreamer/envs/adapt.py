"""Your own environment: any gymnasium env, adapted to what the agent takes, in one place.

The agent (``agent.check_spaces``) takes two kinds of observation and two kinds of action:

- frames: ``uint8 (C, size, size)``, C = 1 (grey) or 3 (RGB), ``size`` a power of two in
  ``games.SIZES`` (the conv encoder halves the side down to 4);
- vectors: a 1-d ``Box``, as ``float32`` (the MLP encoder reads them through symlog);
- actions: ``Discrete(n)``, or a 1-d ``Box`` with finite bounds.

``make_gymnasium`` makes any registered id with ``gymnasium.make`` (the form
``"module:EnvName-v0"`` imports ``module`` first, which registers the env: gymnasium's own rule)
and applies gymnasium's wrappers, in this order:

===========================  ===================================================================
what the env gives           what is applied
===========================  ===================================================================
frames ``(H, W, C)``         kept as they are (channels last, as ALE and most pixel envs)
frames ``(C, H, W)``         moved to channels last, so gymnasium's image wrappers can read them
frames ``(H, W)``            a channel axis added: ``(H, W, 1)``
any frame side               ``ResizeObservation`` to ``size`` (default: the allowed size nearest
                             to the frame's longer side; MiniGrid's 40 x 40 -> 32)
``grey=True`` and RGB        ``GrayscaleObservation`` (``grey=None``, the default: the env's own
                             channels)
frames, then                 ``ChannelsFirst``: ``(C, size, size)``, as the encoder reads them
a 1-d ``Box`` of vectors     ``DtypeObservation`` to ``float32`` where it is another dtype
a 1-d ``Box`` of actions     ``RescaleAction`` to [-1, 1] where its bounds are others: the actor's
                             actions are a tanh mean in [-1, 1] (``distributions.BoundedNormal``)
``action_repeat`` k > 1      ``RepeatAction`` (rewards summed over the k steps)
===========================  ===================================================================

Everything else is refused with the wrapper to apply: ``Dict`` and ``Tuple`` observations
(``FlattenObservation``, or for MiniGrid ``ImgObsWrapper(RGBImgObsWrapper(env))``), frames that are
not ``uint8``, not 1 or 3 channels, actions that are neither ``Discrete`` from 0 nor a bounded 1-d
``Box``. The time limit is the env's registered ``max_episode_steps`` (pass
``max_episode_steps=...`` to set one: an env without any can run an evaluation forever).

Introduced in: notebooks/06_your_env.ipynb
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from minidreamer.envs.games import SIZES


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


def nearest_size(side: int) -> int:
    """The allowed frame side (``games.SIZES``) nearest to ``side``; the larger one on a tie.

    Introduced in: notebooks/06_your_env.ipynb
    """
    return min(SIZES, key=lambda s: (abs(s - side), -s))


# ``module:EnvName-v0`` ids of minidreamer's own modules before the package had folders: a run
# folder or a table that names one still makes the same env
MOVED_MODULES = {"minidreamer.suite:": "minidreamer.studies.suite:"}


def gymnasium_make(env_id: str, **kwargs) -> gymnasium.Env:
    """``gymnasium.make(env_id, **kwargs)``, its failure passed on as a ValueError naming the id.

    Introduced in: notebooks/06_your_env.ipynb
    """
    for old, new in MOVED_MODULES.items():
        env_id = new + env_id.removeprefix(old) if env_id.startswith(old) else env_id
    try:
        return gymnasium.make(env_id, **kwargs)
    except Exception as e:  # unregistered id, a module that fails to import, a bad keyword
        raise ValueError(f"gymnasium cannot make {env_id!r}: {type(e).__name__}: {e}. "
                         f"Register it with gymnasium.register, or name it as "
                         f"'module:EnvName-v0' so that importing the module registers it; the "
                         f"tiny games, 'ALE/<Game>-v5' and 'Vizdoom<Task>-v1' are built in") from e


def adapt_frames(env: gymnasium.Env, size: int | None, grey: bool | None) -> gymnasium.Env:
    """Frames of any side and channel layout -> ``uint8 (C, size, size)`` (the table above).

    Introduced in: notebooks/06_your_env.ipynb
    """

    space, name = env.observation_space, env.spec.id if env.spec else type(env).__name__
    shape = space.shape
    if space.dtype != np.uint8:
        raise ValueError(f"{name}: frames must be uint8 in 0..255, got {space.dtype} "
                         f"{shape}; wrap the env in gymnasium.wrappers.TransformObservation "
                         f"that scales them to uint8")
    if len(shape) == 2:
        env = gymnasium.wrappers.ReshapeObservation(env, (*shape, 1))
    elif shape[-1] not in (1, 3) and shape[0] in (1, 3):  # channels first: make them last
        c, h, w = shape
        env = gymnasium.wrappers.TransformObservation(
            env, lambda obs: np.ascontiguousarray(obs.transpose(1, 2, 0)),
            spaces.Box(0, 255, (h, w, c), np.uint8))
    elif shape[-1] not in (1, 3):
        raise ValueError(f"{name}: frames of shape {shape} have neither 1 nor 3 channels first "
                         f"or last; pick the channels with gymnasium.wrappers."
                         f"TransformObservation (e.g. obs[..., :3] for RGBA)")
    h, w, c = env.observation_space.shape
    if size is None:
        size = nearest_size(max(h, w))
    elif size not in SIZES:
        raise ValueError(f"size={size!r} (--size) is not a frame side the encoder takes; use a "
                         f"power of two in {SIZES}, e.g. {nearest_size(max(h, w))} for {name}'s "
                         f"{h}x{w} frames")
    if (h, w) != (size, size):
        env = gymnasium.wrappers.ResizeObservation(env, (size, size))  # cv2 INTER_AREA
    if grey and c == 3:
        env = gymnasium.wrappers.GrayscaleObservation(env, keep_dim=True)
    return ChannelsFirst(env)


def adapt_observations(env: gymnasium.Env, size: int | None,
                       grey: bool | None) -> gymnasium.Env:
    """Frames through ``adapt_frames``, vectors to ``float32``; anything else refused.

    Introduced in: notebooks/06_your_env.ipynb
    """
    space, name = env.observation_space, env.spec.id if env.spec else type(env).__name__
    if isinstance(space, spaces.Dict) and "image" in space.spaces:
        raise ValueError(f"{name} gives Dict observations {space}; for MiniGrid use "
                         f"minigrid.wrappers.ImgObsWrapper(RGBImgObsWrapper(env)) (frames), "
                         f"else pick the image with gymnasium.wrappers.FilterObservation")
    if isinstance(space, (spaces.Dict, spaces.Tuple)):
        raise ValueError(f"{name} gives {type(space).__name__} observations {space}; minidreamer "
                         f"takes one Box (frames or a vector): wrap the env in "
                         f"gymnasium.wrappers.FlattenObservation, or keep one entry")
    if not isinstance(space, spaces.Box) or len(space.shape) not in (1, 2, 3):
        raise ValueError(f"{name} gives observations {space}; minidreamer takes a Box of frames "
                         f"(H, W[, C]) or a 1-d Box vector: for Discrete observations wrap it in "
                         f"gymnasium.wrappers.FlattenObservation (one-hot)")
    if len(space.shape) == 1:
        if space.dtype != np.float32:
            env = gymnasium.wrappers.DtypeObservation(env, np.float32)
        return env
    return adapt_frames(env, size, grey)


def adapt_actions(env: gymnasium.Env) -> gymnasium.Env:
    """``Discrete(n)`` as it is; a bounded 1-d ``Box`` rescaled to [-1, 1]; else refused.

    Introduced in: notebooks/06_your_env.ipynb
    """
    space, name = env.action_space, env.spec.id if env.spec else type(env).__name__
    if isinstance(space, spaces.Discrete):
        if space.start != 0:
            raise ValueError(f"{name}: Discrete actions must start at 0, got {space}; shift "
                             f"them with a gymnasium.ActionWrapper")
        return env
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"{name} has actions {space}; minidreamer acts in Discrete(n) or a 1-d "
                         f"Box: flatten a Box with a gymnasium.ActionWrapper, or map Discrete(n) "
                         f"onto MultiDiscrete / MultiBinary actions with one")
    if not (np.isfinite(space.low).all() and np.isfinite(space.high).all()):
        raise ValueError(f"{name}: Box actions need finite bounds, got {space}; give them bounds "
                         f"with gymnasium.wrappers.ClipAction inside an ActionWrapper")
    if not (np.all(space.low == -1.0) and np.all(space.high == 1.0)):
        # the actor's actions lie in [-1, 1]; RescaleAction maps them onto the env's [low, high]
        ones = np.ones(space.shape, np.float32)
        env = gymnasium.wrappers.RescaleAction(env, -ones, ones)
    return env


def make_gymnasium(env_id: str, size: int | None = None, action_repeat: int | None = None,
                   grey: bool | None = None, **kwargs) -> gymnasium.Env:
    """Any gymnasium id, with the wrappers of this module's table (``make_env``'s general path).

    Shapes: observations ``uint8 (C, size, size)`` or ``float32 (n,)``.

    Introduced in: notebooks/06_your_env.ipynb
    """
    env = adapt_actions(adapt_observations(gymnasium_make(env_id, **kwargs), size, grey))
    if action_repeat is not None and action_repeat > 1:
        env = gymnasium.wrappers.RepeatAction(env, action_repeat)
    return env
