"""V's and M's files: training that resumes where it stopped, and the trained pair shipped in data/.

``fit`` is the one training loop of V and M. Its checkpoint holds the weights, Adam's state, the
loss history and the random states, so a run stopped by Ctrl-C, ``kill`` or a crash and started
again computes exactly what the uninterrupted run would have.

``ship`` keeps the weights and configs of a finished run's V and M (no optimiser) in a folder
with ``info.json`` (how they were made); ``load_shipped`` reads them back and refuses a pair
made for another config, naming the fields. Notebook 01 loads the pair from ``data/`` that the
``long`` preset's run made: V and M trained for hours, to evolve C in within minutes.

Introduced in: notebooks/01_world_models.ipynb
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np
import torch

from minidreamer import machine
from minidreamer.checkpoint import config_diff, read_file
from minidreamer.worldmodels.mdnrnn import MDNRNN
from minidreamer.worldmodels.vae import VAE

FILES = ("vae.pt", "mdnrnn.pt")


def checked_checkpoint(path: str, config, what: str, fix: str = "use another --out folder or "
                       "delete the file to retrain") -> dict | None:
    """The V or M checkpoint at ``path`` (None if there is none), refused when it was made
    under another config than ``config`` (the differing fields named, and ``fix``).

    A config field added since the file was written takes its default, which is how it was made.

    Introduced in: notebooks/01_world_models.ipynb
    """
    if not os.path.exists(path):
        return None
    data = read_file(path, fix=fix[0].upper() + fix[1:])
    current = dataclasses.asdict(config)
    defaults = dataclasses.asdict(type(config)())
    diffs = config_diff({**defaults, **data["config"]}, current)
    if diffs:
        raise ValueError(f"{path} holds a {what} of another config ({'; '.join(diffs)}); {fix}")
    return data


def fit(model, config, steps: int, batch_fn, loss_fn, path: str, desc: str,
           progress: bool, clip: float | None = None, precision: str | None = None,
           generator: torch.Generator | None = None) -> list[dict]:
    """Adam for ``steps`` updates with checkpoint-and-resume; returns the loss history.

    ``path`` is written every 500 updates and on an interrupt or a crash; a run started again on
    it goes on from its last update (``checked_checkpoint`` refuses one of another config).

    The checkpoint holds torch's global random state and ``generator``'s (what ``batch_fn``
    draws with), so a resumed run draws what the uninterrupted one would have.
    ``precision``: ``machine.precision``'s name (None: ``$MINIDREAMER_PRECISION``, else auto);
    bf16 runs the forward passes under autocast, the weights and Adam stay float32.

    Introduced in: notebooks/01_world_models.ipynb
    """
    from tqdm.auto import trange

    device = next(model.parameters()).device
    dtype = machine.precision(precision, device)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    history, done, seconds, start = [], 0, 0.0, time.time()
    saved = checked_checkpoint(path, config, desc)
    if saved is not None:
        model.load_state_dict(saved["model"])
        opt.load_state_dict(saved["opt"])
        history, done = [dict(zip(saved["keys"], row)) for row in saved["history"].tolist()], \
            int(saved["steps"])
        seconds = float(saved.get("seconds", 0.0))  # training time before this call
        if "rng" in saved:  # checkpoints before the random states were saved resume without
            torch.set_rng_state(saved["rng"])
            if generator is not None:
                generator.set_state(saved["generator"])

    def save():
        keys = list(history[0]) if history else []
        data = {"config": dataclasses.asdict(config), "model": model.state_dict(),
                "opt": opt.state_dict(), "steps": len(history), "keys": keys,
                "history": torch.tensor([[h[k] for k in keys] for h in history]),
                "rng": rng[0], "seconds": seconds + time.time() - start}
        if generator is not None:
            data["generator"] = rng[1]
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        torch.save(data, f"{path}.tmp")
        os.replace(f"{path}.tmp", path)

    def snapshot():
        return torch.get_rng_state(), None if generator is None else generator.get_state()

    rng = snapshot()
    try:
        for step in trange(done, steps, desc=desc, disable=not progress, initial=done,
                           total=steps):
            with machine.autocast(dtype, device):
                terms = loss_fn(model, *batch_fn(step))
            if not torch.isfinite(terms.loss):
                raise FloatingPointError(f"{desc}: loss is {terms.loss.item()} at update {step}; "
                                         f"the last good checkpoint is in {path}")
            opt.zero_grad(set_to_none=True)
            terms.loss.backward()
            if clip is not None:  # [WM code] clips each gradient element to [-clip, clip]
                torch.nn.utils.clip_grad_value_(model.parameters(), clip)
            opt.step()
            history.append({k: float(v.detach()) for k, v in vars(terms).items()})
            rng = snapshot()  # the random state after the last finished update
            if (step + 1) % 500 == 0:
                save()
    finally:  # an interrupt or a crash keeps every finished update
        if len(history) > done:
            save()
    return history


def ship(out: str, dest: str, starts: tuple[torch.Tensor, torch.Tensor], info: dict) -> None:
    """Copy the trained V and M of run folder ``out`` to ``dest``: weights and config only.

    ``starts`` (mu, logvar of the recorded first frames, where dreams begin) goes beside them as
    ``starts.npz``, and ``info`` (the command, the data, the hardware, the wall time, the
    losses) as ``info.json``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    os.makedirs(dest, exist_ok=True)
    for name in FILES:
        data = read_file(os.path.join(out, name))
        path = os.path.join(dest, name)
        torch.save({"config": data["config"], "model": data["model"], "steps": data["steps"]},
                   f"{path}.tmp")
        os.replace(f"{path}.tmp", path)
    np.savez(os.path.join(dest, "starts.tmp.npz"), mu=starts[0].numpy(),
             logvar=starts[1].numpy())
    os.replace(os.path.join(dest, "starts.tmp.npz"), os.path.join(dest, "starts.npz"))
    with open(os.path.join(dest, "info.json"), "w") as f:
        json.dump(info, f, indent=1)


def load_shipped(run, folder: str, make: str):
    """V, M and the dreams' start latents shipped in ``folder`` for ``run`` (a
    ``WorldModelsRun``), read with ``weights_only=True``.

    A missing or unreadable file, or a pair made under other configs than ``run``'s, is refused
    with what is wrong and ``make``, the command that makes the pair again.
    Returns ``(vae, rnn, (mu, logvar))``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    models, fix = [], f"make it again with: {make}"
    for model, config, name in ((VAE(run.vae), run.vae, "vae.pt"),
                                (MDNRNN(run.rnn, run.vae.z_size, 3), run.rnn, "mdnrnn.pt")):
        path = os.path.join(folder, name)
        saved = checked_checkpoint(path, config, f"shipped {name[:-3]}", fix)
        if saved is None:
            raise FileNotFoundError(f"no shipped {name} at {path!r}; {fix}")
        model.load_state_dict({k: v.float() for k, v in saved["model"].items()})
        models.append(model.eval())
    path = os.path.join(folder, "starts.npz")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no shipped starts.npz at {path!r}; {fix}")
    try:
        with np.load(path) as f:
            starts = torch.from_numpy(f["mu"]), torch.from_numpy(f["logvar"])
    except (OSError, ValueError, KeyError, EOFError) as e:
        raise ValueError(f"{path!r} cannot be read ({type(e).__name__}); {fix}") from None
    return models[0], models[1], starts
