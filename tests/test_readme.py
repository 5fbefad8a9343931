"""The README: short, its example runs, and its headline numbers are those of data/."""

import csv
import json
import os
import pathlib
import re
import subprocess

import gymnasium
import numpy as np
from gymnasium import spaces

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_readme_is_short():
    lines = README.splitlines()
    assert len(lines) <= 150 and len(README) <= 12_000, (len(lines), len(README))
    in_code, long = False, []
    for i, line in enumerate(lines, 1):
        in_code ^= line.startswith("```")
        if not in_code and len(line) > 200:
            long.append(i)
    assert not long, f"README lines over 200 characters outside code: {long}"


class _Walk(gymnasium.Env):
    """A 3-step walk to the right: a stand-in for the README's ``MyEnv``."""
    observation_space = spaces.Box(-1, 1, (2,), np.float32)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.full(2, self.t / 3, np.float32), float(action), self.t >= 3, False, {}


def test_readme_own_env_example_runs(tmp_path, monkeypatch, capsys):
    code = re.search(r"```python\n(.*?)```", README, re.S).group(1)
    code = code.replace('"small"', '"tiny"').replace('"runs/my_env"', repr(str(tmp_path)))
    monkeypatch.setattr(gymnasium, "register", lambda env_id, entry_point, **kwargs: gymnasium.
                        envs.registration.register(env_id, entry_point=entry_point, **kwargs)
                        if env_id not in gymnasium.registry else None)
    exec(compile(code, "README.md", "exec"), {"MyEnv": _Walk})
    mean = float(capsys.readouterr().out.strip().splitlines()[-1])
    assert 0.0 <= mean <= 3.0
    assert (tmp_path / "checkpoint.pt").exists()


def _rows(stem):
    """A data/ table's rows, or a JSON file's numbers flattened to one row."""
    path = ROOT / "data" / stem
    if path.with_suffix(".csv").exists():
        with open(path.with_suffix(".csv")) as f:
            return list(csv.DictReader(line for line in f if not line.startswith("#")))
    found = {}

    def walk(obj, key=""):
        if isinstance(obj, dict):
            for k, v in obj.items():
                walk(v, f"{key}.{k}")
        elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
            found[key] = str(obj)
    walk(json.loads((path / "eval.json").read_text()))
    return [found]


def _matches(shown, value):
    """``shown`` (as printed: "+0.98", "−155", "906") is ``value`` rounded to its decimals."""
    try:
        v = float(value)
    except ValueError:
        return False
    decimals = len(shown.split(".")[1]) if "." in shown else 0
    return abs(float(shown) - v) <= 0.5 * 10 ** -decimals + 1e-9


def test_every_headline_number_is_in_its_source():
    section = README.split("## Headline results")[1].split("\n## ")[0]
    rows = [r for r in section.splitlines() if r.startswith("| ") and "docs/results.md#" in r]
    assert 3 <= len(rows) <= 10
    for row in rows:
        _, what, result, source, _ = row.split("|")
        stem = re.search(r"results\.md#(\w+)", source).group(1)
        values = [v for r in _rows(stem) for v in r.values() if v]
        numbers = re.findall(r"[+−-]?\d+(?:\.\d+)?", result)
        assert numbers, row
        for n in numbers:
            shown = n.replace("−", "-").lstrip("+")
            assert any(_matches(shown, v) for v in values), f"{n} of '{what.strip()}' not in {stem}"


def test_the_headline_check_can_fail():
    assert not any(_matches("0.97", v) for v in ["0.96", "0.98", "x"])
    assert _matches("906", "905.50") and _matches("-155", "-154.706")


def test_make_lab_passes_allow_root_only_as_root():
    """jupyter refuses to start as root (a container) without --allow-root."""
    dry = subprocess.run(["make", "-n", "lab"], cwd=ROOT, capture_output=True, text=True,
                         timeout=60).stdout
    line = [x for x in dry.splitlines() if "jupyter lab" in x][-1]
    shown = subprocess.run(["bash", "-c", line.replace(".venv/bin/jupyter", "echo", 1)],
                           capture_output=True, text=True, timeout=60).stdout
    assert shown.startswith("lab notebooks/")
    assert ("--allow-root" in shown) == (os.getuid() == 0)


def _outputs(notebook: pathlib.Path) -> str:
    """Everything a notebook's cells printed or returned as text."""
    text = []
    for cell in json.loads(notebook.read_text())["cells"]:
        for out in cell.get("outputs", []):
            text.append("".join(out.get("text", "")))
            text.append("".join(out.get("data", {}).get("text/plain", "")))
    return "\n".join(text)


def test_every_notebook_rows_result_is_in_that_notebooks_outputs():
    section = README.split("## The notebooks")[1].split("\n## ")[0]
    rows = [r for r in section.splitlines() if r.startswith("| [`")]
    assert len(rows) == len(list((ROOT / "notebooks").glob("*.ipynb")))
    for row in rows:
        cells = [c.strip() for c in row.split("|")[1:-1]]
        notebook = ROOT / re.search(r"\((notebooks/[^)]+\.ipynb)\)", cells[0]).group(1)
        printed = _outputs(notebook)
        numbers = re.findall(r"[+−-]?\d+(?:\.\d+)?", cells[2])  # "trains, and what it shows"
        assert numbers, row
        for n in numbers:
            shown = n.replace("−", "-").lstrip("+")
            whole = rf"(?<![\d.]){re.escape(shown)}(?![\d])"  # 0.98, not 10.985
            assert re.search(whole, printed), f"{n} of {notebook.name}'s row is not in its outputs"
