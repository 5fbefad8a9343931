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
from minidreamer.actor_critic import ActorCriticConfig
from minidreamer.agent import AgentConfig
from minidreamer.controller import ControllerConfig
from minidreamer.envs import GrowingBlackout
from minidreamer.machine import device  # noqa: F401  (presets.device(), as before)
from minidreamer.experiments import TransformerRun
from minidreamer.mdnrnn import MDNRNNConfig
from minidreamer.pacman import PacmanRun
from minidreamer.planner import PlannerConfig
from minidreamer.rssm import RSSMConfig
from minidreamer.run import RunConfig
from minidreamer.transformer import TransformerConfig
from minidreamer.vae import VAEConfig
from minidreamer.world_model import WorldModelConfig
from minidreamer.worldmodels import WorldModelsRun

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

    def dreamer_for(self, env_id: str) -> tuple[AgentConfig, RunConfig]:
        """The agent and run configs for ``env_id``: its own entry, else its family's, else the
        default ``"*"`` (any gymnasium env)."""
        family = env_id.split("/")[0] + "/*"
        entry = self.dreamer.get(env_id) or self.dreamer.get(family) or self.dreamer.get("*")
        if entry is None:
            raise ValueError(f"preset {self.name!r} has no Dreamer settings for {env_id!r}; "
                             f"it has: {', '.join(self.dreamer)}")
        return entry.agent, dataclasses.replace(entry.run, env_id=env_id)


def tiny() -> Preset:
    """The test preset: every notebook in seconds, same code paths.

    Introduced in: notebooks/00_start_here.ipynb
    """
    planning = PlanningRun(
        env_height=6, prefill_steps=300, updates=4, batch_size=4, seq_len=8, eval_episodes=2,
        world_model=WorldModelConfig(cnn_depth=4, mlp_units=16, mlp_layers=1, num_bins=31),
        rssm=RSSMConfig(deter_size=16, stoch_vars=2, stoch_classes=4, hidden=16),
        planner=PlannerConfig(horizon=3, candidates=8, elites=2, iterations=1))
    # The transformer core (notebook 04) has 2 layers and a window shorter than seq_len, so
    # stacking, the window and episode resets inside a segment are all exercised.
    agent = AgentConfig(WorldModelConfig(cnn_depth=4, mlp_units=16, mlp_layers=1, num_bins=31),
                        RSSMConfig(deter_size=16, stoch_vars=2, stoch_classes=4, hidden=16),
                        ActorCriticConfig(imag_horizon=4, units=16, layers=1, num_bins=31),
                        TransformerConfig(layers=2, heads=2, head_size=8, inner=32,
                                          memory_length=4, position_buckets=8,
                                          position_max_distance=16, stoch_vars=2,
                                          stoch_classes=4, hidden=16))
    run = RunConfig(size=16, num_envs=2, steps=120, prefill=40, train_ratio=16, batch_size=4,
                    seq_len=8, eval_every=60, eval_episodes=2, final_eval_episodes=4,
                    checkpoint_every=120)
    # The tiny games' agent sees its pixels as small's Catch agent does (black at 0, flat decoder)
    catch_agent = dataclasses.replace(agent, world_model=dataclasses.replace(
        agent.world_model, pixel_offset=0.0, decoder_zero_init=True, vector_scale=True,
        prior_heads=1.0))
    default = dataclasses.replace(run, size=None, steps=60, prefill=20, eval_every=60)
    dreamer = {"*": DreamerRun(catch_agent, default),
               "minidreamer/*": DreamerRun(catch_agent, run), "ALE/*": DreamerRun(
        agent, dataclasses.replace(run, size=64, steps=40, prefill=20, eval_every=40,
                                   eval_episodes=1, replay_capacity=1000))}
    worldmodels = WorldModelsRun(
        VAEConfig(z_size=8, depth=4, batch_size=16), MDNRNNConfig(hidden=16, batch_size=4,
                                                                  seq_len=16),
        ControllerConfig(popsize=4, dreams=2, generations=2, final_dreams=4),
        episodes=3, vae_epochs=0.1, rnn_steps=4, eval_episodes=2, max_steps=60, rounds=1,
        round_episodes=2)
    transformer = TransformerRun(agent, run, heights=(3, 5), long_memory=4, warm_steps=60,
                                 strategy_steps=120, strategy_height=6,
                                 growing=GrowingBlackout(0.3, warmup_steps=10, steps_per_frame=10,
                                                         max_length=3), eval_episodes=4)
    pacman = PacmanRun(eval_episodes=2, play_steps=12, ablation_steps=40, ablation_prefill=20,
                       ablation_eval_every=20, ablation_episodes=1)
    return Preset("tiny", image_size=16, atari_size=64, baseline_episodes=5,
                  atari_baseline_episodes=1, worldmodels=worldmodels, planning=planning,
                  dreamer=dreamer, transformer=transformer, pacman=pacman)


