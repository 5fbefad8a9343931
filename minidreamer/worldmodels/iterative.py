"""The iterative training procedure of World Models: C plays, M learns from it, C is evolved again.

The one-shot pipeline (``worldmodels/pipeline.py``) trains M once, on random play, and a dream
can only
be as good as its data. Random play strafes a few tics at a time and dies after ~300 tics; a
good controller holds its strafes, reaches the walls and lives longer, and M has never seen
any of that. So the dream can rank controllers wrongly: a linear C evolved *in the real game*
on the same V and M features scores far above any C evolved in that dream, and the dream gives
it fewer steps than standing still (notebook 01's "Where this run stands").

[WM Sec. 5] proposes the remedy for harder tasks (and does not run it on Take Cover, whose M
it trains once on 10,000 random rollouts):

    1. play the real game with the current C and record frames and actions
    2. train M on everything recorded so far
    3. evolve C inside the new dream; go back to 1

Round k of ours starts from the one-shot run (or round k-1) in ``OUT``:

* C plays ``run.round_episodes`` real episodes, with exploration: each episode draws a rate
  ``eps ~ U(0, run.explore)`` at which the paper's random data policy (a random move held 1-10
  tics) takes over for a while (``dream.explore_moves``). The paper leaves exploration open (it
  suggests M's loss as a curiosity reward); this rule is ours. Without it M would only learn
  what C already does, and C's mistakes would look the same as before.
* V is kept: good play's frames look like random play's.
* M continues from its last checkpoint for ``run.rnn_steps`` more updates on old and new
  episodes together, and C is evolved afresh (from zero) in the new dream.

Each round lives in ``OUT/round<k>/`` (rollouts, latents, ``mdnrnn.pt``, the controller) and,
like every stage, is skipped or resumed when its files are already there. Its ``round.json``
names the settings its play was made with; a call with other settings is refused rather than
handed the old round (``check_round_settings``).

References:
    [WM] Ha & Schmidhuber, "World Models", 2018, arXiv:1803.10122 (Sec. 5).

Introduced in: notebooks/01_world_models.ipynb
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
import shutil

import numpy as np

from minidreamer.checkpoint import config_diff
from minidreamer.worldmodels import pipeline as W
from minidreamer.worldmodels.controller import ControllerConfig
from minidreamer.worldmodels.dream import play_real
from minidreamer.worldmodels.vae import VAE


def round_folder(out: str, k: int) -> str:
    """Where round ``k`` keeps its files: ``OUT/round<k>``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    return os.path.join(out, f"round{k}")


def check_round_settings(folder: str, settings: dict):
    """Refuse a round folder made with other settings than ``settings``; record them if new.

    A folder from before this check (rollouts, no ``round.json``) is refused too: what played
    it is unknown.

    Introduced in: notebooks/01_world_models.ipynb
    """
    path = os.path.join(folder, "round.json")
    if os.path.exists(path):
        with open(path) as f:
            saved = json.load(f)
        if saved.get("round_spread") == 0:  # a setting rounds no longer have; 0 played C alone
            saved.pop("round_spread")
        diffs = config_diff(saved, settings)
        if diffs:
            raise ValueError(f"{folder} holds a round played with other settings (there -> "
                             f"asked: {'; '.join(diffs)}); use another --out folder or delete "
                             f"{folder} to play the round again")
        return
    if glob.glob(os.path.join(folder, "rollouts", "chunk_*.npz")):
        raise ValueError(f"{folder} holds a round from before rounds recorded their settings "
                         f"(no round.json); delete {folder} to play the round again")
    os.makedirs(folder, exist_ok=True)
    with open(f"{path}.tmp", "w") as f:
        json.dump(settings, f, indent=1)
    os.replace(f"{path}.tmp", path)


