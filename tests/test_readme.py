"""The README's "use the library from your own notebook" example runs as written."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_readme_example_runs(capsys):
    text = (ROOT / "README.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)
    assert namespace["batch"]["obs"].shape == (8, 16, 1, 32, 32)
    assert "def sample(" in capsys.readouterr().out


def test_make_lab_passes_allow_root_only_as_root():
    """jupyter refuses to start as root (a container) without --allow-root."""
    import os
    import pathlib
    import subprocess

    root = pathlib.Path(__file__).resolve().parents[1]
    dry = subprocess.run(["make", "-n", "lab"], cwd=root, capture_output=True, text=True,
                         timeout=60).stdout
    line = [x for x in dry.splitlines() if "jupyter lab" in x][-1]
    shown = subprocess.run(["bash", "-c", line.replace(".venv/bin/jupyter", "echo", 1)],
                           capture_output=True, text=True, timeout=60).stdout
    assert shown.startswith("lab notebooks/")
    assert ("--allow-root" in shown) == (os.getuid() == 0)
