"""A causal transformer as the dynamics core: a drop-in for the RSSM's GRU.

The RSSM squeezes the past into one vector h, updated step by step by a GRU. Here the past is a
window of **tokens**, one per step, and h is read off that window by causal self-attention
[DwT, TransDreamer, STORM]:

    token      u_t = LN(W [z_{t-1}, a_{t-1}])           the step before, as the GRU's input was
    deter      h_t = Transformer(u_{t-M+1} ... u_t)     each layer sees its last M tokens
    prior      z_hat_t ~ p(z_t | h_t)                   img_step: imagine without looking
    posterior  z_t     ~ q(z_t | e_t)                   from the frame's embedding alone

Convention: the token made from (z_t, a_t) sits at position t+1, and the transformer's output
there is h_{t+1}, which predicts z_{t+1} (the prior). Where ``is_first`` the token is
(z_init, 0), z_init being the prior's mode at the learned h_init as in the RSSM, and no query
looks back across the episode boundary. Because q does not read h, the posteriors of a replayed
sequence can all be drawn first; then every token is known and ``observe`` is **one parallel
pass** over the sequence, not T steps (as TransDreamer and STORM train).

Memory length M is an attention window: a query sees its own token and the M-1 before it, in
every layer, in training and in imagination alike. Stacked, the output at t can depend on tokens
back to t - L(M-1), as Transformer-XL's memory reaches further with depth; M = 1 is Markov,
h_t from (z_{t-1}, a_{t-1}) alone ([DwT]'s "Transformer-1").

Each layer is pre-LN (layer norm on the sub-layer inputs, ``transformer/gates.py``); [DwT] uses
GTrXL's layer [GTrXL Sec. 3], a GRU-type gate in place of each residual sum whose bias b_g makes
every layer start near the identity (``gated=True``).
NOTE(vs paper): the default agent sums residuals plainly (``gated=False``, as [STORM] and GPT-2),
warms the core's learning rate up over its first 200 updates, and uses no dropout (the world
model is never switched to eval mode, so dropout would also shake acting and dreams); the
measurements are in ``docs/studies/default_agent.md``. Positions enter as a learned bias on the
attention logits by the (clipped, log-bucketed) distance between query and key [T5]; no parameter's
shape depends on M, so a model trained at M = 1 loads at M = 40 (the [DwT] warm start). Distances
have no maximum: beyond ``position_max_distance`` they share the last bucket, so any context length
is accepted.

A state carries a **key/value cache**: per layer, the keys and values of its last M-1 tokens.
``img_step`` computes one token's query, key and value per layer and attends to cache + itself,
one token's work instead of the whole context's. ``observe`` hands back every step's cache (a
view of the pass's keys, copied only when the agent flattens it), so the actor-critic can dream
from every replayed step; the agent's acting state carries its cache from one env step to the
next, and ``obs_step`` empties it, env by env, where ``is_first``.

References:
    [DwT] Zeng et al., "Dreaming with Transformers", AAAI 2022 workshop: 3 layers, 4 heads
          of 64, inner 1024, dropout 0.1; memory lengths 1 and 40.
    [GTrXL] Parisotto et al., "Stabilizing Transformers for RL", arXiv:1910.06764.
    [TransDreamer] Chen et al., arXiv:2202.09481.   [STORM] Zhang et al., arXiv:2310.09615.
    [T5] Raffel et al., arXiv:1910.10683 (relative position buckets).
    [DV3] Hafner et al., arXiv:2301.04104v1 (latents, unimix, learned initial state).

Introduced in: notebooks/04_transformer.ipynb
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from minidreamer.blocks.categorical import OneHotCategorical
from minidreamer.blocks.nn import MLP
from minidreamer.transformer.gates import GatedLayer, distance_bucket
from minidreamer.transformer.state import TransformerState

BLACKOUT = ("raw", "prior", "mask")
UNIMIX = 0.01  # the uniform mix of every latent categorical, as the RSSM's; [DV3] 0.01
GATE_BIAS = 2.0  # b_g of GTrXL's GRU-type gates, when gated: [GTrXL] 2, near identity at start


@dataclasses.dataclass(frozen=True)
class TransformerConfig:
    """The transformer core: [DwT]'s sizes and [DV3]'s size S latents, the default agent's choices.

    ``blackout`` says what to do with frames the ``observed`` flags mark as blank:
    ``"raw"`` feeds them as they are (the [DwT] set-up); ``"prior"`` uses the prior in place of
    the posterior there (z from p(z | h), so a batch with blank frames is filtered step by step);
    ``"mask"`` hides their tokens: other steps' queries do not attend to them, and their own z is
    zeroed (the action stays in the token for that step, but is lost to later steps).
    A string switch rather than a bool: there are three strategies.

    Introduced in: notebooks/04_transformer.ipynb
    """

    layers: int = 3  # L, gated layers; [DwT] 3
    heads: int = 4  # nh; [DwT] 4
    head_size: int = 64  # hs; [DwT] 64, so the width E = nh * hs = 256
    inner: int = 1024  # units of each feed-forward block; [DwT] 1024
    dropout: float = 0.0  # on every sub-layer's output; [DwT] 0.1
    memory_length: int = 40  # M, tokens each query sees, itself included; [DwT] 40 (and 1)
    gated: bool = False  # GTrXL's gates, as [DwT]; False: plain pre-LN residual sums ([STORM])
    warmup: int = 200  # updates over which the core's lr rises from 0; [DwT] none stated
    position_buckets: int = 32  # distance buckets of the attention bias; [T5] 32
    position_max_distance: int = 128  # distances beyond it share the last bucket; [T5] 128
    stoch_vars: int = 32  # S, as in RSSMConfig; [DV3] 32
    stoch_classes: int = 32  # V; [DV3] 32
    hidden: int = 512  # units of the prior and posterior MLPs; [DV3] 512 (S)
    blackout: str = "raw"  # "raw" | "prior" | "mask", see above

    def __post_init__(self):
        for name in ("layers", "heads", "head_size", "inner", "stoch_vars", "hidden"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"TransformerConfig.{name} must be a positive int, got {value!r}")
        if not isinstance(self.memory_length, int) or self.memory_length < 1:
            raise ValueError(f"TransformerConfig.memory_length must be an int >= 1 (1: each step "
                             f"sees only the step before), got {self.memory_length!r}")
        if not 2 <= self.position_buckets < 2 * self.position_max_distance:
            raise ValueError(f"TransformerConfig: need 2 <= position_buckets < 2 * "
                             f"position_max_distance, got {self.position_buckets}, "
                             f"{self.position_max_distance}")
        if not 2 <= self.stoch_classes <= 1024:
            raise ValueError(f"TransformerConfig.stoch_classes must be in 2..1024, got "
                             f"{self.stoch_classes!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"TransformerConfig.dropout must be in [0, 1), got {self.dropout!r}")
        if not isinstance(self.warmup, int) or self.warmup < 0:
            raise ValueError(f"TransformerConfig.warmup must be an int >= 0, got {self.warmup!r}")
        if self.blackout not in BLACKOUT:
            raise ValueError(f"TransformerConfig.blackout must be one of {', '.join(BLACKOUT)}; "
                             f"got {self.blackout!r}")

    @property
    def deter_size(self) -> int:
        """Size of h: the model width E = heads * head_size."""
        return self.heads * self.head_size

    @property
    def feature_size(self) -> int:
        """Size of ``cat(h, z)``, the input of every head."""
        return self.deter_size + self.stoch_vars * self.stoch_classes


class TransformerDynamics(nn.Module):
    """The transformer core with the RSSM's interface: ``initial``, ``img_step``, ``obs_step``,
    ``observe`` and ``imagine``; ``sequence`` is the parallel pass ``observe`` is built on.

    Introduced in: notebooks/04_transformer.ipynb
    """

    def __init__(self, config: TransformerConfig, embed_size: int, action_size: int):
        super().__init__()
        c = self.config = config
        self.action_size = action_size
        stoch, E = c.stoch_vars * c.stoch_classes, c.deter_size
        self.token_in = nn.Sequential(nn.Linear(stoch + action_size, E), nn.LayerNorm(E))
        self.layers = nn.ModuleList(
            GatedLayer(E, c.heads, c.inner, c.dropout, GATE_BIAS, c.position_buckets,
                       c.gated)
            for _ in range(c.layers))
        self.out_norm = nn.LayerNorm(E)
        self.prior_net = MLP(E, stoch, c.hidden, 1)  # p(z_t | h_t)
        self.post_net = MLP(embed_size, stoch, c.hidden, 1)  # q(z_t | e_t): h is not an input
        self.initial_deter = nn.Parameter(torch.zeros(E))  # [DV3] h_init = tanh(w), learned

    def _dist(self, flat_logits: torch.Tensor) -> OneHotCategorical:
        logits = flat_logits.unflatten(-1, (self.config.stoch_vars, self.config.stoch_classes))
        return OneHotCategorical(logits, unimix=UNIMIX)  # (..., S*V) -> (..., S, V)

    def _observed(self, observed, like: torch.Tensor) -> torch.Tensor:
        """The ``observed`` flags as bools; all True if absent or for the "raw" strategy."""
        if observed is None or self.config.blackout == "raw":
            return torch.ones_like(like, dtype=torch.bool)
        return observed.bool()

    def initial(self, batch_size: int) -> TransformerState:
        """The learned start state with an empty cache, for ``batch_size`` sequences.

        Shapes: deter ``(B, E)``, stoch and logits ``(B, S, V)``, keys and values
        ``(B, L, M-1, E)``, valid ``(B, M-1)``, observed ``(B,)``.
        """
        c = self.config
        deter = torch.tanh(self.initial_deter).expand(batch_size, -1)
        dist = self._dist(self.prior_net(deter))
        W, device = c.memory_length - 1, deter.device
        cache = deter.new_zeros(batch_size, c.layers, W, c.deter_size)  # nothing to look back at
        return TransformerState(deter, dist.mode(), dist.logits, cache, cache,
                                torch.zeros(batch_size, W, dtype=torch.bool, device=device),
                                torch.ones(batch_size, dtype=torch.bool, device=device))

    def _attend(self, prev_z, prev_a, prev_observed, state, is_first):
        """Tokens of T new steps, attending to ``state``'s cache and each other: h, and the
        cache of every step. Shapes: prev_z ``(B, T, S, V)``, prev_a ``(B, T, A)``,
        prev_observed and is_first ``(B, T)`` -> h ``(B, T, E)``, keys and values
        ``(B, T, L, W, E)``, valid ``(B, T, W)``."""
        c, (B, T), device = self.config, is_first.shape, is_first.device
        M, W, mask = c.memory_length, c.memory_length - 1, c.blackout == "mask"
        if mask:  # a blank frame's latent does not enter its token (the action still does)
            prev_z = prev_z * prev_observed[..., None, None]
        x = self.token_in(torch.cat([prev_z.flatten(-2), prev_a], -1))  # (B, T, S*V+A) -> (B,T,E)
        # Keys are the W cached slots, then the T new tokens. Segment ids keep episodes apart:
        # valid cache slots are segment 0, the others -1; each is_first starts a new segment.
        segment = torch.cumsum(is_first.long(), 1)  # (B, T)
        key_segment = torch.cat([torch.where(state.valid, 0, -1), segment], 1)  # (B, W+T)
        key_shown = torch.cat([torch.ones_like(state.valid), prev_observed | (not mask)], 1)
        distance = (W + torch.arange(T, device=device))[:, None] - torch.arange(W + T,
                                                                               device=device)
        window = (distance >= 0) & (distance < M)  # (T, W+T): causal, and at most M keys
        visible = (segment[..., None] == key_segment[:, None]) & key_shown[:, None] & window
        allowed = visible | (distance == 0)  # (B, T, W+T); a query always sees its own token
        buckets = distance_bucket(distance.clamp(min=0), c.position_buckets,
                                  c.position_max_distance)
        keys, values = [], []
        for i, layer in enumerate(self.layers):
            x, k, v = layer(x, state.keys[:, i], state.values[:, i], buckets, allowed)
            keys.append(k)
            values.append(v)

        def last_w(t, dim):  # the W entries before the next token of each step, as a view
            return t.unfold(dim, W, 1).narrow(dim, 1, T)  # (.., W+T, ..) -> (.., T, .., W)

        keys = last_w(torch.stack(keys, 1), 2).permute(0, 2, 1, 4, 3)  # -> (B, T, L, W, E)
        values = last_w(torch.stack(values, 1), 2).permute(0, 2, 1, 4, 3)
        valid = (last_w(key_segment, 1) == segment[..., None]) & last_w(key_shown, 1)
        return self.out_norm(x), keys, values, valid  # valid: (B, T, W)

    def sequence(self, stoch, logits, action, is_first, state=None, observed=None):
        """The states of a sequence whose latents z_t are already drawn, in one parallel pass.

        Token t is built from step t-1, (z_{t-1}, a_{t-1}); step -1 is ``state`` (default: the
        initial state) with no action, as ``RSSM.observe`` feeds it; where ``is_first`` the
        token is (z_init, 0). Every state returned carries its cache, so imagination can start
        from any of them.

        Shapes: stoch and logits ``(B, T, S, V)``, action ``(B, T, A)``, is_first and observed
        ``(B, T)`` bool -> a state with tensors ``(B, T, ...)``.
        """
        B = stoch.shape[0]
        state = self.initial(B) if state is None else state
        observed, init = self._observed(observed, is_first), self.initial(B)
        prev_z = torch.cat([state.stoch[:, None], stoch[:, :-1]], 1)  # (B, T, S, V)
        prev_z = torch.where(is_first[..., None, None], init.stoch[:, None], prev_z)
        prev_a = torch.cat([torch.zeros_like(action[:, :1]), action[:, :-1]], 1)  # (B, T, A)
        prev_a = torch.where(is_first[..., None], torch.zeros_like(prev_a), prev_a)
        prev_observed = torch.cat([state.observed[:, None], observed[:, :-1]], 1) | is_first
        deter, keys, values, valid = self._attend(prev_z, prev_a, prev_observed, state, is_first)
        return TransformerState(deter, stoch, logits, keys, values, valid, observed)

    def img_step(self, state: TransformerState, action: torch.Tensor,
                 sample: bool = True) -> TransformerState:
        """One step of the prior: token (z_{t-1}, a_{t-1}) attends to the cache and itself,
        giving h_t; then z_t ~ p(z | h_t). One token's work per layer.

        Shapes: state ``(B, ...)``, action ``(B, A)`` -> prior state ``(B, ...)``.
        """
        if state.keys is None:
            raise ValueError("this state has no key/value cache (stacked trajectories drop it); "
                             "step on from a state of initial, observe, obs_step or img_step")
        no_reset = torch.zeros_like(state.observed)[:, None]  # (B, 1)
        deter, keys, values, valid = self._attend(state.stoch[:, None], action[:, None],
                                                  state.observed[:, None], state, no_reset)
        dist = self._dist(self.prior_net(deter[:, 0]))
        return TransformerState(deter[:, 0], dist.sample() if sample else dist.mode(),
                                dist.logits, keys[:, 0], values[:, 0], valid[:, 0],
                                torch.ones_like(state.observed))

    def obs_step(self, state, action, embed, is_first, observed=None):
        """One filtering step: reset where ``is_first``, predict (prior), then correct with
        q(z | e_t). This is how the agent acts: its state carries the cache across env steps.

        Shapes: action ``(B, A)``, embed ``(B, E)``, is_first and observed ``(B,)`` ->
        (post, prior), each ``(B, ...)``.
        """
        state, action = self._reset(state, action, is_first)
        prior = self.img_step(state, action)
        observed = self._observed(observed, is_first)
        dist = self._dist(self.post_net(embed))
        stoch, logits = dist.sample(), dist.logits
        if self.config.blackout == "prior":  # no frame: the prior's guess stands in for q
            seen = observed[:, None, None]  # (B, 1, 1)
            stoch, logits = (torch.where(seen, stoch, prior.stoch),
                             torch.where(seen, logits, prior.logits))
        return dataclasses.replace(prior, stoch=stoch, logits=logits, observed=observed), prior

    def _reset(self, state, action, is_first):
        """The initial state (empty cache) and a zero action where ``is_first``."""
        if not bool(is_first.any()):  # one host sync; most steps are not episode starts
            return state, action
        init = self.initial(len(is_first))

        def pick(new, old):
            return torch.where(is_first.view(-1, *[1] * (old.dim() - 1)), new, old)

        state = TransformerState(*(pick(getattr(init, f.name), getattr(state, f.name))
                                   for f in dataclasses.fields(state)))
        return state, pick(torch.zeros_like(action), action)

    def observe(self, embed, action, is_first, state=None, observed=None):
        """Filter a replayed sequence: posterior and prior states at every step.

        The posteriors need no h: all are drawn at once and one ``sequence`` pass gives every
        h_t. Only the "prior" strategy with blank frames present makes a latent depend on h;
        then it runs ``obs_step`` step by step (the same model, T times slower).

        Shapes: embed ``(B, T, E)``, action ``(B, T, A)``, is_first and observed ``(B, T)`` ->
        post (with each step's cache) and prior, tensors ``(B, T, ...)``.
        """
        if self.config.blackout == "prior" and observed is not None and not bool(observed.all()):
            return self._observe_stepwise(embed, action, is_first, state, observed)
        dist = self._dist(self.post_net(embed))  # (B, T, E) -> (B, T, S, V), every step at once
        post = self.sequence(dist.sample(), dist.logits, action, is_first, state, observed)
        prior = self._dist(self.prior_net(post.deter))
        return post, TransformerState(post.deter, prior.sample(), prior.logits)

    def _observe_stepwise(self, embed, action, is_first, state, observed):
        state = self.initial(len(embed)) if state is None else state
        prev_action = torch.cat([torch.zeros_like(action[:, :1]), action[:, :-1]], 1)
        posts, priors = [], []
        for t in range(embed.shape[1]):
            state, prior = self.obs_step(state, prev_action[:, t], embed[:, t], is_first[:, t],
                                         observed[:, t])
            posts.append(state)
            priors.append(prior)
        return TransformerState.stack(posts, cache=True), TransformerState.stack(priors)

    def imagine(self, start, policy, horizon: int):
        """Dream ``horizon`` steps from ``start`` with ``policy(state) -> action``, through the
        cache. Returns states ``(N, H+1, ...)`` (the start first, no caches) and the actions
        ``(N, H+1, A)`` taken in each, as ``RSSM.imagine``."""
        state, states, actions = start, [], []
        for _ in range(horizon):
            states.append(TransformerState(state.deter, state.stoch, state.logits))
            actions.append(policy(state))
            state = self.img_step(state, actions[-1])
        states.append(TransformerState(state.deter, state.stoch, state.logits))
        actions.append(policy(state))
        return TransformerState.stack(states), torch.stack(actions, 1)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # A GRU core's weights would fail as a list of 40 missing keys; say what happened.
        if f"{prefix}gru.linear.weight" in state_dict:
            raise ValueError("these weights hold a GRU dynamics core (the RSSM's 'gru.*'), but "
                             "this model's core is the transformer; load weights saved with "
                             "dynamics='transformer', or build the model with dynamics='gru'")
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
