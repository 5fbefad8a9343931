"""Training loops: collect experience into replay, and fit the world model to replayed batches.

The pieces every agent shares, as small functions:

* ``collect``: run a policy in a gymnasium env and store every step in a ``Replay``, with the
  conventions the world model expects (below);
* ``batch_to_torch``: a replayed numpy batch as float tensors on the model's device;
* ``train_world_model``: ``updates`` gradient steps of the world-model loss, with a progress bar,
  returning the per-update metrics.

Storage conventions (the calibration of DESIGN.md found each of them mattered):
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
import torch
from gymnasium import spaces
from tqdm.auto import trange

from minidreamer import machine
from minidreamer.replay import Replay
from minidreamer.world_model import WorldModel, world_model_loss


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


def collect(env, replay: Replay, steps: int, policy=None, seed: int | None = None,
            progress: bool = True) -> list[float]:
    """Run ``policy(obs, is_first) -> action`` (random if None) for ``steps`` env steps.

    Every step goes into ``replay`` (one stream) with the conventions above. Returns the returns
    of the episodes that finished.

    Introduced in: notebooks/02_rssm.ipynb
    """
    space = env.action_space
    no_action = np.zeros(action_size(space), np.float32)
    obs, _ = env.reset(seed=seed)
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


def batch_to_torch(batch: dict[str, np.ndarray], device="cpu") -> dict[str, torch.Tensor]:
    """The replay's numpy batch as tensors (frames stay uint8 until the model preprocesses them).

    An ``observed`` entry (the blackout flags, notebook 04) comes along when the batch has one.

    Introduced in: notebooks/02_rssm.ipynb
    """
    keys = ("obs", "action", "reward", "is_first", "is_terminal")
    keys += ("observed",) if "observed" in batch else ()
    return {k: torch.as_tensor(batch[k], device=device) for k in keys}


def train_world_model(model: WorldModel, optimizer: torch.optim.Optimizer, replay: Replay,
                      updates: int, batch_size: int, seq_len: int, seed: int = 0,
                      progress: bool = True,
                      precision: str | None = None) -> list[dict[str, float]]:
    """``updates`` steps of Adam on the world-model loss; the metrics of each update.

    ``precision``: ``machine.precision``'s name (None: ``$MINIDREAMER_PRECISION``, else auto).
    Stops with an error naming the update and the term if a loss becomes NaN or infinite.

    Introduced in: notebooks/02_rssm.ipynb
    """
    rng = np.random.default_rng(seed)
    device = next(model.parameters()).device
    dtype = machine.precision(precision, device)
    history = []
    bar = trange(updates, desc="world model", disable=not progress, leave=False)
    for i in bar:
        batch = batch_to_torch(replay.sample(batch_size, seq_len, rng), device)
        with machine.autocast(dtype, device):
            loss, metrics, _ = world_model_loss(model, **batch)
        if not torch.isfinite(loss):
            bad = [k for k, v in metrics.items() if not torch.isfinite(v)]
            raise FloatingPointError(f"world-model loss is not finite at update {i}: {bad}")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), model.config.grad_clip)
        optimizer.step()
        history.append({k: float(v.detach()) for k, v in metrics.items()})
        if i % 50 == 0:
            bar.set_postfix(loss=f"{history[-1]['loss']:.1f}")
    return history
