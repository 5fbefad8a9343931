"""The library explains itself: every public symbol says which notebook introduces it."""

import importlib
import inspect
import pathlib
import pkgutil
import re

import pytest

import minidreamer

ROOT = pathlib.Path(__file__).resolve().parents[1]
INTRODUCED = re.compile(r"Introduced in: (notebooks/\S+\.ipynb)\s*$")


def public_symbols():
    for info in pkgutil.walk_packages(minidreamer.__path__, "minidreamer."):
        module = importlib.import_module(info.name)
        yield module.__name__, module
        for name, obj in vars(module).items():
            if name.startswith("_") or not (inspect.isfunction(obj) or inspect.isclass(obj)):
                continue
            if obj.__module__ == module.__name__:
                yield f"{module.__name__}.{name}", obj


def test_every_public_symbol_names_its_notebook():
    missing, dangling = [], []
    for name, obj in public_symbols():
        match = INTRODUCED.search(inspect.getdoc(obj) or "")
        if not match:
            missing.append(name)
        elif not (ROOT / match.group(1)).exists():
            dangling.append(f"{name} -> {match.group(1)}")
    assert not missing, f"docstrings without 'Introduced in: notebooks/...': {missing}"
    assert not dangling, f"docstrings naming a notebook that does not exist: {dangling}"


def test_library_files_stay_small():
    for path in (ROOT / "minidreamer").rglob("*.py"):
        lines = path.read_text().splitlines()
        name = path.relative_to(ROOT)
        assert len(lines) <= 400, f"{name} has {len(lines)} lines; split it by concept"
        long = [i + 1 for i, line in enumerate(lines) if len(line) > 100]
        assert not long, f"{name}: lines over 100 characters: {long}"


# The functions the notebooks show to explain the agent fit on one screen (docstring included).
SHOWN = ["minidreamer.dreamer.world_model:world_model_loss",
         "minidreamer.dreamer.actor_critic:ActorCritic.losses",
         "minidreamer.dreamer.agent:Dreamer.train_step",
         "minidreamer.training.loop:train_agent",
         "minidreamer.presets:small"]


@pytest.mark.parametrize("target", SHOWN)
def test_shown_functions_fit_a_screen(target):
    module, _, attr = target.partition(":")
    obj = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    lines = inspect.getsource(obj).splitlines()
    assert len(lines) <= 40, f"{target} has {len(lines)} lines; at most 40 fit a notebook screen"
