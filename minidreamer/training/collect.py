"""Training loops: collect experience into replay, and fit the world model to replayed batches.

The pieces every agent shares, as small functions:

* ``collect``: run a policy in a gymnasium env and store every step in a ``Replay``, with the
  conventions the world model expects (below);
* ``batch_to_torch``: a replayed numpy batch as float tensors on the model's device;
* ``train_world_model``: ``updates`` gradient steps of the world-model loss, with a progress bar,
  returning the per-update metrics.

Storage conventions (each of them matters to the world model):
step t holds the frame x_t, the reward r_t and ``is_terminal_t`` received on arriving at x_t,
``is_first_t`` for a reset frame, and the action a_t taken after seeing x_t (one-hot for discrete
actions). The terminal frame is stored as its own step with its reward and ``is_terminal`` set
(continue 0); the reset frame that follows is its own step with ``is_first``.

References:
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1.

Introduced in: notebooks/02_rssm.ipynb
"""

from __future__ import annotations

import numpy as np
from tqdm.auto import trange

from minidreamer.envs.spaces import action_size, encode_action
from minidreamer.training.replay import Replay


def collect(env, replay: Replay, steps: int, policy=None, seed: int | None = None,
            progress: bool = True) -> list[float]:
    """Run ``policy(obs, is_first) -> action`` (random if None) for ``steps`` env steps.

    Every step goes into ``replay`` (one stream) with the conventions above. A ``seed`` seeds
    the env and, for random play, the action space, so the same seed collects the same steps.
    Returns the returns of the episodes that finished.

    Introduced in: notebooks/02_rssm.ipynb
    """
    space = env.action_space
    no_action = np.zeros(action_size(space), np.float32)
    obs, _ = env.reset(seed=seed)
    if seed is not None:
        space.seed(seed)  # random play's actions come from the space's own generator
    first, reward, terminal, episode_return, returns = True, 0.0, False, 0.0, []

    def store(obs, action, reward, first, terminal):
        replay.add(obs=obs[None], action=action[None], reward=np.array([reward], np.float32),
                   is_first=np.array([first]), is_terminal=np.array([terminal]))

    for _ in trange(steps, desc="collect", disable=not progress, leave=False):
        action = space.sample() if policy is None else policy(obs, first)
        store(obs, encode_action(space, action), reward, first, terminal)
        obs, reward, terminated, truncated, _ = env.step(action)
        episode_return += reward
        first = False
        if terminated or truncated:
            store(obs, no_action, reward, False, terminated)  # the last frame, continue = 0
            returns.append(episode_return)
            obs, _ = env.reset()
            first, reward, terminal, episode_return = True, 0.0, False, 0.0
    return returns