def collect_with_controller(run: W.WorldModelsRun, folder: str, vae: VAE, rnn,
                            config: ControllerConfig, params: np.ndarray, seed: int,
                            progress: bool = True):
    """C (with exploration) plays ``run.round_episodes`` real episodes into ``folder/rollouts``.

    Written ``W.CHUNK`` episodes a file, as ``collect`` does; chunks already there are kept.
    Episode i of the round is seeded ``seed + i``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    check_round_settings(folder, {"player": W.controller_tag(config), "seed": seed,
                                  "round_episodes": run.round_episodes, "explore": run.explore})
    os.makedirs(os.path.join(folder, "rollouts"), exist_ok=True)
    chunks = (run.round_episodes + W.CHUNK - 1) // W.CHUNK
    have = len(glob.glob(os.path.join(folder, "rollouts", "chunk_*.npz")))
    for k in range(have, chunks):
        n = min(W.CHUNK, run.round_episodes - k * W.CHUNK)
        _, episodes = play_real(lambda: W.make_game(run), vae, rnn, config, params, n,
                                seed + k * W.CHUNK, explore=run.explore, record=True,
                                progress=progress)
        W.save_chunk(os.path.join(folder, "rollouts", f"chunk_{k:04d}.npz"), episodes)


def all_episodes(out: str, rounds: int) -> tuple[dict, dict]:
    """Actions, deaths and latents of the random episodes and of rounds 1..``rounds``, in order.

    Each folder's ``latents.npz`` holds its own episodes' (mu, logvar); no frame is loaded.

    Introduced in: notebooks/01_world_models.ipynb
    """
    folders = [out] + [round_folder(out, k) for k in range(1, rounds + 1)]
    parts = [W.load_rollouts(f, keys=("action", "done")) for f in folders]
    stored = [np.load(os.path.join(f, "latents.npz")) for f in folders]
    data = {key: np.concatenate([p[key] for p in parts]) for key in ("action", "done", "lengths")}
    data["starts"] = np.concatenate([[0], np.cumsum(data["lengths"])[:-1]])
    latents = {key: np.concatenate([s[key] for s in stored]) for key in ("mu", "logvar")}
    if len(latents["mu"]) != len(data["action"]):
        raise ValueError(f"the latents in {folders} cover {len(latents['mu'])} frames but the "
                         f"rollouts {len(data['action'])}: delete the stale latents.npz")
    return data, latents


def iterate(run: W.WorldModelsRun, out: str, vae: VAE, config: ControllerConfig,
            seed: int = 0, progress: bool = True, workers=None) -> list[dict]:
    """Rounds 1..``run.rounds`` on top of the one-shot run in ``out``; one result per round.

    Needs ``out``'s M and its controller for ``config`` (``evolve_and_score``). Each result is
    ``evolve_and_score``'s for that round's C, plus ``played``: the lengths of the episodes the
    previous C played to make the round's data, and ``rnn``: the round's M. ``workers``: as
    ``evolve_and_score``'s (the rounds' own play, with exploration, runs here).

    Introduced in: notebooks/01_world_models.ipynb
    """
    path = os.path.join(out, f"controller_{W.controller_tag(config)}.npz")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no {path}: evolve C in the one-shot dream first "
                                "(worldmodels.evolve_and_score) before the rounds")
    _, rnn = W.load_models(run, out)
    params, previous, results = np.load(path)["params"], out, []
    for k in range(1, run.rounds + 1):
        folder = round_folder(out, k)
        collect_with_controller(run, folder, vae, rnn, config, params, 100_000 * k + seed,
                                progress)
        frames = int(W.load_rollouts(folder, keys=())["lengths"].sum())
        stored = os.path.join(folder, "latents.npz")
        if not os.path.exists(stored) or len(np.load(stored)["mu"]) != frames:
            W.encode(vae, W.load_rollouts(folder), folder)  # only this round's frames are read
        data, latents = all_episodes(out, k)
        m_path = os.path.join(folder, "mdnrnn.pt")
        if not os.path.exists(m_path):  # M continues from the previous round's checkpoint
            shutil.copy(os.path.join(previous, "mdnrnn.pt"), f"{m_path}.tmp")
            os.replace(f"{m_path}.tmp", m_path)
        longer = dataclasses.replace(run, rnn_steps=(k + 1) * run.rnn_steps)
        rnn, _ = W.train_mdnrnn(longer, folder, data, latents, seed + k, progress)
        result = W.evolve_and_score(run, folder, vae, rnn, W.start_states(data, latents),
                                    config, seed, progress, workers)
        played = W.load_rollouts(folder, keys=())["lengths"]
        results.append({**result, "played": played, "rnn": rnn})
        params, previous = result["params"], folder
    return results
