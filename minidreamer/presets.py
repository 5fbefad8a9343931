"""Presets: one name picks every size and budget in the walkthrough.

Every notebook runs under these presets, read from the environment variable ``MINIDREAMER_PRESET``:

    tiny   tests and CI: seconds per notebook, the same code paths at toy sizes
    small  the default: a learner's laptop CPU, about 30 minutes per notebook on 2 cores
    long   small, but World Models (notebook 01) at a few hours on 2 cores: its shipped V and M
    paper  a GPU: the sizes the papers use

A preset is a frozen dataclass. Later stages add their own module configs as fields (an
``RSSMConfig`` lives in ``rssm.py`` and is composed here), so that this file is the one place where
the three budgets are written down side by side. Change one field with ``dataclasses.replace``::

    p = dataclasses.replace(load_preset("small"), baseline_episodes=20)

References:
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1.

Introduced in: notebooks/00_start_here.ipynb
"""

from __future__ import annotations

import dataclasses
import os

from minidreamer import machine
from minidreamer.dreamer.actor_critic import ActorCriticConfig
from minidreamer.dreamer.agent import AgentConfig
from minidreamer.dreamer.planner import PlannerConfig
from minidreamer.dreamer.rssm import RSSMConfig
from minidreamer.dreamer.world_model import WorldModelConfig
from minidreamer.envs.blackout import GrowingBlackout
from minidreamer.explore.ensemble import ExploreConfig
from minidreamer.training.run_config import RunConfig
from minidreamer.transformer.core import TransformerConfig
from minidreamer.worldmodels.controller import ControllerConfig
from minidreamer.worldmodels.mdnrnn import MDNRNNConfig
from minidreamer.worldmodels.pipeline import WorldModelsRun
from minidreamer.worldmodels.vae import VAEConfig

ENV_VAR = "MINIDREAMER_PRESET"
DEFAULT = "small"


@dataclasses.dataclass(frozen=True)
class PlanningRun:
    """Notebook 02: a world model trained on tall Catch from random play, then a CEM planner.

    Introduced in: notebooks/02_rssm.ipynb
    """

    env_height: int  # Catch rows: an episode is env_height - 1 steps
    prefill_steps: int  # random env steps collected before training
    updates: int  # world-model updates (each model of the notebook gets as many)
    batch_size: int  # B segments per update
    seq_len: int  # T steps per segment
    eval_episodes: int  # episodes the planner and random play are scored on
    world_model: WorldModelConfig
    rssm: RSSMConfig
    planner: PlannerConfig


