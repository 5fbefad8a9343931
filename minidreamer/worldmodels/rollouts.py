"""Stage 1 of World Models: random rollouts of the real game, written 50 episodes a file.

The data policy is the paper's for Doom: a random move held for a few tics [WM code]
(``random_episode``). ``collect`` keeps the chunk files already written, so an interrupted
collection goes on where it stopped; ``load_rollouts`` reads them back as one array per key.

References:
    [WM] Ha & Schmidhuber, "World Models", 2018, arXiv:1803.10122.

Introduced in: notebooks/01_world_models.ipynb
"""

from __future__ import annotations

import glob
import os

import gymnasium
import numpy as np
import torch

from minidreamer.envs.make import make_env
from minidreamer.worldmodels.controller import to_discrete


CHUNK = 50  # episodes per rollout file: an interrupt loses at most one chunk


def save_npz(path: str, **arrays):
    """``np.savez`` through a temporary file and a rename: the file is whole or absent.

    Introduced in: notebooks/01_world_models.ipynb
    """
    tmp = f"{path}.tmp.npz"  # np.savez adds .npz to names without it
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def make_game(run) -> gymnasium.Env:
    """The real game: 64x64 colour frames, one tic a step, capped at ``max_steps``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    return gymnasium.wrappers.TimeLimit(make_env(run.env_id, size=64, grey=False),
                                        run.max_steps)


def random_episode(env: gymnasium.Env, rng: np.random.Generator, seed: int) -> dict:
    """One episode of the paper's data policy: a uniform a in [-1, 1] held for 1-10 steps.

    Shapes: ``obs (T, 3, 64, 64)`` uint8; ``action (T,)`` action index; ``done (T,)`` bool,
    True where that action ended the episode by a death.

    Introduced in: notebooks/01_world_models.ipynb
    """
    obs, _ = env.reset(seed=seed)
    frames, actions, dones = [], [], []
    done, t, repeat = False, 0, 1
    while not done:
        if t % repeat == 0:  # [WM code extract.py] a fresh random action every 1-10 steps
            a = int(to_discrete(torch.tensor(rng.uniform(-1, 1))))
            repeat = int(rng.integers(1, 11))
        frames.append(obs)
        obs, _, terminated, truncated, _ = env.step(a)
        actions.append(a)
        dones.append(terminated)
        done, t = terminated or truncated, t + 1
    return {"obs": np.stack(frames), "action": np.array(actions, np.int8),
            "done": np.array(dones)}


def save_chunk(path: str, episodes: list[dict]):
    """Episodes (dicts of ``obs``, ``action``, ``done``) as one rollout file, written atomically.

    Introduced in: notebooks/01_world_models.ipynb
    """
    save_npz(path, **{key: np.concatenate([e[key] for e in episodes]) for key in episodes[0]},
          lengths=np.array([len(e["action"]) for e in episodes]))


def collect(run, out: str, seed: int = 0, progress: bool = True):
    """Stage 1: ``run.episodes`` random episodes in chunk files; existing chunks are kept.

    Introduced in: notebooks/01_world_models.ipynb
    """
    from tqdm.auto import tqdm

    os.makedirs(os.path.join(out, "rollouts"), exist_ok=True)
    env, chunks = make_game(run), (run.episodes + CHUNK - 1) // CHUNK
    have = len(glob.glob(os.path.join(out, "rollouts", "chunk_*.npz")))
    with tqdm(total=run.episodes, initial=min(have * CHUNK, run.episodes), disable=not progress,
              desc="random rollouts") as bar:
        for k in range(have, chunks):
            rng = np.random.default_rng([seed, k])
            n = min(CHUNK, run.episodes - k * CHUNK)
            eps = []
            for i in range(n):
                eps.append(random_episode(env, rng, seed * 1_000_003 + k * CHUNK + i))
                bar.update()
            save_chunk(os.path.join(out, "rollouts", f"chunk_{k:04d}.npz"), eps)
    env.close()


def load_rollouts(out: str, keys: tuple[str, ...] = ("obs", "action", "done")) -> dict:
    """All recorded chunks, concatenated; ``starts`` indexes each episode's first step.

    ``keys`` picks what to load (``lengths`` always comes): M's training needs no frames.

    Introduced in: notebooks/01_world_models.ipynb
    """
    files = sorted(glob.glob(os.path.join(out, "rollouts", "chunk_*.npz")))
    if not files:
        raise FileNotFoundError(f"no rollouts in {os.path.join(out, 'rollouts')!r}: run the "
                                "collect stage first (python -m minidreamer worldmodels ...)")
    parts = []
    for f in files:
        with np.load(f) as chunk:
            parts.append({k: chunk[k] for k in (*keys, "lengths")})
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    data["starts"] = np.concatenate([[0], np.cumsum(data["lengths"])[:-1]])
    return data
