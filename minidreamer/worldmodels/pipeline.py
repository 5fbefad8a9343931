"""The World Models pipeline, stage by stage, each stage resumable [WM Sec. 4].

    1. collect   random rollouts of the real game (rollouts.py) -> rollouts/chunk_*.npz
    2. train V   the VAE on every recorded frame                -> vae.pt
    3. encode    every frame to (mu, log sigma^2)               -> latents.npz
    4. train M   the MDN-RNN on the latent sequences            -> mdnrnn.pt
    5. evolve C  CMA-ES inside M's dream at temperature tau     -> controller_<tag>.npz
    6. score C   100 episodes of the real game                  -> controller_<tag>.npz (real)

Every stage writes its artefact atomically into one run folder and is skipped when that artefact
is already there, so a rerun (or a notebook restarted halfway) picks up where the last one
stopped. Inside the long stages too: rollouts are written 50 episodes a file, V and M save their
progress (random states included) every 500 updates and on an interrupt and resume exactly
(``files.fit``), and CMA-ES saves each generation's scores and replays them (``evolve``). A V
or M checkpoint made under another config is refused with the differing fields named.

The CLI runs the same functions: ``python -m minidreamer worldmodels --preset small --out DIR``
(``cli/worldmodels.py``).

References:
    [WM] Ha & Schmidhuber, "World Models", 2018, arXiv:1803.10122.

Introduced in: notebooks/01_world_models.ipynb
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time

import numpy as np
import torch

from minidreamer.worldmodels import workers as spread
from minidreamer.worldmodels.controller import ControllerConfig, evolve, input_size
from minidreamer.worldmodels.dream import dream_returns, one_hot, play_real
from minidreamer.worldmodels.files import checked_checkpoint, fit
from minidreamer.worldmodels.mdnrnn import MDNRNN, MDNRNNConfig, mdnrnn_loss
# stage 1, here too so that every stage is pipeline.<name> (notebook 01 calls them so)
from minidreamer.worldmodels.rollouts import (CHUNK, collect, load_rollouts,  # noqa: F401
                                             make_game, random_episode, save_chunk, save_npz)
from minidreamer.worldmodels.vae import VAE, VAEConfig, sample_latent, vae_loss


@dataclasses.dataclass(frozen=True)
class WorldModelsRun:
    """Budget and sizes of one World Models experiment.

    Introduced in: notebooks/01_world_models.ipynb
    """

    vae: VAEConfig
    rnn: MDNRNNConfig
    controller: ControllerConfig
    episodes: int = 10_000  # random rollouts; [WM] 10,000
    vae_epochs: float = 10.0  # passes of V over all frames; [WM code] 10
    rnn_steps: int = 4000  # M updates; [WM code] Doom: 24,380 (400 epochs; 4000 is CarRacing's)
    eval_episodes: int = 100  # real episodes per controller; [WM] 100
    max_steps: int = 2100  # real and dreamed episode cap; [WM code] 2100
    env_id: str = "VizdoomTakeCover-v1"
    # The iterative procedure of [WM Sec. 5] (iterative.py), not run by the paper on Take Cover:
    rounds: int = 0  # rounds of: C plays the real game, M learns from it, C is evolved again
    round_episodes: int = 400  # real episodes C plays each round
    explore: float = 0.5  # each such episode mixes in random held moves at a rate ~ U(0, explore)

    def __post_init__(self):
        for name in ("episodes", "rnn_steps", "eval_episodes", "max_steps", "round_episodes"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"WorldModelsRun.{name} must be a positive int, got {value!r}")
        if not isinstance(self.rounds, int) or self.rounds < 0:
            raise ValueError(f"WorldModelsRun.rounds must be an int >= 0, got {self.rounds!r}")
        if not 0 <= self.explore <= 1:
            raise ValueError(f"WorldModelsRun.explore must be in [0, 1], got {self.explore!r}")
        if not self.vae_epochs > 0:
            raise ValueError(f"WorldModelsRun.vae_epochs must be > 0, got {self.vae_epochs!r}")


def train_vae(run: WorldModelsRun, out: str, data: dict, seed: int = 0,
              progress: bool = True, precision: str | None = None) -> tuple[VAE, list[dict]]:
    """Stage 2: V on random frames, ``vae_epochs`` passes at ``vae.batch_size`` frames.

    ``precision``: see ``machine.precision`` (None: ``$MINIDREAMER_PRECISION``, else auto).

    Introduced in: notebooks/01_world_models.ipynb
    """
    torch.manual_seed(seed)
    model, obs = VAE(run.vae), torch.from_numpy(data["obs"])
    steps = max(1, int(run.vae_epochs * len(obs) / run.vae.batch_size))
    g = torch.Generator().manual_seed(seed)
    order = torch.cat([torch.randperm(len(obs), generator=g)
                       for _ in range(int(np.ceil(run.vae_epochs)) + 1)])

    def batch(step):
        return (obs[order[step * run.vae.batch_size:(step + 1) * run.vae.batch_size]],)

    history = fit(model, run.vae, steps, batch, vae_loss, os.path.join(out, "vae.pt"),
                     "train V", progress, precision=precision)
    return model.eval(), history


@torch.no_grad()
def encode(model: VAE, data: dict, out: str, batch: int = 1000) -> dict:
    """Stage 3: (mu, logvar) of every frame, cached in ``latents.npz``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    path = os.path.join(out, "latents.npz")
    if os.path.exists(path) and len(np.load(path)["mu"]) == len(data["obs"]):
        return dict(np.load(path))
    mus, logvars = [], []
    for i in range(0, len(data["obs"]), batch):
        mu, logvar = model.encode(torch.from_numpy(data["obs"][i:i + batch]))
        mus.append(mu.numpy())
        logvars.append(logvar.numpy())
    latents = {"mu": np.concatenate(mus), "logvar": np.concatenate(logvars)}
    save_npz(path, **latents)
    return latents