@dataclasses.dataclass(frozen=True)
class DreamerRun:
    """Notebook 03 and the CLI: the agent's networks and the run's budget for one env.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    agent: AgentConfig
    run: RunConfig


@dataclasses.dataclass(frozen=True)
class TransformerRun:
    """Notebook 04's budget: both cores' sizes, one training run's budget, the tasks.

    Introduced in: notebooks/04_transformer.ipynb
    """

    agent: AgentConfig  # sizes of the agent; the core is picked per run by ``core``
    run: RunConfig  # budget of a memory-task run (steps, ratio, batch); env set per task
    heights: tuple[int, ...]  # Catch heights of the memory task, one env each
    long_memory: int  # the long memory length M (episodes of the tallest height fit in it)
    warm_steps: int  # env steps of the warm-started run
    strategy_steps: int  # env steps of each blank-inputs run
    strategy_height: int  # Catch height of the blank-inputs experiment
    growing: GrowingBlackout  # its sensor-failure schedule
    eval_episodes: int  # episodes per height (and per strategy) of the final scores

    def __post_init__(self):
        if len(self.heights) != self.run.num_envs or min(self.heights) < 2:
            raise ValueError(f"TransformerRun.heights={self.heights}: give one height >= 2 per "
                             f"env (run.num_envs={self.run.num_envs})")
        if self.long_memory < 2:
            raise ValueError(f"TransformerRun.long_memory must be >= 2, got {self.long_memory}")
        if min(self.warm_steps, self.strategy_steps) < 1:
            raise ValueError(f"TransformerRun: warm_steps={self.warm_steps} and strategy_steps="
                             f"{self.strategy_steps} must be >= 1")


@dataclasses.dataclass(frozen=True)
class PacmanRun:
    """Notebook 05's budgets (the shipped agent is trained by the CLI, not by the notebook).

    Introduced in: notebooks/05_pacman.ipynb
    """

    eval_episodes: int  # episodes of the shipped agent's evaluation in the notebook (100)
    play_steps: int  # agent steps of the episode shown as an animation
    ablation_steps: int  # env steps per ablation run (prefill included)
    ablation_prefill: int  # random env steps before each ablation run trains
    ablation_eval_every: int  # env steps between evaluations (with_eval replays them)
    ablation_episodes: int  # episodes each ablation run is scored on after training


@dataclasses.dataclass(frozen=True)
class ExploreRun:
    """Notebook 07: deployments of reward-free exploration in ``FourRooms-v0``, then zero-shot.

    Introduced in: notebooks/07_explore.ipynb
    """

    agent: AgentConfig  # the world model's sizes (its own actor-critic is unused)
    explore: ExploreConfig  # the ensemble and the population (CASCADE's N and alpha)
    deployments: int  # D
    steps: int  # reward-free env steps per deployment, all explorers together
    updates: int  # offline updates (world model, ensemble, explorers) after each deployment
    task_updates: int  # updates of each task's reward head and actor-critic, zero-shot
    batch_size: int  # B, every update
    seq_len: int  # T, every update
    eval_episodes: int  # real episodes scoring each task's zero-shot actor
    heldout_length: int  # steps of each held-out trajectory (one from every free cell)


@dataclasses.dataclass(frozen=True)
class Preset:
    """Sizes and budgets shared by the notebooks.

    Introduced in: notebooks/00_start_here.ipynb
    """

    name: str
    image_size: int  # side of the square observations of the tiny envs (a power of two)
    atari_size: int  # side of the ALE / VizDoom observations; 64 in DreamerV3 and World Models
    baseline_episodes: int  # episodes per random baseline (notebook 00); the papers use 100
    atari_baseline_episodes: int  # the same for the slow envs (ALE, VizDoom)
    worldmodels: WorldModelsRun  # notebook 01
    planning: PlanningRun  # notebook 02
    dreamer: dict  # env id (or "family/*") -> DreamerRun: notebook 03 and the CLI
    transformer: TransformerRun  # notebook 04
    pacman: PacmanRun  # notebook 05
    explore: ExploreRun  # notebook 07

    def dreamer_for(self, env_id: str) -> tuple[AgentConfig, RunConfig]:
        """The agent and run configs for ``env_id``: its own entry, else its family's, else the
        default ``"*"`` (any gymnasium env)."""
        family = env_id.split("/")[0] + "/*"
        entry = self.dreamer.get(env_id) or self.dreamer.get(family) or self.dreamer.get("*")
        if entry is None:
            raise ValueError(f"preset {self.name!r} has no Dreamer settings for {env_id!r}; "
                             f"it has: {', '.join(self.dreamer)}")
        return entry.agent, dataclasses.replace(entry.run, env_id=env_id)


def calibration(agent: AgentConfig) -> AgentConfig:
    """``agent`` with the hyperparameters of the first Catch calibration, which the shipped
    MsPacman agents (``data/mspacman_*``) and notebook 05's ablations were trained with: world-
    model lr 1e-3, [DV3]'s centred pixels, decoder and heads, entropy 3e-4. Their checkpoints
    carry this config, so the Atari entries keep it and the shipped agents load as they are.

    Introduced in: notebooks/05_pacman.ipynb
    """
    wm = dataclasses.replace(agent.world_model, lr=1e-3, pixel_offset=0.5,
                             decoder_zero_init=False, prior_heads=0.0)
    ac = dataclasses.replace(agent.actor_critic, entropy=3e-4)
    return dataclasses.replace(agent, world_model=wm, actor_critic=ac)


def tiny() -> Preset:
    """The test preset: every notebook in seconds, same code paths.

    Introduced in: notebooks/00_start_here.ipynb
    """
    planning = PlanningRun(
        env_height=6, prefill_steps=300, updates=4, batch_size=4, seq_len=8, eval_episodes=2,
        world_model=WorldModelConfig(cnn_depth=4, mlp_units=16, mlp_layers=1, num_bins=31),
        rssm=RSSMConfig(deter_size=16, stoch_vars=2, stoch_classes=4, hidden=16),
        planner=PlannerConfig(horizon=3, candidates=8, elites=2, iterations=1))
    # 2 transformer layers and a window shorter than seq_len: stacking, the window and episode
    # resets inside a segment are all exercised
    agent = AgentConfig(planning.world_model, planning.rssm,
                        ActorCriticConfig(imag_horizon=4, units=16, layers=1, num_bins=31),
                        TransformerConfig(layers=2, heads=2, head_size=8, inner=32,
                                          memory_length=4, position_buckets=8,
                                          position_max_distance=16, stoch_vars=2,
                                          stoch_classes=4, hidden=16))
    run = RunConfig(size=16, num_envs=2, steps=120, prefill=40, train_ratio=16, batch_size=4,
                    seq_len=8, eval_every=60, eval_episodes=2, final_eval_episodes=4,
                    checkpoint_every=120)
    atari = dataclasses.replace(run, size=64, steps=40, prefill=20, eval_every=40,
                                eval_episodes=1, replay_capacity=1000)
    dreamer = {"*": DreamerRun(agent, dataclasses.replace(run, size=None, steps=60, prefill=20)),
               "minidreamer/*": DreamerRun(agent, run),
               "ALE/*": DreamerRun(calibration(agent), atari)}
    worldmodels = WorldModelsRun(
        VAEConfig(z_size=8, depth=4, batch_size=16),
        MDNRNNConfig(hidden=16, batch_size=4, seq_len=16),
        ControllerConfig(popsize=4, dreams=2, generations=2, final_dreams=4),
        episodes=3, vae_epochs=0.1, rnn_steps=4, eval_episodes=2, max_steps=60, rounds=1,
        round_episodes=2)
    transformer = TransformerRun(agent, run, heights=(3, 5), long_memory=4, warm_steps=60,
                                 strategy_steps=120, strategy_height=6,
                                 growing=GrowingBlackout(0.3, warmup_steps=10, steps_per_frame=10,
                                                         max_length=3), eval_episodes=4)
    pacman = PacmanRun(eval_episodes=2, play_steps=12, ablation_steps=40, ablation_prefill=20,
                       ablation_eval_every=20, ablation_episodes=1)
    explore = ExploreRun(agent, ExploreConfig(members=2, units=16, layers=1, population=2,
                                              cascade=0.1, neighbours=2, samples=2),
                         deployments=2, steps=40, updates=2, task_updates=2, batch_size=4,
                         seq_len=8, eval_episodes=1, heldout_length=3)
    return Preset("tiny", image_size=16, atari_size=64, baseline_episodes=5,
                  atari_baseline_episodes=1, worldmodels=worldmodels, planning=planning,
                  dreamer=dreamer, transformer=transformer, pacman=pacman, explore=explore)


def small() -> Preset:
    """The default preset, ~30 min a notebook on a 2-core CPU: the default agent (the configs'
    defaults) at a quarter of [DV3]'s size S, one update per 8 env steps; Atari: ``calibration``.

    Introduced in: notebooks/00_start_here.ipynb
    """
    wm = WorldModelConfig(cnn_depth=8, mlp_units=128)  # depth 8: as fast per update as 16
    rssm = RSSMConfig(deter_size=128, stoch_vars=8, stoch_classes=8, hidden=128)
    agent = AgentConfig(wm, rssm, ActorCriticConfig(units=128), TransformerConfig(
        layers=2, heads=4, head_size=32, inner=512, memory_length=16, stoch_vars=8,
        stoch_classes=8, hidden=128))  # [DwT]'s layout at half the depth and width, E = D
    planner = PlannerConfig(horizon=12, candidates=128, elites=16, iterations=3)
    planning = PlanningRun(16, 4000, 2500, 16, 16, 100, dataclasses.replace(wm, cnn_depth=16),
                           rssm, planner)  # height, prefill, updates, B, T, episodes
    catch = RunConfig(size=32, num_envs=4, steps=6000, prefill=1000, train_ratio=32,
                      batch_size=16, seq_len=16, replay_capacity=50_000, eval_every=500,
                      eval_episodes=20, checkpoint_every=2000)
    more = dict(replay_capacity=100_000, checkpoint_every=5000)
    dreamer = {"*": DreamerRun(agent, dataclasses.replace(  # frames at the env's nearest side
        catch, size=None, steps=20_000, eval_every=2000, eval_episodes=5, **more)),
        "minidreamer/*": DreamerRun(agent, catch), "minidreamer/Road-v0": DreamerRun(
            agent, dataclasses.replace(catch, steps=12_000, eval_every=2000, eval_episodes=10,
                                       checkpoint_every=4000)),
        "ALE/*": DreamerRun(calibration(agent), dataclasses.replace(
            catch, size=64, steps=100_000, prefill=5000, eval_every=10_000, eval_episodes=3,
            replay_capacity=100_000, checkpoint_every=10_000))}
    # World Models: 4% of [WM]'s rollouts, V at half width for 2 epochs, M at half the units,
    # CMA-ES at half the population for 10 generations, then one round of [WM Sec. 5]'s procedure
    worldmodels = WorldModelsRun(
        VAEConfig(z_size=32, depth=16, lr=1e-3), MDNRNNConfig(256, batch_size=16, seq_len=500),
        ControllerConfig(popsize=32, dreams=16, generations=10, temperature=1.15),
        episodes=400, vae_epochs=2.0, rnn_steps=600, rounds=1, round_episodes=400)
    memory = dataclasses.replace(catch, steps=10_000, prefill=500, eval_every=1000,
                                 eval_episodes=10)
    transformer = TransformerRun(agent, memory, (3, 5, 7, 9), 16, 5000, 6000, 10, GrowingBlackout(
        0.1, warmup_steps=500, steps_per_frame=100, max_length=8), eval_episodes=100)
    pacman = PacmanRun(eval_episodes=100, play_steps=160, ablation_steps=7000,
                       ablation_prefill=2000, ablation_eval_every=2000, ablation_episodes=10)
    return Preset("small", 32, 64, 1000, 100, worldmodels, planning, dreamer, transformer, pacman,
                  small_explore(agent))


def small_explore(agent: AgentConfig) -> ExploreRun:
    """Notebook 07 under ``small``: 3 deployments of 1000 steps, 4 explorers of ``agent``'s size.

    Introduced in: notebooks/07_explore.ipynb
    """
    # [CASCADE]'s population of 10 and alpha 0.1 (its README's example) at a population of 4
    return ExploreRun(agent, ExploreConfig(members=5, units=128, layers=2, population=4,
                                           cascade=0.1), deployments=3, steps=1000, updates=300,
                      task_updates=300, batch_size=16, seq_len=16, eval_episodes=10,
                      heldout_length=8)


def paper() -> Preset:
    """The sizes of the papers, for a GPU: the default agent at [DV3]'s size S.

    NOTE(vs paper): the learning rates and entropy bonus are the default agent's, measured at
    ``small``'s sizes; [DV3] uses 1e-4 (world model) and 3e-5 (actor, critic) at every size.

    Introduced in: notebooks/00_start_here.ipynb
    """
    # [PlaNet] CEM: horizon 12, 1000 candidates, 100 elites, 10 iterations.
    planning = PlanningRun(
        env_height=16, prefill_steps=20_000, updates=20_000, batch_size=16, seq_len=64,
        eval_episodes=100, world_model=WorldModelConfig(), rssm=RSSMConfig(),
        planner=PlannerConfig(horizon=12, candidates=1000, elites=100, iterations=10))
    # [DV3] size S with its Atari 100k settings (the v1 code's configs.yaml, "atari100k"): one
    # env, train ratio 1024, batch 16x64, 400k frames.
    run = RunConfig(size=64, num_envs=1, steps=100_000, prefill=1024, train_ratio=1024,
                    batch_size=16, seq_len=64, replay_capacity=1_000_000, eval_every=10_000,
                    eval_episodes=10, checkpoint_every=10_000)
    dreamer = {"*": DreamerRun(AgentConfig(), dataclasses.replace(run, size=None)),
               "minidreamer/*": DreamerRun(AgentConfig(), run),
               "ALE/*": DreamerRun(AgentConfig(), run)}
    # [WM] Doom: 10,000 rollouts, z = 64, LSTM 512 with 5 Gaussians, CMA-ES 64 x 16 at tau 1.25;
    # [WM code] M: 24,380 updates of 100 x 500 steps covering whole episodes.
    worldmodels = WorldModelsRun(VAEConfig(), MDNRNNConfig(chunked=True),
                                 ControllerConfig(generations=300), rnn_steps=24_380)
    # [DwT]: 3 layers, 4 heads of 64, inner 1024 (TransformerConfig's defaults), M = 1 and 40
    transformer = TransformerRun(
        AgentConfig(), dataclasses.replace(run, num_envs=4), heights=(5, 10, 20, 40),
        long_memory=40, warm_steps=50_000, strategy_steps=100_000, strategy_height=20,
        growing=GrowingBlackout(0.05, warmup_steps=10_000, steps_per_frame=1000, max_length=25),
        eval_episodes=100)
    # [Pacman]'s ablations at the Atari 100k budget, each scored over 100 episodes.
    pacman = PacmanRun(eval_episodes=100, play_steps=400, ablation_steps=100_000,
                       ablation_prefill=5000, ablation_eval_every=10_000, ablation_episodes=100)
    # [CASCADE]: 10 explorers, alpha 0.1; [P2E code]: 10 members of 4 x 400
    explore = ExploreRun(AgentConfig(), ExploreConfig(population=10, cascade=0.1),
                         deployments=5, steps=10_000, updates=5000, task_updates=5000,
                         batch_size=16, seq_len=64, eval_episodes=100, heldout_length=16)
    return Preset("paper", image_size=64, atari_size=64, baseline_episodes=1000,
                  atari_baseline_episodes=100, worldmodels=worldmodels, planning=planning,
                  dreamer=dreamer, transformer=transformer, pacman=pacman, explore=explore)


def long() -> Preset:
    """``small`` everywhere but notebook 01: World Models at a few hours' budget on 2 CPU cores.

    This is what the V and M shipped in ``data/worldmodels_long/`` were trained with; a learner's
    notebook loads them instead of waiting. The paper's sizes where they are affordable
    (z = 64, V at full width, LSTM 512, CMA-ES 64 x 16), 1/5 of its data and less training:
    NOTE(vs paper): 2000 rollouts, not 10,000 (3 M frames of 64x64x3 do not fit in a laptop's
    memory); V 1.5 epochs at lr 1e-3 ([WM code]: 10 at 1e-4); M 4000 updates of 32 x 500
    ([WM code]: 24,380 of 100 x 500); 100 generations ([WM code] README: 200 are enough).
    M trains every step of each episode, in 500-step chunks whose LSTM state is carried over the
    steps before them, as [WM code]'s M does (``MDNRNNConfig.chunked``).

    Introduced in: notebooks/01_world_models.ipynb
    """
    worldmodels = WorldModelsRun(
        VAEConfig(z_size=64, lr=1e-3),
        MDNRNNConfig(hidden=512, batch_size=32, seq_len=500, chunked=True),
        ControllerConfig(popsize=64, dreams=16, generations=100, temperature=1.15),
        episodes=2000, vae_epochs=1.5, rnn_steps=4000)
    return dataclasses.replace(small(), name="long", worldmodels=worldmodels)


PRESETS = {"tiny": tiny, "small": small, "long": long, "paper": paper}


def load_preset(name: str | None = None) -> Preset:
    """The preset called ``name``, or the one ``MINIDREAMER_PRESET`` names (default ``small``).

    Introduced in: notebooks/00_start_here.ipynb
    """
    where = ""
    if name is None:
        name = os.environ.get(ENV_VAR, "").strip() or DEFAULT
        where = f" (read from ${ENV_VAR})"
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}{where}; valid presets are: {', '.join(PRESETS)}")
    return PRESETS[name]()


def describe(preset: Preset) -> str:
    """The one line every notebook prints first: ``preset: small · device: cpu · precision: ...``.

    Introduced in: notebooks/00_start_here.ipynb
    """
    agent, run = preset.dreamer_for("minidreamer/Catch-v0")  # auto's choice for its agent
    return (f"preset: {preset.name} · "
            f"{machine.describe(run.batch_size * run.seq_len, agent.actor_critic.units)}")
