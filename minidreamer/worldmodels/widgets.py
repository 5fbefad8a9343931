"""Notebook 01's interactive pieces: latent sliders on V, and a player for M's dream.

The logic lives in two plain classes that tests drive directly; the ipywidgets front ends only
wire sliders and buttons to their methods [WM interactive article, worldmodels.github.io]:

* ``LatentExplorer``: a latent vector z whose dimensions can be set one at a time and decoded by
  V, or reset to the encoding of a random real frame.
* ``DreamPlayer``: a ``DreamEnv`` stepped by the evolved controller, unless a button overrides
  the action (left, stay, right); the temperature can change mid-dream.

Introduced in: notebooks/01_world_models.ipynb
"""

from __future__ import annotations

import io

import numpy as np
import torch

from minidreamer.worldmodels.controller import ControllerConfig
from minidreamer.worldmodels.dream import DreamEnv, controller_action
from minidreamer.worldmodels.vae import VAE

ACTION_NAMES = {"stay": 0, "right": 1, "left": 2}  # Take Cover's Discrete(3) (controller.py)


def png(image: np.ndarray, scale: int = 4) -> bytes:
    """An ``(H, W, 3)`` uint8 image as PNG bytes, each pixel drawn ``scale`` times wider.

    Introduced in: notebooks/01_world_models.ipynb
    """
    import matplotlib.pyplot as plt

    big = image.repeat(scale, 0).repeat(scale, 1)
    buffer = io.BytesIO()
    plt.imsave(buffer, big, format="png")
    return buffer.getvalue()


class LatentExplorer:
    """A latent z to edit by hand and decode with V.

    Introduced in: notebooks/01_world_models.ipynb
    """

    def __init__(self, vae: VAE, frames: np.ndarray, seed: int = 0):
        self.vae, self.frames = vae, frames  # frames (N, 3, 64, 64) uint8 to draw starts from
        self.rng = np.random.default_rng(seed)
        self.z = torch.zeros(vae.config.z_size)
        self.random_frame()

    @torch.no_grad()
    def random_frame(self) -> np.ndarray:
        """Set z to the mean encoding of a random recorded frame; returns that frame."""
        self.frame = self.frames[self.rng.integers(len(self.frames))]
        self.z = self.vae.encode(torch.from_numpy(self.frame)[None])[0][0]
        return self.frame

    def set(self, dim: int, value: float):
        """Set dimension ``dim`` of z."""
        if not 0 <= dim < len(self.z):
            raise ValueError(f"latent dimension {dim} does not exist; z has {len(self.z)}")
        self.z[dim] = float(value)

    @torch.no_grad()
    def image(self) -> np.ndarray:
        """V's decoding of z as ``(64, 64, 3)`` uint8."""
        return (self.vae.decode(self.z[None])[0].permute(1, 2, 0) * 255).round().byte().numpy()


def latent_sliders(explorer: LatentExplorer, dims: int = 8):
    """ipywidgets: ``dims`` sliders on z's first dimensions, a decoded image, a random-frame button.

    Introduced in: notebooks/01_world_models.ipynb
    """
    import ipywidgets as widgets

    view = widgets.Image(value=png(explorer.image()), format="png")
    real = widgets.Image(value=png(np.moveaxis(explorer.frame, 0, -1)), format="png")
    sliders = [widgets.FloatSlider(value=float(explorer.z[i]), min=-3, max=3, step=0.05,
                                   description=f"z[{i}]", continuous_update=True)
               for i in range(dims)]

    def on_slide(change, i):
        explorer.set(i, change["new"])
        view.value = png(explorer.image())

    for i, s in enumerate(sliders):
        s.observe(lambda change, i=i: on_slide(change, i), names="value")
    button = widgets.Button(description="random frame")

    def on_click(_):
        real.value = png(np.moveaxis(explorer.random_frame(), 0, -1))
        for i, s in enumerate(sliders):  # moving the sliders re-decodes through on_slide
            s.value = float(explorer.z[i])
        view.value = png(explorer.image())

    button.on_click(on_click)
    pictures = widgets.HBox([widgets.VBox([widgets.Label("real frame"), real]),
                             widgets.VBox([widgets.Label("V's decoding of z"), view])])
    return widgets.VBox([pictures, button, widgets.VBox(sliders)])


class DreamPlayer:
    """Step a dream with the controller, or with an action you choose.

    Introduced in: notebooks/01_world_models.ipynb
    """

    def __init__(self, env: DreamEnv, config: ControllerConfig, params: np.ndarray,
                 seed: int = 0):
        self.env, self.config, self.params = env, config, params
        self.override: int | None = None
        self.reset(seed)

    def reset(self, seed: int | None = None):
        self.obs, _ = self.env.reset(seed=seed)
        self.t, self.alive, self.last_action = 0, True, None

    def press(self, name: str | None):
        """Override the controller with ``"left"``, ``"stay"`` or ``"right"``; None hands back."""
        if name is not None and name not in ACTION_NAMES:
            raise ValueError(f"unknown action {name!r}; use one of {sorted(ACTION_NAMES)}")
        self.override = None if name is None else ACTION_NAMES[name]

    def set_temperature(self, tau: float):
        if not tau >= 0:
            raise ValueError(f"temperature must be >= 0, got {tau!r}")
        self.env.temperature = float(tau)

    def step(self) -> np.ndarray:
        """One dream step (a fresh dream after a death); returns the decoded frame."""
        if not self.alive:
            self.reset()
        if self.override is not None:
            action = self.override
        else:
            action = controller_action(self.config, self.params, self.obs, self.env.rnn.z_size)
        self.obs, _, terminated, truncated, _ = self.env.step(action)
        self.t, self.alive, self.last_action = self.t + 1, not (terminated or truncated), action
        return self.env.render()


def dream_player(player: DreamPlayer, interval_ms: int = 100):
    """ipywidgets: a Play control stepping the dream, a tau slider, left / stay / right / auto.

    Introduced in: notebooks/01_world_models.ipynb
    """
    import ipywidgets as widgets

    names = {v: k for k, v in ACTION_NAMES.items()}
    view = widgets.Image(value=png(player.env.render()), format="png")
    status = widgets.Label()
    play = widgets.Play(value=0, min=0, max=100_000, interval=interval_ms)
    tau = widgets.FloatSlider(value=player.env.temperature, min=0.0, max=2.0, step=0.05,
                              description="tau")

    def on_tick(_):
        view.value = png(player.step())
        state = "dead: a new dream starts" if not player.alive else "alive"
        who = "you" if player.override is not None else "controller"
        status.value = (f"step {player.t} · {state} · action {names[player.last_action]} "
                        f"({who}) · tau {player.env.temperature:.2f}")

    play.observe(on_tick, names="value")
    tau.observe(lambda change: player.set_temperature(change["new"]), names="value")
    buttons = []
    for label in ("left", "stay", "right", "auto"):
        b = widgets.Button(description=label)
        b.on_click(lambda _, label=label: player.press(None if label == "auto" else label))
        buttons.append(b)
    return widgets.VBox([view, status, widgets.HBox([play, tau]), widgets.HBox(buttons)])
