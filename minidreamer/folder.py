"""A run folder of the command line: an agent built from a preset, ``config.json`` beside its
checkpoint, and the agent rebuilt from the two.

This module sits above ``presets`` (which composes the run configs of ``run.py``,
``experiments.py`` and ``pacman.py``), so configs flow one way: ``machine`` -> the modules ->
``run`` -> ``presets`` -> ``folder`` -> the CLI.

Introduced in: notebooks/05_pacman.ipynb
"""

from __future__ import annotations

import dataclasses
import json
import os

import torch

from minidreamer import machine, presets
from minidreamer.agent import Dreamer, load_checkpoint
from minidreamer.envs import blackout_spec, make_env, parse_blackout
from minidreamer.run import RunConfig


def setup_run(env_id: str, preset_name: str | None, device: str | None = None, seed: int = 0,
              steps: int | None = None, core: dict | None = None,
              run_fields: dict | None = None):
    """A fresh agent and the run config of a preset for ``env_id``, with the CLI's overrides.

    ``core``: ``decoder``, ``dynamics``, and transformer fields (``memory_length``,
    ``blackout``); None keeps the preset's. ``run_fields``: RunConfig fields. Returns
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
    env = make_env(env_id, size=run.size, **run.kwargs_of(0))
    torch.manual_seed(seed)
    agent = Dreamer(agent_config, env.observation_space, env.action_space)
    return preset, agent.to(torch.device(device) if device else machine.device()), run


def write_run_config(out_dir: str, preset_name: str, run: RunConfig, core: dict) -> None:
    """``config.json`` beside a run's checkpoint: what ``load_run`` needs to rebuild it.

    Introduced in: notebooks/05_pacman.ipynb
    """
    os.makedirs(out_dir, exist_ok=True)
    saved = {**dataclasses.asdict(run), "blackout": blackout_spec(run.blackout)}
    with open(os.path.join(out_dir, "config.json"), "w") as f:
        json.dump({"preset": preset_name, "run": saved, "core": core}, f, indent=1)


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
                              core=saved.get("core"), run_fields=fields)
    return agent, run, load_checkpoint(agent, checkpoint)
