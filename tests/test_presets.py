import dataclasses

import pytest
import torch

from minidreamer import machine, presets


def test_default_is_small(monkeypatch):
    monkeypatch.delenv("MINIDREAMER_PRESET", raising=False)
    assert presets.load_preset().name == "small"


@pytest.mark.parametrize("name", ["tiny", "small", "long", "paper"])
def test_env_var_picks_preset(monkeypatch, name):
    monkeypatch.setenv("MINIDREAMER_PRESET", name)
    assert presets.load_preset().name == name


def test_unknown_preset_lists_valid_ones(monkeypatch):
    monkeypatch.setenv("MINIDREAMER_PRESET", "huge")
    with pytest.raises(ValueError, match=r"'huge'.*MINIDREAMER_PRESET.*tiny, small, long, paper"):
        presets.load_preset()
    with pytest.raises(ValueError, match="'Small'"):
        presets.load_preset("Small")


def test_presets_grow_and_are_frozen():
    tiny, small = presets.tiny(), presets.small()
    assert tiny.image_size < small.image_size
    assert tiny.baseline_episodes < small.baseline_episodes
    with pytest.raises(dataclasses.FrozenInstanceError):
        small.image_size = 8
    assert dataclasses.replace(small, baseline_episodes=3).baseline_episodes == 3


def test_device(monkeypatch):
    monkeypatch.delenv("MINIDREAMER_DEVICE", raising=False)
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert machine.device().type == expected
    monkeypatch.setenv("MINIDREAMER_DEVICE", "cpu")
    assert machine.device() == torch.device("cpu")
    monkeypatch.setenv("MINIDREAMER_DEVICE", "gpu0")
    with pytest.raises(ValueError, match="gpu0"):
        machine.device()
    monkeypatch.setenv("MINIDREAMER_DEVICE", "cpu")
    assert presets.describe(presets.tiny()).startswith("preset: tiny · device: cpu · precision: ")
    assert presets.describe(presets.tiny()).startswith("preset: tiny · device: ")
