"""DreamerV3's actor-critic, learned purely inside the world model's imagination.

From each replayed posterior state the world model dreams ``H`` steps under the actor. The dream's
predicted rewards and continue flags give **lambda-returns** (``returns.py``), bootstrapped
with the critic:

    R_t = r_{t+1} + gamma c_{t+1} ((1 - lambda) v(s_{t+1}) + lambda R_{t+1}),   R_H = v(s_H)

* The **critic** v(s) is a two-hot head over symlog returns, trained towards R_t and towards the
  values of a slow (EMA) copy of itself, which keeps its targets from moving too fast.
* The **actor** pi(a | s) maximises returns normalised by the 5th-95th percentile range of the
  returns (an EMA, floored at 1 so that small returns are not blown up), plus an entropy bonus.
  Discrete actions use REINFORCE; continuous actions back-propagate through the dynamics, as the
  v1-era official code does (``actor_grad_cont: backprop``).

The world model, the critic and the actor are trained side by side from the same replayed batch
without sharing gradients: the actor-critic reads detached world-model states.

References:
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1
          (lambda-returns, return normalisation, actor and critic losses; Sec. "Actor critic").
    [DV2] Hafner et al., "Mastering Atari with Discrete World Models", arXiv:2010.02193.

Introduced in: notebooks/03_dreamer.ipynb
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from minidreamer import distributed, machine
from minidreamer.blocks.categorical import OneHotCategorical
from minidreamer.blocks.distributions import (BoundedNormal, symlog, twohot_bins, twohot_loss,
                                              twohot_mean)
from minidreamer.blocks.nn import MLP, one_hot_features
from minidreamer.dreamer.returns import ReturnNorm, lambda_return


# [DV3]'s constants, used as they are: the uniform mix of discrete actions, the slow critic's
# EMA decay, and the std range of continuous actions (the v1-era official code's)
UNIMIX, SLOW_CRITIC_DECAY, MIN_STD, MAX_STD = 0.01, 0.98, 0.1, 1.0


@dataclasses.dataclass(frozen=True)
class ActorCriticConfig:
    """Hyperparameters of the actor and the critic ([DV3] v1's values in the comments).

    The defaults are the default agent's; the sizes are [DV3]'s S and the presets shrink them.
    The departures from [DV3] are measured in ``docs/studies/default_agent.md``.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    imag_horizon: int = 15  # H, imagined steps per start state; [DV3] 15
    discount: float = 1 - 1 / 333  # gamma; [DV3] 0.997
    lambda_: float = 0.95  # lambda of the returns; [DV3] 0.95
    entropy: float = 3e-3  # eta, entropy bonus; [DV3] 3e-4, at which Catch's actor collapses early
    units: int = 512  # MLP width; [DV3] 512 (S)
    layers: int = 2  # MLP hidden layers; [DV3] 2 (S)
    num_bins: int = 255  # critic two-hot bins; [DV3] 255
    slow_critic_reg: float = 1.0  # weight of the pull towards the slow critic; [DV3] 1
    return_decay: float = 0.99  # EMA of the return percentile range; [DV3] 0.99
    actor_lr: float = 3e-4  # [DV3] 3e-5: with the small presets' few updates, 10x faster
    critic_lr: float = 3e-4  # [DV3] 3e-5
    grad_clip: float = 100.0  # global norm; [DV3] 100

    def __post_init__(self):
        if self.imag_horizon < 1:
            raise ValueError(f"imag_horizon must be >= 1, got {self.imag_horizon}")
        if not (0 < self.discount <= 1 and 0 <= self.lambda_ <= 1):
            raise ValueError(f"need 0 < discount <= 1 and 0 <= lambda_ <= 1, got "
                             f"{self.discount}, {self.lambda_}")


class Actor(nn.Module):
    """pi(a | s) from model features: a unimixed one-hot categorical, or a bounded Normal.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    def __init__(self, config: ActorCriticConfig, feature_size: int, action_size: int,
                 discrete: bool):
        super().__init__()
        self.config, self.discrete, self.action_size = config, discrete, action_size
        out = action_size if discrete else 2 * action_size
        self.net = MLP(feature_size, out, config.units, config.layers)

    def forward(self, features: torch.Tensor):
        return self.dist(self.net(features))

    def dist(self, out: torch.Tensor):
        """The action distribution from the network's outputs ``(..., A)`` or ``(..., 2A)``."""
        if self.discrete:
            return OneHotCategorical(out, unimix=UNIMIX)
        mean, std = out.float().chunk(2, -1)  # NOTE(precision): the Normal in float32
        std = (MAX_STD - MIN_STD) * torch.sigmoid(std + 2.0) + MIN_STD
        return BoundedNormal(torch.tanh(mean), std)


class Critic(nn.Module):
    """v(s): a two-hot head over symlog returns, with a slow EMA copy as a regulariser.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    def __init__(self, config: ActorCriticConfig, feature_size: int):
        super().__init__()
        self.config = config
        self.net = MLP(feature_size, config.num_bins, config.units, config.layers)
        self.slow = MLP(feature_size, config.num_bins, config.units, config.layers)
        nn.init.zeros_(self.net.net[-1].weight)  # [DV3] zero-init output: v = 0 at the start
        nn.init.zeros_(self.net.net[-1].bias)
        self.slow.load_state_dict(self.net.state_dict())
        self.slow.requires_grad_(False)
        self.register_buffer("bins", twohot_bins(config.num_bins), persistent=False)

    def value(self, features: torch.Tensor, slow: bool = False) -> torch.Tensor:
        """The mean value in raw return units. Shapes: ``(..., F) -> (...)``."""
        return twohot_mean((self.slow if slow else self.net)(features), self.bins)

    def loss(self, logits: torch.Tensor, returns: torch.Tensor,
             slow_value: torch.Tensor) -> torch.Tensor:
        """Per-step critic loss: two-hot CE of its ``logits`` to the returns and to the values of
        the slow critic (``self.value(features, slow=True)`` on the same states).

        Shapes: logits ``(N, H, bins)``, returns and slow_value ``(N, H)`` -> ``(N, H)``.
        """
        loss = twohot_loss(logits, symlog(returns.detach()), self.bins)
        reg = twohot_loss(logits, symlog(slow_value.detach()), self.bins)
        return loss + self.config.slow_critic_reg * reg

    @torch.no_grad()
    def update_slow(self, decay: float = SLOW_CRITIC_DECAY):
        """slow <- decay * slow + (1 - decay) * critic, after every critic step [DV3]."""
        d = decay
        for slow, fast in zip(self.slow.parameters(), self.net.parameters()):
            slow.mul_(d).add_((1 - d) * fast)


def check_one_hot(start, discrete: bool):
    """``start``, after checking that a discrete actor's start states hold one-hot z samples (the
    heads read them as lookups, ``nn.FeatureLinear``).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    z = start.stoch
    if discrete and not (((z == 0) | (z == 1)).all() and (z.sum(-1) == 1).all()):
        raise ValueError("ActorCritic.update reads the latent z as one-hot samples "
                         "(nn.FeatureLinear), but the start states' stoch is not one-hot; "
                         "pass posterior samples (world_model_loss's post)")
    return start