def small() -> Preset:
    """The default preset: about 30 minutes per notebook on a 2-core laptop CPU.

    Introduced in: notebooks/00_start_here.ipynb
    """
    # Sizes from the calibration in DESIGN.md (deter 128, 8x8 latents, batch 16x16, lr 1e-3).
    planning = PlanningRun(
        env_height=16, prefill_steps=4000, updates=2500, batch_size=16, seq_len=16,
        eval_episodes=100,
        world_model=WorldModelConfig(cnn_depth=16, mlp_units=128, lr=1e-3),
        rssm=RSSMConfig(deter_size=128, stoch_vars=8, stoch_classes=8, hidden=128),
        planner=PlannerConfig(horizon=12, candidates=128, elites=16, iterations=3))
    # The calibration's Catch agent: 4 envs, 1000 random steps, one update per 8 env steps
    # (train_ratio 32 with 16x16 batches), learning rates 1e-3 / 3e-4.
    # CNN depth 8, not 16: in a probe on Catch the image loss fell as fast per update at 8 as at
    # 16, and an update took 0.14 s instead of 0.18 s.
    # The transformer core: [DwT]'s layout at half the depth and width (E = 128 like the GRU's
    # D), the window as long as the replayed segments; no dropout, since the world model is
    # never switched to eval mode and dropout would also shake the agent's acting and dreams.
    agent = AgentConfig(WorldModelConfig(cnn_depth=8, mlp_units=128, lr=1e-3),
                        RSSMConfig(deter_size=128, stoch_vars=8, stoch_classes=8, hidden=128),
                        ActorCriticConfig(units=128, actor_lr=3e-4, critic_lr=3e-4),
                        TransformerConfig(layers=2, heads=4, head_size=32, inner=512, dropout=0.0,
                                          memory_length=16, stoch_vars=8, stoch_classes=8,
                                          hidden=128))
    catch = RunConfig(size=32, num_envs=4, steps=12_000, prefill=1000, train_ratio=32,
                      batch_size=16, seq_len=16, replay_capacity=50_000, eval_every=1000,
                      eval_episodes=20, checkpoint_every=2000)
    road = dataclasses.replace(catch, env_id="minidreamer/Road-v0", steps=12_000,
                               eval_every=2000, eval_episodes=10, checkpoint_every=4000)
    atari = dataclasses.replace(catch, size=64, steps=100_000, prefill=5000, eval_every=10_000,
                                eval_episodes=3, checkpoint_every=10_000, replay_capacity=100_000)
    # The default agent (#20), one set of hyperparameters for every env but Atari's: notebook
    # 03's Catch agent, which departs from the calibration three times, each probed on Catch (2
    # cores, one seed unless said): world-model lr 3e-3, not 1e-3 (on random play the image loss
    # fell below 2.5, the decoder drawing the ball, after 625 and 700 updates over two seeds, vs
    # more than 800 at 1e-3); entropy 3e-3 as in notebook 04 (100 sampled episodes after 8000
    # env steps: +0.84, vs +0.62 and +0.56 over two seeds at 3e-4, the actor's entropy stuck at
    # the floor for ~1500 steps; with today's agent, 3e-4 gave +1.00 / +1.00 / +0.98 on Catch, but
    # Road 93 / 500 / 211 against 458 / 500 / 500: data/default_lead_small.csv); and black pixels
    # at 0 with a decoder that starts flat (WorldModel explains why; the ball drawn after 225 /
    # 275 updates instead of 625 / 700).
    # Catch's fourth departure, horizon 10 (its episodes are 9 steps), is not general: on
    # Pendulum (seed 0, 20k env steps) the 10-step agent was at -726 after 4000 steps and -211
    # after 9000, the 15-step one at -443 and -123; so the default keeps [DV3]'s 15. A fourth
    # departure for vector observations, vector_scale (WorldModel's reconstruction_error).
    # A fifth, prior_heads = 1 (#22: the reward and continue losses also on the prior's
    # features; world_model_loss says why), measured at three seeds or more before it became
    # the default: the memory task (occluded Catch, height 9, 10,000 env steps, 100 greedy
    # episodes) GRU 1.00 / 0.98 / 0.98 (0.99 / 0.76 / 1.00 without), transformer M = 16 0.71 /
    # 0.98 / 0.95 (0.82 / 0.69 / 0.63); the suite (data/suite_small.csv against the agent before,
    # data/suite_prior_heads0_small.csv) CartPole mean 443 over five seeds (384), Pendulum -155
    # / -168 / -217 / -154 / -151 (-170 / -166 / -156 / -155 / -156: one seed worse, mean -169
    # against -161), MiniGrid, Catch, Dodge and Road no worse.
    # Its transformer core (notebook 04, `--dynamics transformer`) departs from [DwT] twice,
    # found by #22's probes on occluded Catch (benchmarks/memory.py, data/README.md): plain
    # pre-LN residual sums instead of GTrXL's gates, and the core's learning rate warmed up over
    # its first 200 updates. See notebook 04's closing section for the probe table.
    default_agent = dataclasses.replace(
        agent, world_model=dataclasses.replace(agent.world_model, lr=3e-3, pixel_offset=0.0,
                                               decoder_zero_init=True, vector_scale=True,
                                               prior_heads=1.0),
        actor_critic=dataclasses.replace(agent.actor_critic, entropy=3e-3),
        transformer=dataclasses.replace(agent.transformer, gated=False, warmup=200))
    catch_dreamer = dataclasses.replace(catch, steps=6000, eval_every=500)
    # The default agent serves every env the preset does not name (the suite of
    # data/suite_small.csv: vector, Box-action and MiniGrid envs, the tiny games). The entries
    # below set budgets only, except ALE's: the shipped MsPacman agents and notebook 05's
    # ablations were trained with the calibration's agent (centred pixels, lr 1e-3, entropy
    # 3e-4), whose checkpoints carry that config.
    # Frames at the env's nearest allowed side (size None: MiniGrid's 40 -> 32, a 64 x 64 env at
    # 64); evaluations every 2000 steps of 5 episodes (a CartPole episode is up to 500 steps).
    default = dataclasses.replace(catch, size=None, steps=20_000, eval_every=2000,
                                  eval_episodes=5, checkpoint_every=5000,
                                  replay_capacity=100_000)
    dreamer = {"*": DreamerRun(default_agent, default),
               "minidreamer/*": DreamerRun(default_agent, catch_dreamer),
               "minidreamer/Road-v0": DreamerRun(default_agent, road),
               "ALE/*": DreamerRun(agent, atari)}
    # World Models on 2 cores (notebook 01): 4% of the paper's rollouts, V at half width for 2
    # epochs (not 10), M at half the paper's units on each episode's first 500 steps, CMA-ES at
    # half the paper's population for a few dozen generations (its code: 200 or more). Then one
    # round of the paper's iterative procedure [WM Sec. 5], which the paper does not run on Take
    # Cover. On one 2-core machine (stops 15-16), real score over 100 episodes: the whole recipe at
    # seeds 0, 1, 2 went from 183, 181, 180 (each one-shot C hugs a wall) to 347, 304, 194; other
    # draws of the round on seed 0's run 409, 449, 666; a second round did not add (seed 0: 210).
    # Seeds 3, 4 (stop 17): 301 -> 254, 181 -> 182. Rounds spread over noisy copies of C
    # (round_spread, left at 0): mean 397 at 0.1, 262 at 0.2 over seeds 0-4
    # (data/worldmodels_spread_small.csv).
    worldmodels = WorldModelsRun(
        VAEConfig(z_size=32, depth=16, lr=1e-3),
        MDNRNNConfig(hidden=256, batch_size=16, seq_len=500),
        ControllerConfig(popsize=32, dreams=16, generations=20, temperature=1.15),
        episodes=400, vae_epochs=2.0, rnn_steps=600, rounds=1, round_episodes=400)
    # Notebook 04 trains the default agent (#22): the same config as notebook 03 and the CLI.
    # Its entropy bonus 3e-3 came from notebook 04 (at 3e-4 the transformer agent's actor
    # entropy fell to the unimix floor within 6000 steps; Catch of height 10, 12k steps: caught
    # 0.11 at 3e-4, 0.60 at 3e-3).
    agent04 = default_agent
    run04 = dataclasses.replace(catch, steps=10_000, prefill=500, eval_every=1000,
                                eval_episodes=10, checkpoint_every=2000)
    transformer = TransformerRun(agent04, run04, heights=(3, 5, 7, 9), long_memory=16,
                                 warm_steps=5000, strategy_steps=6000,
                                 strategy_height=10, growing=GrowingBlackout(
                                     0.1, warmup_steps=500, steps_per_frame=100, max_length=8),
                                 eval_episodes=100)
    # Notebook 05: four ablation runs of 7000 env steps (about 5 min each at ~16 env steps/s
    # once training starts); the shipped agent is trained by the CLI (data/README.md).
    pacman = PacmanRun(eval_episodes=100, play_steps=160, ablation_steps=7000,
                       ablation_prefill=2000, ablation_eval_every=2000, ablation_episodes=10)
    return Preset("small", image_size=32, atari_size=64, baseline_episodes=1000,
                  atari_baseline_episodes=100, worldmodels=worldmodels, planning=planning,
                  dreamer=dreamer, transformer=transformer, pacman=pacman)


