"""The Recurrent State-Space Model: DreamerV3's dynamics core.

The model state has two parts [PlaNet, DV3]:

* a **deterministic** state ``h`` (``deter``, size D), carried by a GRU: the memory;
* a **stochastic** state ``z`` (``stoch``), S categorical variables of V classes each: the part of
  the present that the past cannot predict for sure.

Two ways to get the next ``z``:

    prior      z_hat_t ~ p(z_t | h_t)          img_step: imagine without looking
    posterior  z_t     ~ q(z_t | h_t, x_t)     obs_step: correct the guess with the frame x_t

with ``h_t = GRU(h_{t-1}, z_{t-1}, a_{t-1})`` in both. Training makes the prior predict the
posterior (the KL terms of ``world_model.py``), so that later the model can dream with the prior
alone. ``observe`` runs ``obs_step`` over a replayed sequence; ``imagine`` runs ``img_step`` from
given start states under a policy.

Conventions: replay step t holds the frame x_t and the action a_t taken after seeing it, so the
action fed to step t is ``a_{t-1}`` (zeros where ``is_first``); on ``is_first`` the state resets
to the learned initial state, in training and when acting.

References:
    [PlaNet] Hafner et al., "Learning Latent Dynamics for Planning from Pixels", arXiv:1811.04551.
    [DV2] Hafner et al., "Mastering Atari with Discrete World Models", arXiv:2010.02193.
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1.

Introduced in: notebooks/02_rssm.ipynb
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from minidreamer.blocks.categorical import OneHotCategorical


@dataclasses.dataclass(frozen=True)
class RSSMConfig:
    """Sizes of the RSSM. DreamerV3's "S" model uses D=512, 32x32 latents, 512 units.

    Introduced in: notebooks/02_rssm.ipynb
    """

    deter_size: int = 512  # D, GRU state; [DV3] 512 (S) ... 8192 (XL)
    stoch_vars: int = 32  # S, categorical latent variables; [DV3] 32
    stoch_classes: int = 32  # V, classes per variable; [DV3] 32
    hidden: int = 512  # units of the small MLPs around the GRU; [DV3] 512 (S)
    unimix: float = 0.01  # mix 1% uniform into every categorical; [DV3] 0.01

    def __post_init__(self):
        for name in ("deter_size", "stoch_vars", "stoch_classes", "hidden"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"RSSMConfig.{name} must be a positive int, got {value!r}")
        if not 2 <= self.stoch_classes <= 1024 or self.stoch_vars * self.stoch_classes > 65536:
            raise ValueError(f"RSSMConfig: stoch_vars x stoch_classes = {self.stoch_vars} x "
                             f"{self.stoch_classes} is out of range "
                             f"(2..1024 classes, S*V <= 65536)")
        if not 0.0 <= self.unimix < 1.0:
            raise ValueError(f"RSSMConfig.unimix must be in [0, 1), got {self.unimix!r}")

    @property
    def feature_size(self) -> int:
        """Size of ``cat(h, z)``, the input of every head."""
        return self.deter_size + self.stoch_vars * self.stoch_classes


@dataclasses.dataclass
class State:
    """An RSSM state: ``deter`` h ``(..., D)``, ``stoch`` z ``(..., S, V)`` one-hot, and the
    ``logits`` ``(..., S, V)`` of the distribution z was drawn from.

    Introduced in: notebooks/02_rssm.ipynb
    """

    deter: torch.Tensor
    stoch: torch.Tensor
    logits: torch.Tensor

    def features(self) -> torch.Tensor:
        """``cat(h, flatten(z))``: what the decoder, the heads and the actor read.

        Shapes: ``(..., D + S*V)``.
        """
        stoch = self.stoch.flatten(-2)  # (..., S, V) -> (..., S*V)
        return torch.cat([self.deter, stoch], -1)

    def map(self, fn) -> "State":
        """Apply ``fn`` to each tensor (index, detach, reshape, move...)."""
        return State(fn(self.deter), fn(self.stoch), fn(self.logits))

    @staticmethod
    def stack(states: list["State"], dim: int = 1) -> "State":
        """Stack per-step states along ``dim``: T states ``(B, ...)`` -> one ``(B, T, ...)``."""
        return State(*(torch.stack([getattr(s, k) for s in states], dim)
                       for k in ("deter", "stoch", "logits")))


class NormGRUCell(nn.Module):
    """A GRU cell with LayerNorm on its gates and an update gate biased to keep the state.

        r, c, u = split(LN(W [x, h]))
        c = tanh(sigmoid(r) * c);  u = sigmoid(u - 1);  h' = u * c + (1 - u) * h

    This is the GRU of DreamerV2/V3's official code (the -1 makes ``u`` start near 0.27, so the
    state changes slowly at first).

    Introduced in: notebooks/02_rssm.ipynb
    """

    def __init__(self, in_size: int, size: int):
        super().__init__()
        self.linear = nn.Linear(in_size + size, 3 * size, bias=False)
        self.norm = nn.LayerNorm(3 * size)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        parts = self.norm(self.linear(torch.cat([x, h], -1)))  # (B, 3D)
        reset, cand, update = parts.chunk(3, -1)  # 3 x (B, D)
        cand = torch.tanh(torch.sigmoid(reset) * cand)
        update = torch.sigmoid(update - 1)
        return update * cand + (1 - update) * h


def _dense(in_size: int, out_size: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_size, out_size, bias=False), nn.LayerNorm(out_size),
                         nn.SiLU())


class RSSM(nn.Module):
    """The RSSM: ``img_step`` (prior), ``obs_step`` (posterior), ``observe`` and ``imagine``.

    Introduced in: notebooks/02_rssm.ipynb
    """

    def __init__(self, config: RSSMConfig, embed_size: int, action_size: int):
        super().__init__()
        c = self.config = config
        self.action_size = action_size
        stoch = c.stoch_vars * c.stoch_classes
        self.img_in = _dense(stoch + action_size, c.hidden)  # [z, a] -> GRU input
        self.gru = NormGRUCell(c.hidden, c.deter_size)
        self.prior_net = nn.Sequential(_dense(c.deter_size, c.hidden), nn.Linear(c.hidden, stoch))
        self.post_net = nn.Sequential(_dense(c.deter_size + embed_size, c.hidden),
                                      nn.Linear(c.hidden, stoch))
        # [DV3] a learned initial state: h_0 = tanh(w), z_0 the mode of the prior at h_0.
        self.initial_deter = nn.Parameter(torch.zeros(c.deter_size))

    def _dist(self, flat_logits: torch.Tensor) -> OneHotCategorical:
        logits = flat_logits.unflatten(-1, (self.config.stoch_vars, self.config.stoch_classes))
        return OneHotCategorical(logits, unimix=self.config.unimix)  # (B, S*V) -> (B, S, V)

    def initial(self, batch_size: int) -> State:
        """The learned start state, for ``batch_size`` sequences.

        Shapes: deter ``(B, D)``, stoch and logits ``(B, S, V)``.
        """
        deter = torch.tanh(self.initial_deter).expand(batch_size, -1)
        dist = self._dist(self.prior_net(deter))
        return State(deter, dist.mode(), dist.logits)

    def recur(self, state: State, action: torch.Tensor) -> torch.Tensor:
        """The deterministic step ``h_t = GRU(h_{t-1}, [z_{t-1}, a_{t-1}])``.

        Shapes: state ``(B, ...)``, action ``(B, A)`` -> h ``(B, D)``.
        """
        x = self.img_in(torch.cat([state.stoch.flatten(-2), action], -1))  # (B, S*V + A) -> (B, E)
        return self.gru(x, state.deter)

    def img_step(self, state: State, action: torch.Tensor, sample: bool = True) -> State:
        """One step of the prior: ``h_t = GRU(h_{t-1}, [z_{t-1}, a_{t-1}])``, ``z_t ~ p(z | h_t)``.

        Shapes: state ``(B, ...)``, action ``(B, A)`` -> prior state ``(B, ...)``.
        """
        deter = self.recur(state, action)
        dist = self._dist(self.prior_net(deter))
        return State(deter, dist.sample() if sample else dist.mode(), dist.logits)

    def posterior(self, deter: torch.Tensor, embed: torch.Tensor) -> State:
        """The correction ``z_t ~ q(z_t | h_t, e_t)``: the state after seeing frame t.

        Shapes: deter ``(B, D)``, embed ``(B, E)`` -> posterior state ``(B, ...)``.
        """
        dist = self._dist(self.post_net(torch.cat([deter, embed], -1)))  # (B, D + E)
        return State(deter, dist.sample(), dist.logits)

    def obs_step(self, state: State, action: torch.Tensor, embed: torch.Tensor,
                 is_first: torch.Tensor, observed=None) -> tuple[State, State]:
        """One filtering step: reset where ``is_first``, predict (prior), then correct (posterior).

        ``observed`` (the blackout flags) is accepted and ignored: the GRU reads blank frames as
        they are (``transformer/core.py`` has other strategies).

        Shapes: action ``(B, A)``, embed ``(B, E)``, is_first ``(B,)`` ->
        (post, prior), each ``(B, ...)``.
        """
        state, action = self._reset(state, action, is_first)
        prior = self.img_step(state, action)
        return self.posterior(prior.deter, embed), prior

    def _reset(self, state: State, action: torch.Tensor, is_first: torch.Tensor):
        """Replace the state by the initial one and the action by zeros where ``is_first``."""
        if not bool(is_first.any()):  # one host sync; most steps are not episode starts
            return state, action
        init = self.initial(len(is_first))
        first = is_first.view(-1, 1)  # (B, 1)
        state = State(torch.where(first, init.deter, state.deter),
                      torch.where(first[..., None], init.stoch, state.stoch),  # (B, 1, 1)
                      torch.where(first[..., None], init.logits, state.logits))
        return state, torch.where(first, torch.zeros_like(action), action)

    def observe(self, embed: torch.Tensor, action: torch.Tensor, is_first: torch.Tensor,
                state: State | None = None, observed=None) -> tuple[State, State]:
        """Filter a replayed sequence: posterior and prior states at every step.

        ``action[:, t]`` is the action taken *after* frame t, so step t is fed ``action[:, t-1]``.
        ``observed`` is ignored, as in ``obs_step``.

        Shapes: embed ``(B, T, E)``, action ``(B, T, A)``, is_first ``(B, T)`` bool ->
        post, prior with tensors ``(B, T, ...)``.
        """
        state = self.initial(embed.shape[0]) if state is None else state
        prev_action = torch.cat([torch.zeros_like(action[:, :1]), action[:, :-1]], 1)  # (B, T, A)
        posts = []
        # unbind, not [:, t]: the backward pass of T unbinds is one stack, while that of T
        # slices adds T zero-padded copies of the whole (B, T, E) gradient
        steps = zip(prev_action.unbind(1), embed.unbind(1), is_first.unbind(1))
        for prev, emb, first in steps:  # obs_step without its prior: only h_t feeds the next step
            state, prev = self._reset(state, prev, first)
            state = self.posterior(self.recur(state, prev), emb)
            posts.append(state)
        post = State.stack(posts)  # (B, T, ...)
        # The prior p(z_t | h_t) reads h_t alone, so it is computed for all T steps at once after
        # the loop: the same numbers as obs_step's, one large product instead of T small ones
        # (benchmarks/update.py's port sizes, B x T = 16 x 64: observe's forward 126 -> 97 ms).
        dist = self._dist(self.prior_net(post.deter))  # (B, T, D) -> (B, T, S, V)
        return post, State(post.deter, dist.sample(), dist.logits)

    def imagine(self, start: State, policy, horizon: int) -> tuple[State, torch.Tensor]:
        """Dream ``horizon`` steps from ``start`` with ``policy(state) -> action``.

        Returns the states ``(N, H+1, ...)`` (the start first) and the actions ``(N, H+1, A)``
        taken in each of them (the last one is never executed, but the actor-critic scores it).
        """
        states, actions = [start], []
        for _ in range(horizon):
            actions.append(policy(states[-1]))
            states.append(self.img_step(states[-1], actions[-1]))
        actions.append(policy(states[-1]))
        return State.stack(states), torch.stack(actions, 1)
