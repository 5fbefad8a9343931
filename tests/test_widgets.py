"""Notebook 01's widgets: the logic classes, and that the ipywidgets front ends build."""

import numpy as np
import pytest
import torch

from minidreamer.worldmodels.controller import ControllerConfig
from minidreamer.worldmodels.dream import DreamEnv
from minidreamer.worldmodels.mdnrnn import MDNRNN, MDNRNNConfig
from minidreamer.worldmodels.vae import VAE, VAEConfig
from minidreamer.worldmodels.widgets import (DreamPlayer, LatentExplorer, dream_player,
                                             latent_sliders, png)


@pytest.fixture
def models():
    torch.manual_seed(0)
    return VAE(VAEConfig(z_size=4, depth=4)).eval(), MDNRNN(MDNRNNConfig(hidden=8), 4, 3).eval()


def test_latent_explorer_redecodes_when_a_dimension_moves(models):
    vae, _ = models
    frames = np.random.default_rng(0).integers(0, 255, (5, 3, 64, 64), dtype=np.uint8)
    explorer = LatentExplorer(vae, frames)
    before = explorer.image()
    assert before.shape == (64, 64, 3) and before.dtype == np.uint8
    explorer.set(2, 3.0)
    assert not np.array_equal(explorer.image(), before)
    with pytest.raises(ValueError, match="dimension 9"):
        explorer.set(9, 0.0)
    frame = explorer.random_frame()
    assert any(np.array_equal(frame, f) for f in frames)
    assert png(explorer.image())[:4] == b"\x89PNG"
    ui = latent_sliders(explorer, dims=3)
    assert len(ui.children[2].children) == 3


def test_dream_player_buttons_override_the_controller(models):
    vae, rnn = models
    with torch.no_grad():
        rnn.head.bias[0] = -20.0  # never dies: the test steps freely
    starts = (torch.zeros(2, 4), torch.zeros(2, 4))
    params = np.zeros(4 + 16 + 1)
    params[-1] = 5.0  # tanh(5) > 1/3: the controller always presses right
    player = DreamPlayer(DreamEnv(vae, rnn, starts, temperature=1.0), ControllerConfig(), params)
    player.step()
    assert player.last_action == 1
    player.press("left")
    player.step()
    assert player.last_action == 2
    player.press(None)
    player.step()
    assert player.last_action == 1 and player.t == 3
    with pytest.raises(ValueError, match="unknown action 'up'"):
        player.press("up")
    player.set_temperature(0.3)
    assert player.env.temperature == 0.3
    ui = dream_player(player)
    ui.children[2].children[0].value = 1  # one tick of the Play control steps the dream
    assert player.t == 4