def paper() -> Preset:
    """The reference sizes of the papers, for a GPU.

    Introduced in: notebooks/00_start_here.ipynb
    """
    # [DV3] size S: CNN depth 32, 512 units, D=512, 32x32 latents, batch 16x64, lr 1e-4;
    # [PlaNet] CEM: horizon 12, 1000 candidates, 100 elites, 10 iterations.
    planning = PlanningRun(
        env_height=16, prefill_steps=20_000, updates=20_000, batch_size=16, seq_len=64,
        eval_episodes=100, world_model=WorldModelConfig(), rssm=RSSMConfig(),
        planner=PlannerConfig(horizon=12, candidates=1000, elites=100, iterations=10))
    # [DV3] size S with its Atari 100k settings: train ratio 512, batch 16x64, 400k frames.
    run = RunConfig(size=64, num_envs=1, steps=100_000, prefill=1024, train_ratio=512,
                    batch_size=16, seq_len=64, replay_capacity=1_000_000, eval_every=10_000,
                    eval_episodes=10, checkpoint_every=10_000)
    dreamer = {"*": DreamerRun(AgentConfig(), dataclasses.replace(run, size=None)),
               "minidreamer/*": DreamerRun(AgentConfig(), dataclasses.replace(run, size=64)),
               "ALE/*": DreamerRun(AgentConfig(), run)}
    # [WM] Doom: 10,000 rollouts, z = 64, LSTM 512 with 5 Gaussians, CMA-ES 64 x 16 at tau 1.25;
    # [WM code] M: 24,380 updates of 100 x 500 steps covering whole episodes.
    worldmodels = WorldModelsRun(VAEConfig(), MDNRNNConfig(chunked=True),
                                 ControllerConfig(generations=300), rnn_steps=24_380)
    # [DwT]: 3 layers, 4 heads of 64, inner 1024 (TransformerConfig's defaults), M = 1 and 40
    transformer = TransformerRun(
        AgentConfig(), dataclasses.replace(run, num_envs=4, steps=100_000), heights=(5, 10, 20, 40),
        long_memory=40, warm_steps=50_000, strategy_steps=100_000, strategy_height=20,
        growing=GrowingBlackout(0.05, warmup_steps=10_000, steps_per_frame=1000, max_length=25),
        eval_episodes=100)
    # [Pacman]'s ablations at the Atari 100k budget, each scored over 100 episodes.
    pacman = PacmanRun(eval_episodes=100, play_steps=400, ablation_steps=100_000,
                       ablation_prefill=5000, ablation_eval_every=10_000, ablation_episodes=100)
    return Preset("paper", image_size=64, atari_size=64, baseline_episodes=1000,
                  atari_baseline_episodes=100, worldmodels=worldmodels, planning=planning,
                  dreamer=dreamer, transformer=transformer, pacman=pacman)


def long() -> Preset:
    """``small`` everywhere but notebook 01: World Models at a few hours' budget on 2 CPU cores.

    This is what the V and M shipped in ``data/worldmodels_long/`` were trained with (#21); a
    learner's notebook loads them instead of waiting. The paper's sizes where they are affordable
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
