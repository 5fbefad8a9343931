"""The Dreamer agent: a world model and an actor-critic that act together in real envs.

``Dreamer`` holds the three learners and the state it needs to act in a vector of envs: one
posterior state and one previous action per env, reset where an episode starts (as in training).
``train_step`` does one world-model update and one actor-critic update from the same replayed
batch; the actor-critic starts its dreams from the world model's (detached) posteriors, so no
gradient flows between the two.

References:
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1.
    [DwT] Zeng et al., "Dreaming with Transformers", AAAI 2022 workshop.

Introduced in: notebooks/03_dreamer.ipynb
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import torch
from gymnasium import spaces

from minidreamer import distributed, machine
from minidreamer.checkpoint import config_diff, config_dict, read_file, save_atomic
from minidreamer.dreamer.actor_critic import ActorCritic, ActorCriticConfig
from minidreamer.dreamer.rssm import RSSMConfig
from minidreamer.dreamer.world_model import batch_to_torch
from minidreamer.dreamer.world_model import WorldModel, WorldModelConfig, world_model_loss
from minidreamer.envs.spaces import action_size
from minidreamer.transformer.core import TransformerConfig


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """Everything that defines a Dreamer agent's networks (saved in every checkpoint).

    Introduced in: notebooks/03_dreamer.ipynb
    """

    world_model: WorldModelConfig = WorldModelConfig()
    rssm: RSSMConfig = RSSMConfig()
    actor_critic: ActorCriticConfig = ActorCriticConfig()
    transformer: TransformerConfig = TransformerConfig()  # used if world_model.dynamics says so


def check_spaces(observation_space: spaces.Space, action_space: spaces.Space):
    """Refuse, with a message, spaces the agent cannot handle.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) not in (1, 3):
        raise ValueError(f"Dreamer takes Box observations of shape (C, H, W) or (n,), got "
                         f"{observation_space}; wrap Dict or Tuple observations first")
    action_size(action_space)  # raises for anything but Discrete or a 1-d Box


def world_model_groups(model: WorldModel) -> list[dict]:
    """The world model's Adam parameter groups: one, or two when the dynamics core warms its
    learning rate up (``TransformerConfig.warmup``): the core's parameters, then the rest.

    Introduced in: notebooks/04_transformer.ipynb
    """
    if not getattr(model.dynamics.config, "warmup", 0):
        return [{"params": list(model.parameters())}]
    core = {id(p) for p in model.dynamics.parameters()}
    rest = [p for p in model.parameters() if id(p) not in core]
    return [{"params": list(model.dynamics.parameters())}, {"params": rest}]