class ActorCritic(nn.Module):
    """The actor, the critic, the return normaliser and their optimisers, updated in imagination.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    def __init__(self, config: ActorCriticConfig, feature_size: int, action_size: int,
                 discrete: bool):
        super().__init__()
        self.config, self.discrete = config, discrete
        self.actor = Actor(config, feature_size, action_size, discrete)
        self.critic = Critic(config, feature_size)
        self.norm = ReturnNorm(config.return_decay)
        # fused: one kernel over all parameters (the default loops over them; 4x slower on CPU)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), config.actor_lr, eps=1e-5,
                                          fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.net.parameters(), config.critic_lr,
                                           eps=1e-5, fused=True)
        self.compiled_losses = None  # or ``losses`` compiled (use_compiled)

    def use_compiled(self, on: bool = True):
        """Run ``losses`` (the dream included) through ``torch.compile`` in ``update``, or not.
        Discrete actors only: the continuous one's loss reaches the critic's parameters (through
        the values its returns bootstrap from), so ``update``'s one pass would train them on it."""
        if on and not self.discrete:
            raise ValueError("use_compiled: only a discrete actor's losses can be compiled")
        self.compiled_losses = machine.compiled(self.losses) if on else None

    def policy(self, state, greedy: bool = False) -> torch.Tensor:
        """An action for each state: sampled, or the mode with ``greedy``."""
        dist = self.actor(state.features())
        return dist.mode() if greedy else dist.sample()

    def imagine(self, world_model, start):
        """Dream ``H`` steps from ``start`` (detached). Discrete actions need no gradient through
        the dynamics (REINFORCE), so that dream runs without autograd."""
        start = start.map(lambda x: x.detach())
        H = self.config.imag_horizon
        if self.discrete:
            with torch.no_grad():  # the dream's z are one-hot samples: the actor looks them up
                return world_model.dynamics.imagine(start, self._lookup_policy, H)
        return world_model.dynamics.imagine(start, self.policy, H)

    def _lookup_policy(self, state) -> torch.Tensor:
        """``policy(state)`` for a one-hot z, read as lookups (``nn.FeatureLinear``)."""
        return self.actor(one_hot_features(state.deter, state.stoch)).sample()

    def update(self, world_model, start, start_cont: torch.Tensor,
               dtype: torch.dtype = torch.float32) -> dict[str, torch.Tensor]:
        """One actor and one critic step from imagined trajectories; their metrics.

        ``dtype``: what the dream and the losses compute in (``machine.precision``); bf16 runs
        them under autocast, the gradient steps stay in float32.

        Shapes: ``start`` states ``(N, ...)`` (flattened replay posteriors), ``start_cont``
        ``(N,)``: 0 where the start state is terminal.
        """
        with machine.autocast(dtype, start_cont.device):
            losses = self.compiled_losses or self.losses
            actor_loss, critic_loss, metrics = losses(world_model, start, start_cont, dtype)
        if self.compiled_losses is None:
            self._step(self.actor_opt, actor_loss, self.actor.parameters())
            self._step(self.critic_opt, critic_loss, self.critic.net.parameters())
        else:  # compiled: both losses come out of one graph, which one backward pass frees; the
            # discrete actor's loss and the critic's share no parameter (the dream ran without
            # autograd), so one pass over their sum gives each its own gradient
            self.actor_opt.zero_grad(set_to_none=True)
            self.critic_opt.zero_grad(set_to_none=True)
            (actor_loss + critic_loss).backward()
            self._step(self.actor_opt, None, self.actor.parameters())
            self._step(self.critic_opt, None, self.critic.net.parameters())
        self.critic.update_slow()
        return metrics

    def losses(self, world_model, start, start_cont: torch.Tensor,
               dtype: torch.dtype = torch.float32):
        """The actor's and the critic's losses on dreams from ``start``, and the metrics.

        Shapes: as ``update``; returns two scalars and a dict of scalars.
        """
        c = self.config
        states, actions = self.imagine(world_model, check_one_hot(start, self.discrete))
        feat, reward, cont, value, critic_logits = self.judge(world_model, states, dtype)
        ret = lambda_return(reward, cont, value, c.discount, c.lambda_)  # (N, H)
        # A dream that the model says has ended should count less: weight_t = prod_{k<=t} c_k,
        # with c_0 the true continue flag of the replayed start.
        alive = torch.cat([start_cont[:, None], cont[:, :-1]], 1)
        weight = torch.cumprod(alive, 1).detach()  # (N, H)
        scale = self.norm.update(ret)
        dist = self.actor.dist(self.actor.net(feat)[:, :-1])  # the actions taken in s_0..s_{H-1}
        entropy = dist.entropy()  # (N, H)
        if self.discrete:
            # [DV3] REINFORCE: -sg((R - v) / max(1, S)) log pi(a | s) - eta H[pi]
            adv = ((ret - value[:, :-1]) / scale).detach()
            objective = adv * dist.log_prob(actions[:, :-1].detach())
        else:  # backprop through the dynamics: maximise the normalised return itself
            objective = (ret - value[:, :-1].detach()) / scale
        actor_loss = -(weight * (objective + c.entropy * entropy)).mean()
        with torch.no_grad():
            slow_value = self.critic.value(feat, slow=True)[:, :-1]  # feat: either form
        critic_loss = (weight * self.critic.loss(critic_logits[:, :-1], ret, slow_value)).mean()
        return actor_loss, critic_loss, {
            "actor_loss": actor_loss.detach(), "critic_loss": critic_loss.detach(),
            "entropy": entropy.mean().detach(), "return": ret.mean().detach(),
            "return_scale": scale.detach(), "imagined_reward": reward.mean().detach()}

    def judge(self, world_model, states, dtype: torch.dtype = torch.float32):
        """What the world model and the critic say of a dream: its features, the rewards and
        continue flags of reaching s_1..s_H, the values of s_0..s_H and the critic's logits.

        Each head reads all H+1 states and its output is sliced: a slice of ``feat`` itself is
        not contiguous, and a Linear layer on it copied it first (a third slower here).

        Shapes: states ``(N, H+1, ...)`` -> feat ``(N, H+1, F)``, reward and cont ``(N, H)``,
        value ``(N, H+1)``, logits ``(N, H+1, bins)``.
        """
        if self.discrete:
            # REINFORCE: no gradient flows through the dream, so rewards, continues and values are
            # labels, computed without autograd; the critic's logits serve both its values here
            # and its loss (one pass of the critic, not two). The dream's z are one-hot samples,
            # so the heads read them as lookups (nn.FeatureLinear): the same numbers.
            feat = one_hot_features(states.deter, states.stoch, dtype)  # h (N, H+1, D), z's k
            with torch.no_grad():
                reward = world_model.reward(feat)[:, 1:]  # (N, H): reward of reaching s_{t+1}
                cont = world_model.cont(feat)[:, 1:]  # (N, H)
            critic_logits = self.critic.net(feat)  # (N, H+1, bins)
            return feat, reward, cont, twohot_mean(critic_logits.detach(), self.critic.bins), \
                critic_logits
        # backprop through the dynamics: the return's gradient reaches the actor through
        # rewards, continues and values, so they keep their graph
        feat = states.features()  # (N, H+1, F)
        reward, cont = world_model.reward(feat)[:, 1:], world_model.cont(feat)[:, 1:]
        return feat, reward, cont, self.critic.value(feat), self.critic.net(feat.detach())

    def _step(self, opt, loss, params):
        if loss is not None:  # None: the gradients are there already
            opt.zero_grad(set_to_none=True)
            loss.backward()
        params = list(params)
        distributed.average_gradients(params)  # several ranks: their mean gradient
        torch.nn.utils.clip_grad_norm_(params, self.config.grad_clip)
        opt.step()
