"""The package's layout: imports run one way, from the shared parts up to the command line.

Each module belongs to a unit: a folder (``dreamer/``, ``worldmodels/``, ...) or a top-level
module (``presets.py``, ...). A module may import its own unit and the units of lower levels,
never a unit of its own level or above; so ``worldmodels/`` never imports ``dreamer/``, the
models never import the training loops, and only the command line imports ``cli/``.
"""

import ast
import pathlib

import minidreamer

PACKAGE = pathlib.Path(minidreamer.__file__).parent
LEVELS = {
    "machine": 0, "show": 0, "viz": 0, "checkpoint": 0, "distributed": 0,  # no minidreamer imports
    "blocks": 1,  # layers and distributions
    "envs": 2,
    "worldmodels": 3, "transformer": 3,  # the two generations that stand on blocks alone
    "dreamer": 4,  # the RSSM world model; its core may be the transformer
    "training": 5,  # replay and the loops
    "explore": 6,  # reward-free exploration on the Dreamer's world model and actor-critic
    "presets": 7,  # sizes and budgets of every notebook
    "run_folder": 8,
    "studies": 9,  # the notebooks' larger experiments
    "exercises": 9,  # the notebooks' self-check cells
    "cli": 10,
    "__main__": 11, "__init__": 11,  # python -m minidreamer; the public face
}


def modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        yield "minidreamer." + ".".join(parts), parts[0], path


def imports(path: pathlib.Path) -> set[str]:
    """Every minidreamer module ``path`` imports, at the top or inside a function."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.startswith("minidreamer"):
                for alias in node.names:  # a submodule, if that is what the name is
                    sub = f"{node.module}.{alias.name}"
                    is_module = (PACKAGE.parent / (sub.replace(".", "/") + ".py")).exists() or \
                        (PACKAGE.parent / sub.replace(".", "/")).is_dir()
                    found.add(sub if is_module else node.module)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("minidreamer")}
    return found


def unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_every_module_has_a_level():
    missing = {u for _, u, _ in modules()} - set(LEVELS)
    assert not missing, f"give these units a level in LEVELS: {missing}"


def test_imports_run_one_way():
    wrong = []
    for name, own, path in modules():
        for target in imports(path):
            other = unit(target)
            if other != own and LEVELS[other] >= LEVELS[own]:
                wrong.append(f"{name} imports {target} ({own} is level {LEVELS[own]}, "
                             f"{other} level {LEVELS[other]})")
    assert not wrong, "\n".join(wrong)


def test_no_import_cycles():
    graph = {name: set() for name, _, _ in modules()}
    for name, _, path in modules():
        for target in imports(path):
            for candidate in (target, target + ".__init__"):
                if candidate in graph and candidate != name:
                    graph[name].add(candidate)
    # a package's __init__ sits above its own modules: drop those edges to find real cycles
    graph = {k: {t for t in v if not (k.endswith("__init__") and t.startswith(k[:-9]))}
             for k, v in graph.items()}
    state, cycles = {}, []

    def visit(node, stack):
        state[node] = "open"
        for nxt in graph[node]:
            if state.get(nxt) == "open":
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = "done"

    for node in graph:
        if node not in state:
            visit(node, [node])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_the_levels_test_can_fail(tmp_path):
    """The parser sees a function-level import of a unit above (a check that cannot fail is no
    check)."""
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from minidreamer.cli.main import main\n")
    assert "minidreamer.cli.main" in imports(bad)


def test_the_public_face_lists_what_it_exports():
    """``import minidreamer as md``: every exported name exists, and the package docstring, the
    page a user reads first, names each of the classes and functions it exports."""
    missing = [n for n in minidreamer.__all__ if not hasattr(minidreamer, n)]
    assert not missing, missing
    doc = minidreamer.__doc__
    unlisted = [n for n in minidreamer.__all__ if callable(getattr(minidreamer, n))
                and f"md.{n}" not in doc and n not in ("device", "precision")]
    assert not unlisted, f"add to minidreamer's docstring: {unlisted}"