class Dreamer(torch.nn.Module):
    """World model + actor-critic, acting in ``num_envs`` envs at once.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    def __init__(self, config: AgentConfig, observation_space: spaces.Space,
                 action_space: spaces.Space, precision: str | None = None,
                 compile: bool | None = None, device: torch.device | str | None = None,
                 batch_rows: int = 256):
        super().__init__()
        check_spaces(observation_space, action_space)
        self.config, self.action_space = config, action_space
        self.discrete = isinstance(action_space, spaces.Discrete)
        A = action_size(action_space)
        self.world_model = WorldModel(config.world_model, observation_space.shape, A, config.rssm,
                                      transformer=config.transformer)
        feature_size = self.world_model.dynamics.config.feature_size
        self.actor_critic = ActorCritic(config.actor_critic, feature_size, A, self.discrete)
        self.wm_opt = torch.optim.Adam(world_model_groups(self.world_model), config.world_model.lr,
                                       eps=1e-8, fused=True)  # fused: see ActorCritic
        self.state, self.prev_action = None, None
        # compile: the actor-critic's losses through torch.compile (None: $MINIDREAMER_COMPILE,
        # else off), for discrete actions (ActorCritic.use_compiled); not part of the config
        # either. See machine.py.
        if machine.compile_enabled(compile) and self.discrete:
            self.actor_critic.use_compiled()
        self.to(machine.device() if device is None else device)
        # precision: "float32" | "bfloat16" | "auto"; None: $MINIDREAMER_PRECISION, else auto.
        # Decided once, here: auto measures a block of the actor-critic's width on batch_rows =
        # B * T rows (the dream starts from each replayed step), see machine.py. Not part of the
        # config: a checkpoint trained under one precision loads under the other.
        self.dtype = machine.precision(precision, self.device, batch_rows,
                                       config.actor_critic.units)

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    @torch.no_grad()
    def act(self, obs: np.ndarray, is_first: np.ndarray, greedy: bool = False,
            observed: np.ndarray | None = None) -> np.ndarray:
        """Actions for a batch of observations, in the env's format (ints or float vectors).

        The state (for the transformer core, with its key/value cache) is kept from one call to
        the next and reset per env where ``is_first``. ``observed``: the ``envs.Blackout`` flags.

        Shapes: obs ``(n, *obs_shape)``, is_first ``(n,)`` bool -> actions ``(n,)`` or ``(n, A)``.
        """
        wm, n = self.world_model, len(obs)
        x = wm.preprocess(torch.as_tensor(obs, device=self.device)[:, None])  # (n, 1, *obs)
        embed = wm.encoder(x)[:, 0]  # (n, E)
        if self.state is None or len(self.state.deter) != n:
            self.state = wm.dynamics.initial(n)
            self.prev_action = torch.zeros(n, wm.action_size, device=self.device)
        first = torch.as_tensor(is_first, device=self.device)
        if observed is not None:
            observed = torch.as_tensor(observed, device=self.device)
        self.state, _ = wm.dynamics.obs_step(self.state, self.prev_action, embed, first, observed)
        action = self.actor_critic.policy(self.state, greedy=greedy)  # (n, A)
        self.prev_action = action
        if self.discrete:
            return action.argmax(-1).cpu().numpy()
        return action.cpu().numpy().astype(np.float32)

    def reset_state(self):
        """Forget the acting state (the next ``act`` starts from the initial state)."""
        self.state, self.prev_action = None, None

    def warm_up_core(self):
        """Set the core's learning rate for the coming update: it rises linearly over its first
        ``TransformerConfig.warmup`` updates (counted by Adam's own step, so it resumes)."""
        c = self.world_model.dynamics.config
        if not getattr(c, "warmup", 0):
            return
        group = self.wm_opt.param_groups[0]
        state = self.wm_opt.state.get(group["params"][0], {})
        done = int(state["step"]) if "step" in state else 0
        group["lr"] = self.config.world_model.lr * min(1.0, (done + 1) / c.warmup)

    def world_model_step(self, batch: dict[str, np.ndarray]):
        """One world-model update; its loss terms, the posteriors ``(B, T, ...)`` and the
        actor-critic's start states and continue flags (the posteriors flattened, detached).

        Raises FloatingPointError naming the term if a loss is not finite.
        """
        wm = self.world_model
        data = batch_to_torch(batch, self.device)
        with machine.autocast(self.dtype, self.device):  # forward; backward follows its dtypes
            loss, terms, post = world_model_loss(wm, **data)
        bad = [k for k, v in terms.items() if not torch.isfinite(v)]
        if bad:
            raise FloatingPointError(f"world-model loss is not finite: {bad}")
        self.wm_opt.zero_grad(set_to_none=True)
        loss.backward()
        distributed.average_gradients(wm.parameters())  # several ranks: their mean gradient
        torch.nn.utils.clip_grad_norm_(wm.parameters(), wm.config.grad_clip)
        self.warm_up_core()
        self.wm_opt.step()
        post = post.map(lambda x: x.detach())
        start = post.map(lambda x: x.flatten(0, 1))  # (B, T, ...) -> (B*T, ...)
        start_cont = 1.0 - data["is_terminal"].flatten().float()
        return terms, post, start, start_cont

    def train_step(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        """One world-model update, then one actor-critic update from its posteriors.

        Raises FloatingPointError naming the term if a loss is not finite.
        """
        terms, post, start, start_cont = self.world_model_step(batch)
        ac = self.actor_critic.update(self.world_model, start, start_cont, self.dtype)
        metrics = {**terms, **ac}
        bad = [k for k, v in ac.items() if not torch.isfinite(v)]
        if bad:
            raise FloatingPointError(f"actor-critic loss is not finite: {bad}")
        return {k: float(v.detach()) for k, v in metrics.items()}


# ----------------------------------------------------------------------------------------------
# Checkpoints: plain state dicts and the config as a dict, written atomically.


def config_from_dict(data: dict) -> AgentConfig:
    """Rebuild an ``AgentConfig`` from ``config_dict``'s output.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    return AgentConfig(WorldModelConfig(**data["world_model"]), RSSMConfig(**data["rssm"]),
                       ActorCriticConfig(**data["actor_critic"]),
                       TransformerConfig(**data.get("transformer", {})))


def save_checkpoint(agent: Dreamer, path: str, **extra) -> None:
    """Write the agent (networks, optimisers, normaliser) and its config; temp file, then rename.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    ac = agent.actor_critic
    data = {"config": config_dict(agent.config), "world_model": agent.world_model.state_dict(),
            "actor_critic": ac.state_dict(), "wm_opt": agent.wm_opt.state_dict(),
            "actor_opt": ac.actor_opt.state_dict(), "critic_opt": ac.critic_opt.state_dict(),
            "action_space": repr(agent.action_space),
            "obs_shape": list(agent.world_model.obs_shape), **extra}
    save_atomic(data, path)


# Fields a checkpoint may lack because it was written before they existed: the value that
# reproduces how such a checkpoint was made (a missing field not named here takes its default).
BEFORE_FIELD = {"world_model": {"pixel_offset": 0.5, "decoder_zero_init": False,
                                "vector_scale": False, "prior_heads": 0.0},
                "transformer": {"gated": True, "warmup": 0}}
# Fields the library no longer has, with the one value each still means what the code does; a
# checkpoint made with another value is refused by name (docs/studies/removed_options.md).
REMOVED_FIELD = {"world_model": {"terminal_weight": 1.0},
                 "actor_critic": {"replay_value": 0.0, "unimix": 0.01, "slow_critic_decay": 0.98,
                                  "min_std": 0.1, "max_std": 1.0},
                 "transformer": {"gate_bias": 2.0, "lr": None, "unimix": 0.01}}


def saved_config(data: dict) -> tuple[dict, list[str]]:
    """A checkpoint's config dict completed with ``BEFORE_FIELD`` and the defaults, less the
    removed fields; and the removed fields it set to a value the code no longer has.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    defaults, config, removed = config_dict(AgentConfig()), {}, []
    for part, fields in defaults.items():
        saved = dict(data.get(part, {}))
        for name, value in REMOVED_FIELD.get(part, {}).items():
            if name in saved and saved.pop(name) != value:
                removed.append(f"{part}.{name}")
        config[part] = {**fields, **BEFORE_FIELD.get(part, {}), **saved}
    return config, removed


PARTS = ("world_model", "actor_critic")


def load_checkpoint(agent: Dreamer, path: str, may_differ: tuple[str, ...] = (),
                    parts: tuple[str, ...] = PARTS, optimisers: bool = True) -> dict:
    """Load a checkpoint into ``agent`` (``weights_only=True``); returns its extra entries.

    Refuses a checkpoint of another config or action space, naming the differing fields, except
    the unused core's (``transformer.*`` for the GRU, ``rssm.*`` for the transformer) and those
    in ``may_differ`` (e.g. ``"transformer.memory_length"``: [DwT]'s warm start of a
    memory-40 model from a memory-1 one; the weights have the same shapes). ``parts``: which
    networks (with their optimisers) to load; ``("world_model",)`` keeps ``agent``'s fresh
    actor and critic (a warm start of the world model alone). ``optimisers=False`` loads the
    weights of those parts and keeps ``agent``'s fresh optimisers (so a transformer core's
    warm-up, counted by Adam's step, runs again).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if not parts or set(parts) - set(PARTS):
        raise ValueError(f"parts={parts!r}: name one or both of {PARTS}")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no checkpoint at {path!r}")
    data = read_file(path, agent.device)
    saved, removed = saved_config(data["config"])
    if removed:
        raise ValueError(f"checkpoint {path!r} was made with options this version of "
                         f"minidreamer no longer has: {', '.join(removed)} (see "
                         f"docs/studies/removed_options.md for the version that has them)")
    # the settings of the core a model does not use (the RSSM's beside a transformer, the
    # transformer's beside the GRU), and vector_scale beside frames, build nothing: they may differ
    unused = ("transformer." if agent.config.world_model.dynamics == "gru" else "rssm.",
              *(("world_model.vector_scale",) if agent.world_model.image else ()))
    diffs = [d for d in config_diff(saved, config_dict(agent.config))
             if d.split(":")[0] not in may_differ and not d.startswith(unused)]
    if repr(agent.action_space) != data["action_space"]:
        diffs.append(f"action_space: {data['action_space']} -> {agent.action_space!r}")
    shape = list(agent.world_model.obs_shape)  # older checkpoints do not store it
    if data.get("obs_shape", shape) != shape:
        diffs.append(f"observation shape: {tuple(data['obs_shape'])} -> {tuple(shape)}")
    if diffs:
        raise ValueError(f"checkpoint {path!r} was made with another config or another env's "
                         f"spaces (saved -> this agent); differing fields:\n  "
                         + "\n  ".join(diffs))
    ac = agent.actor_critic
    if "world_model" in parts:
        agent.world_model.load_state_dict(data["world_model"])
        if optimisers:
            agent.wm_opt.load_state_dict(data["wm_opt"])
    if "actor_critic" in parts:
        ac.load_state_dict(data["actor_critic"])
        if optimisers:
            ac.actor_opt.load_state_dict(data["actor_opt"])
            ac.critic_opt.load_state_dict(data["critic_opt"])
    agent.reset_state()
    known = {"config", "world_model", "actor_critic", "wm_opt", "actor_opt", "critic_opt",
             "action_space", "obs_shape"}
    return {k: v for k, v in data.items() if k not in known}