def sequence_batch(data: dict, latents: dict, config: MDNRNNConfig, g: torch.Generator):
    """B episodes from their first step, up to T steps each; z resampled from (mu, sigma) [WM].

    Every sequence starts where its episode starts, because what kills the player is not in
    one frame: Take Cover's health falls with each hit, and only an LSTM that has seen the whole
    episode from its start can count the hits. Shorter episodes are padded and masked, and the
    batch is cut to its longest episode. With ``config.chunked`` the batch is chunk k of B
    episodes (k drawn so that every chunk of the data is as likely), steps [0, (k+1) T), and its
    first k T steps are the burn-in that only sets the LSTM's state. Shapes: ``z (B, k T + T',
    Z)``, ``action (B, ., 3)``, ``done, mask (B, .)``; then ``burn_in`` = k T, an int.

    Introduced in: notebooks/01_world_models.ipynb
    """
    B, L = config.batch_size, config.seq_len
    lengths = torch.as_tensor(data["lengths"])
    k = 0
    if config.chunked:  # chunk k of an episode exists where its length > k L
        chunks = (lengths + L - 1) // L  # (N,)
        per_k = torch.bincount(chunks - 1).flip(0).cumsum(0).flip(0)  # episodes with chunk k
        k = int(torch.multinomial(per_k.float(), 1, generator=g))
        long_enough = torch.nonzero(chunks > k)[:, 0]
        episode = long_enough[torch.randint(len(long_enough), (B,), generator=g)]
    else:
        episode = torch.randint(len(lengths), (B,), generator=g)
    T = int(min((k + 1) * L, lengths[episode].max()))
    start = torch.as_tensor(data["starts"])[episode]  # (B,)
    idx = start[:, None] + torch.arange(T)  # (B, T)
    end = start + lengths[episode]  # (B,)
    mask = idx < end[:, None]
    idx = torch.minimum(idx, end[:, None] - 1)
    mu, logvar = torch.from_numpy(latents["mu"])[idx], torch.from_numpy(latents["logvar"])[idx]
    action = one_hot(torch.from_numpy(data["action"].astype(np.int64))[idx].reshape(-1))
    done = torch.from_numpy(data["done"])[idx] & mask
    return sample_latent(mu, logvar, g), action.reshape(B, T, -1), done, mask, k * L


def train_mdnrnn(run: WorldModelsRun, out: str, data: dict, latents: dict, seed: int = 0,
                 progress: bool = True, precision: str | None = None) -> tuple[MDNRNN, list[dict]]:
    """Stage 4: M by teacher forcing on latent sequences.

    ``precision``: see ``machine.precision`` (None: ``$MINIDREAMER_PRECISION``, else auto).

    Introduced in: notebooks/01_world_models.ipynb
    """
    torch.manual_seed(seed)
    model = MDNRNN(run.rnn, run.vae.z_size, 3)
    g = torch.Generator().manual_seed(seed)
    history = fit(model, run.rnn, run.rnn_steps,
                     lambda step: sequence_batch(data, latents, run.rnn, g), mdnrnn_loss,
                     os.path.join(out, "mdnrnn.pt"), "train M", progress, run.rnn.grad_clip,
                     precision, g)
    return model.eval(), history


