import importlib
import inspect

import pytest

from minidreamer.blocks import nn
from minidreamer.show import show, source_of
from minidreamer.training import replay


def test_function_header_and_source():
    header, code = source_of(nn.check_image_size)
    lines, start = inspect.getsourcelines(nn.check_image_size)
    assert header == f"minidreamer/blocks/nn.py  L{start}-{start + len(lines) - 1}"
    assert code.startswith("def check_image_size(")


def test_method_is_dedented():
    header, code = source_of(replay.Replay.sample)
    assert header.startswith("minidreamer/training/replay.py  L")
    assert code.startswith("def sample(")  # dedented out of the class body


def test_class_and_property():
    header, code = source_of(replay.Replay)
    assert code.startswith("class Replay")
    _, prop = source_of(replay.Replay.nbytes)
    assert "def nbytes" in prop


def test_plain_text_outside_ipython(capsys):
    show(nn.MLP.forward)
    out = capsys.readouterr().out
    assert out.startswith("# minidreamer/blocks/nn.py  L")
    assert "def forward(self, x" in out


def test_bad_target_is_a_clear_error():
    with pytest.raises(TypeError, match="show\\(\\) takes a function"):
        show(3)
    with pytest.raises(TypeError, match="len"):
        show(len)  # a builtin has no Python source


def test_not_in_notebook_here():
    # `minidreamer.show` is the function; the module is reached through importlib
    assert importlib.import_module("minidreamer.show")._in_notebook() is False
