"""minidreamer: world-model reinforcement learning, built up one notebook at a time.

``import minidreamer as md`` gives the names a user needs:

    md.make_env(env_id, size=...)      any env as the agents see it: the tiny games, Atari,
                                       VizDoom, or your own gymnasium env (notebooks 00, 06)
    md.setup_run(env_id, preset)       a fresh default agent and the preset's run for an env
    md.Dreamer, md.AgentConfig         the DreamerV3 agent and its config (notebook 03)
    md.RunConfig                       what a training run trains on and for how long
    md.train_agent(agent, run, out)    collect, update, evaluate, checkpoint; resumes from out
    md.evaluate(agent, run, episodes)  returns of whole episodes
    md.load_run(checkpoint)            an agent trained by ``python -m minidreamer train``
    md.load_preset(name), md.presets   sizes and budgets: tiny, small, long, paper
    md.show(obj)                       the source of any library piece, as the notebooks show it
    md.Replay, md.ReplayConfig         the replay buffer (notebook 00)

and each generation's main pieces:

    World Models (notebook 01)    md.VAE, md.MDNRNN, md.ControllerConfig, md.DreamEnv
    DreamerV3 (notebooks 02-03)   md.RSSM, md.WorldModel, md.world_model_loss, md.ActorCritic
    transformer core (04)         md.TransformerConfig, md.TransformerDynamics

The library is ordinary Python in one folder per generation (``worldmodels/``, ``dreamer/``,
``transformer/``) on shared parts (``blocks/``, ``envs/``, ``training/``); imports run one way,
from ``blocks`` up to ``cli`` (``docs/design.md``).

Shape glossary (batch-major everywhere, ``(B, T, ...)``):

    B  batch                         T  replay sequence length      H  imagination horizon
    A  action size                   E  embedding / model width     Z  VAE latent size
    K  mixture components            D  deterministic state size    S  stochastic variables
    V  classes per variable          N  two-hot bins                L  transformer context
    nh heads                         hs head size
    C, H, W (images only)            channels, height, width of an observation, channels first

Introduced in: notebooks/00_start_here.ipynb
"""

from minidreamer import envs, machine, presets  # noqa: F401  (envs registers the ids)
from minidreamer.dreamer.actor_critic import ActorCritic
from minidreamer.dreamer.agent import AgentConfig, Dreamer
from minidreamer.dreamer.rssm import RSSM
from minidreamer.dreamer.world_model import WorldModel, world_model_loss
from minidreamer.envs.make import make_env
from minidreamer.machine import device, precision
from minidreamer.presets import load_preset
from minidreamer.run_folder import load_run, setup_run
from minidreamer.show import show
from minidreamer.training.evaluate import evaluate
from minidreamer.training.loop import train_agent
from minidreamer.training.replay import Replay, ReplayConfig
from minidreamer.training.run_config import RunConfig
from minidreamer.transformer.core import TransformerConfig, TransformerDynamics
from minidreamer.worldmodels.controller import ControllerConfig
from minidreamer.worldmodels.dream import DreamEnv
from minidreamer.worldmodels.mdnrnn import MDNRNN
from minidreamer.worldmodels.vae import VAE

__all__ = ["make_env", "setup_run", "Dreamer", "AgentConfig", "RunConfig", "train_agent",
           "evaluate", "load_run", "load_preset", "presets", "show", "Replay", "ReplayConfig",
           "VAE", "MDNRNN", "ControllerConfig", "DreamEnv", "RSSM", "WorldModel",
           "world_model_loss", "ActorCritic", "TransformerConfig", "TransformerDynamics",
           "device", "precision", "envs", "machine"]
__version__ = "0.1.0"
