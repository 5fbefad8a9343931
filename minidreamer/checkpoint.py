"""Checkpoint files: read safely, and say what differs between two configs.

Every checkpoint of minidreamer is a ``torch.save`` of plain state dicts and tensors with the
config as a dict, so it loads with ``weights_only=True`` (no pickled code runs) and a change to
a config shows as a list of ``field: saved -> current`` lines, not as a shape error.

Introduced in: notebooks/01_world_models.ipynb
"""

from __future__ import annotations

import dataclasses
import os
import pickle

import torch


def config_dict(config) -> dict:
    """A (nested) config dataclass as plain dicts, the form a checkpoint stores.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    return dataclasses.asdict(config)


def config_diff(saved: dict, current: dict, prefix: str = "") -> list[str]:
    """The fields where two config dicts differ, as ``name: saved -> current`` lines.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    diffs = []
    for key in sorted(set(saved) | set(current)):
        a, b = saved.get(key), current.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += config_diff(a, b, f"{prefix}{key}.")
        elif a != b:
            diffs.append(f"{prefix}{key}: {a!r} -> {b!r}")
    return diffs


def read_file(path: str, map_location=None, fix: str = "Delete it to start the run again, or "
              "restore it from a copy") -> dict:
    """``torch.load(path, weights_only=True)``; a truncated or corrupt file is named, with ``fix``.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError) as e:
        raise ValueError(f"checkpoint {path!r} cannot be read ({type(e).__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else 'empty'}); it is truncated or "
                         f"corrupt. {fix}") from None


def save_atomic(data: dict, path: str) -> None:
    """``torch.save(data, path)`` through a temporary file and a rename: an interrupt leaves the
    old file or the new one, never half of one.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    tmp = f"{path}.tmp"
    torch.save(data, tmp)
    os.replace(tmp, path)
