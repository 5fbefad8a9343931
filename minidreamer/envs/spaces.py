"""Action spaces as the models see them: the action size A, and actions as vectors.

Introduced in: notebooks/02_rssm.ipynb
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces


def action_size(space: spaces.Space) -> int:
    """The world model's action size A: n for Discrete(n), the flat size for a Box.

    Introduced in: notebooks/02_rssm.ipynb
    """
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    if isinstance(space, spaces.Box) and len(space.shape) == 1:
        return int(space.shape[0])
    raise ValueError(f"minidreamer handles Discrete or 1-d Box action spaces, got {space}")


def encode_action(space: spaces.Space, action) -> np.ndarray:
    """An env action as the model sees it: one-hot for Discrete, float32 for Box.

    Introduced in: notebooks/02_rssm.ipynb
    """
    if isinstance(space, spaces.Discrete):
        if not space.contains(action):
            raise ValueError(f"action {action!r} is not in {space}")
        return np.eye(space.n, dtype=np.float32)[int(action) - space.start]
    return np.asarray(action, np.float32).reshape(space.shape)
