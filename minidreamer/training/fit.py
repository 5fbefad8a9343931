"""Fit a world model to replayed batches: the loop of notebook 02 (no actor, no env).

Introduced in: notebooks/02_rssm.ipynb
"""

from __future__ import annotations

import numpy as np
import torch
from tqdm.auto import trange

from minidreamer import machine
from minidreamer.dreamer.world_model import WorldModel, batch_to_torch, world_model_loss
from minidreamer.training.replay import Replay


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
