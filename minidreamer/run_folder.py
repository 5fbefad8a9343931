"""A run folder of the command line: an agent built from a preset, ``config.json`` beside its
checkpoint, and the agent rebuilt from the two.

It sits above ``presets`` (which composes every module's config) and below the studies and the
command line, which build their runs with it.

Introduced in: notebooks/05_pacman.ipynb
"""

from __future__ import annotations

import dataclasses
import json
import os

import torch

from minidreamer import presets
from minidreamer.dreamer.agent import Dreamer, load_checkpoint
from minidreamer.envs.blackout import blackout_spec, parse_blackout
from minidreamer.envs.make import make_env
from minidreamer.training.run_config import RunConfig

SETTING_PARTS = ("world_model", "rssm", "actor_critic", "transformer", "run")


def _optional_type(config, field: str) -> type:
    """The type of ``config``'s field declared ``int | None`` (or float, str): int, float, str."""
    declared = str(next(f.type for f in dataclasses.fields(config) if f.name == field))
    first = declared.replace(" ", "").split("|")[0]
    kinds = {"int": int, "float": float, "str": str}
    if first not in kinds:
        raise ValueError(f"{declared} fields can't be set from text")
    return kinds[first]


def apply_settings(agent_config, run: RunConfig, settings: list[str] | None):
    """``agent_config`` and ``run`` with ``PART.FIELD=VALUE`` changes (the CLI's ``--set``).

    PART is one of ``SETTING_PARTS`` (an ``AgentConfig`` part, or ``run`` for the RunConfig);
    VALUE is read as the field's type (a bool from 0/1/true/false). E.g.
    ``world_model.prior_heads=0``, ``actor_critic.entropy=3e-4``, ``run.train_ratio=64``.
    Returns ``(agent_config, run)``; a bad setting raises ValueError naming it.

    Introduced in: notebooks/06_your_env.ipynb
    """
    for setting in settings or []:
        key, _, value = setting.partition("=")
        part, _, field = key.partition(".")
        sub = run if part == "run" else getattr(agent_config, part, None)
        if not value or part not in SETTING_PARTS or not hasattr(sub, field):
            raise ValueError(f"--set {setting!r}: expected PART.FIELD=VALUE with PART one of "
                             f"{', '.join(SETTING_PARTS)} and FIELD one of its config's fields "
                             f"(e.g. world_model.prior_heads=0, run.seq_len=32)")
        old = getattr(sub, field)
        try:
            if isinstance(old, bool):
                if value.lower() not in ("0", "1", "true", "false"):
                    raise ValueError(value)
                new = value.lower() in ("1", "true")
            elif isinstance(old, (int, float, str)):
                new = type(old)(value)
            elif old is None:  # an optional field (e.g. run.size): the type it is declared with
                new = _optional_type(sub, field)(value)
            else:
                raise ValueError(f"{type(old).__name__} fields can't be set from text")
        except ValueError as error:
            raise ValueError(f"--set {setting!r}: {field} is a {type(old).__name__} "
                             f"(now {old!r}); {error}") from None
        if part == "run":
            run = dataclasses.replace(run, **{field: new})
        else:
            agent_config = dataclasses.replace(
                agent_config, **{part: dataclasses.replace(sub, **{field: new})})
    return agent_config, run


def setup_run(env_id: str, preset_name: str | None, device: str | None = None, seed: int = 0,
              steps: int | None = None, core: dict | None = None,
              run_fields: dict | None = None, settings: list[str] | None = None):
    """A fresh agent and the run config of a preset for ``env_id``, with the CLI's overrides.

    ``core``: ``decoder``, ``dynamics``, and transformer fields (``memory_length``,
    ``blackout``); None keeps the preset's. ``run_fields``: RunConfig fields. ``settings``:
    ``apply_settings``'s ``PART.FIELD=VALUE`` changes, applied last. Returns
    ``(preset, agent, run)``.

    Introduced in: notebooks/05_pacman.ipynb
    """
    preset = presets.load_preset(preset_name)
    agent_config, run = preset.dreamer_for(env_id)
    run = dataclasses.replace(run, **{"env_id": env_id, "seed": seed,
                                      "steps": run.steps if steps is None else steps,
                                      **(run_fields or {})})
    core = {k: v for k, v in (core or {}).items() if v is not None}
    world_model = {k: core.pop(k) for k in ("decoder", "dynamics") if k in core}
    agent_config = dataclasses.replace(
        agent_config, world_model=dataclasses.replace(agent_config.world_model, **world_model),
        transformer=dataclasses.replace(agent_config.transformer, **core))
    agent_config, run = apply_settings(agent_config, run, settings)
    env = make_env(env_id, size=run.size, **run.kwargs_of(0))
    torch.manual_seed(seed)
    agent = Dreamer(agent_config, env.observation_space, env.action_space, device=device,
                    batch_rows=run.batch_size * run.seq_len)
    return preset, agent, run


def write_run_config(out_dir: str, preset_name: str, run: RunConfig, core: dict,
                     settings: list[str] | None = None) -> None:
    """``config.json`` beside a run's checkpoint: what ``load_run`` needs to rebuild it.

    Introduced in: notebooks/05_pacman.ipynb
    """
    os.makedirs(out_dir, exist_ok=True)
    saved = {**dataclasses.asdict(run), "blackout": blackout_spec(run.blackout)}
    with open(os.path.join(out_dir, "config.json"), "w") as f:
        json.dump({"preset": preset_name, "run": saved, "core": core,
                   "settings": list(settings or [])}, f, indent=1)


def load_run(checkpoint: str, device: str | None = None) -> tuple[Dreamer, RunConfig, dict]:
    """The agent of a CLI run (``checkpoint.pt`` with its ``config.json`` beside it), its run
    config, and the checkpoint's extra entries (``step``, ``updates``, ``seconds``).

    Introduced in: notebooks/05_pacman.ipynb
    """
    config_path = os.path.join(os.path.dirname(checkpoint), "config.json")
    for path in (checkpoint, config_path):
        if not os.path.exists(path):
            raise FileNotFoundError(f"no {os.path.basename(path)} at {path!r} (a run folder "
                                    f"of `python -m minidreamer train` holds both)")
    with open(config_path) as f:
        saved = json.load(f)
    fields = {**saved["run"], "blackout": parse_blackout(saved["run"].get("blackout", "none"))}
    _, agent, run = setup_run(saved["run"]["env_id"], saved["preset"], device,
                              core=saved.get("core"), run_fields=fields,
                              settings=saved.get("settings"))
    return agent, run, load_checkpoint(agent, checkpoint)