def score_real(run: WorldModelsRun, vae: VAE, rnn: MDNRNN, config: ControllerConfig,
               params: np.ndarray, episodes: int, seed: int = 0, envs: int = 8,
               progress: bool = True, workers=None) -> np.ndarray:
    """Real-game returns of controller ``params``, ``envs`` games at a time (``play_real``).

    Episode i is seeded ``seed + i``. ``workers`` (``workers.Workers`` or ``RankWorkers``):
    the episodes split among them, the same returns.

    Introduced in: notebooks/01_world_models.ipynb
    """
    if workers is not None and workers.count > 1:
        return spread.score_real(functools.partial(make_game, run), vae, rnn, config, params,
                                 episodes, seed, envs, workers)
    return play_real(lambda: make_game(run), vae, rnn, config, params, episodes, seed, envs,
                     progress=progress)[0]


def start_states(data: dict, latents: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """(mu, logvar) of every episode's first frame: where dreams begin [WM code].

    Introduced in: notebooks/01_world_models.ipynb
    """
    first = data["starts"]
    return torch.from_numpy(latents["mu"][first]), torch.from_numpy(latents["logvar"][first])


def controller_tag(config: ControllerConfig) -> str:
    """The file tag of a controller: temperature, inputs, generations, e.g. ``tau1.15_zch_g20``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    inputs = "z" + ("c" if config.use_c else "") + ("h" if config.use_h else "")
    return f"tau{config.temperature:g}_{inputs}_g{config.generations}"


def evolve_and_score(run: WorldModelsRun, out: str, vae: VAE, rnn: MDNRNN,
                     starts: tuple[torch.Tensor, torch.Tensor], config: ControllerConfig,
                     seed: int = 0, progress: bool = True, workers=None) -> dict:
    """Stages 5 and 6 for one controller config: evolve in the dream, then play the real game.

    Returns (and caches in ``controller_<tag>.npz``) the params, the CMA-ES history, 100 dream
    returns at the training temperature, the real returns and the wall time of each part.
    ``workers`` (``workers.Workers``: processes here, or ``RankWorkers``: torchrun's ranks):
    each generation's candidates and the real episodes split among them, with the results one
    process gets.

    Introduced in: notebooks/01_world_models.ipynb
    """
    path = os.path.join(out, f"controller_{controller_tag(config)}.npz")
    if os.path.exists(path):
        return dict(np.load(path))
    config = dataclasses.replace(config, max_steps=run.max_steps)
    generations = path.replace(".npz", ".generations.npz")  # a stopped CMA-ES resumes from it
    ev = evolve(spread.dream_fitness(rnn, config, starts, workers),  # workers: candidates split
                input_size(config, run.vae.z_size, run.rnn.hidden) + 1, config, seed, progress,
                resume=generations)
    t1 = time.time()  # evolve_s: the time of every generation, a stopped run's included
    dream = dream_returns(rnn, config, ev.params[None], run.eval_episodes, starts, seed + 7)[0]
    real = score_real(run, vae, rnn, config, ev.params, run.eval_episodes, 10_000 + seed,
                      progress=progress, workers=workers)
    keys = ("generation", "best", "mean", "worst", "sigma")
    result = {"params": ev.params, "dream": dream, "real": real,
              "history": np.array([[h[k] for k in keys] for h in ev.history]),
              "evolve_s": ev.seconds, "real_s": time.time() - t1}
    save_npz(path, **result)
    os.remove(generations)
    return result


def load_models(run: WorldModelsRun, out: str) -> tuple[VAE, MDNRNN]:
    """V and M as trained in ``out`` (``weights_only=True``), for the notebook and the CLI.

    Introduced in: notebooks/01_world_models.ipynb
    """
    models = []
    for model, config, name in ((VAE(run.vae), run.vae, "vae.pt"),
                                (MDNRNN(run.rnn, run.vae.z_size, 3), run.rnn, "mdnrnn.pt")):
        saved = checked_checkpoint(os.path.join(out, name), config, name)
        if saved is None:
            raise FileNotFoundError(f"no {name} in {out!r}: train it first")
        model.load_state_dict(saved["model"])
        models.append(model.eval())
    return models[0], models[1]
