"""minidreamer: world-model reinforcement learning, built up one notebook at a time.

The library is ordinary Python; the notebooks in ``notebooks/`` reveal it piece by piece with
``minidreamer.show(obj)``. Every module is one concept (see DESIGN.md's library map), and imports
run one way, bottom-up.

Shape glossary (batch-major everywhere, ``(B, T, ...)``):

    B  batch                         T  replay sequence length      H  imagination horizon
    A  action size                   E  embedding / model width     Z  VAE latent size
    K  mixture components            D  deterministic state size    S  stochastic variables
    V  classes per variable          N  two-hot bins                L  transformer context
    nh heads                         hs head size
    C, H, W (images only)            channels, height, width of an observation, channels first

Introduced in: notebooks/00_start_here.ipynb
"""

from minidreamer import envs, machine, presets, replay  # noqa: F401  (envs registers the ids)
from minidreamer.machine import device, precision
from minidreamer.presets import load_preset
from minidreamer.show import show

__all__ = ["show", "load_preset", "device", "precision", "envs", "machine", "presets", "replay"]
__version__ = "0.1.0"
