"""Latent planning: the cross-entropy method over imagined returns, acting in the real env.

Before any actor-critic exists, a world model can already act: at every real step, imagine many
action sequences from the current latent state, score each by the rewards the model predicts, and
execute the first action of the best ones [PlaNet]. The cross-entropy method (CEM) refines a
distribution over action sequences:

    for i in 1..iterations:
        sample `candidates` sequences a_{1:H} from the current distribution
        R = sum_t gamma^(t-1) * r_hat_t * prod_{k<t} c_hat_k       (imagined, all in one batch)
        refit the distribution to the `elites` sequences with the highest R

Discrete actions use an independent categorical per step (refit to the elites' action counts);
continuous actions a Normal per step and dimension, clipped to [-1, 1]. The planner keeps the
posterior state between real steps (``obs_step`` on each new frame), so it filters like the
world model did in training.

Its limits are the lesson of notebook 03: it must search at every step, and it sees only H steps
ahead; an actor-critic amortises the search and a critic carries value past the horizon.

References:
    [PlaNet] Hafner et al., "Learning Latent Dynamics for Planning from Pixels", arXiv:1811.04551.
    [CEM] Rubinstein, "The cross-entropy method for combinatorial optimization", 1999.

Introduced in: notebooks/02_rssm.ipynb
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces

from minidreamer.dreamer.world_model import WorldModel


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """CEM settings; PlaNet uses horizon 12, 1000 candidates, 100 elites, 10 iterations.

    Introduced in: notebooks/02_rssm.ipynb
    """

    horizon: int = 12  # H, imagined steps per candidate; [PlaNet] 12
    candidates: int = 256  # sequences imagined per iteration; [PlaNet] 1000
    elites: int = 32  # best sequences the distribution is refit to; [PlaNet] 100
    iterations: int = 4  # CEM refinements per real step; [PlaNet] 10
    discount: float = 0.99  # gamma inside the imagined return
    smoothing: float = 0.1  # discrete: mix this much uniform into the refit (keeps exploring)

    def __post_init__(self):
        if not 1 <= self.elites <= self.candidates:
            raise ValueError(f"PlannerConfig: need 1 <= elites <= candidates, got elites="
                             f"{self.elites}, candidates={self.candidates}")
        if self.horizon < 1 or self.iterations < 1:
            raise ValueError(f"PlannerConfig: horizon and iterations must be >= 1, got "
                             f"{self.horizon}, {self.iterations}")


class CEMPlanner:
    """Plans with a ``WorldModel`` and acts in a gymnasium env with a Discrete or Box action space.

    Introduced in: notebooks/02_rssm.ipynb
    """

    def __init__(self, model: WorldModel, config: PlannerConfig, action_space: spaces.Space):
        if not isinstance(action_space, (spaces.Discrete, spaces.Box)):
            raise ValueError(f"CEMPlanner plans over Discrete or Box actions, got {action_space}")
        self.model, self.config, self.action_space = model, config, action_space
        self.discrete = isinstance(action_space, spaces.Discrete)
        self.state, self.prev_action = None, None

    def to_model_action(self, action) -> torch.Tensor:
        """An env action as the world model's input: one-hot for Discrete, a float vector for Box.

        Shapes: ``(A,)``.
        """
        if self.discrete:
            return F.one_hot(torch.as_tensor(int(action)), self.model.action_size).float()
        return torch.as_tensor(np.asarray(action, np.float32)).reshape(self.model.action_size)

    @torch.no_grad()
    def observe(self, obs: np.ndarray, is_first: bool) -> None:
        """Fold a real frame into the planner's posterior state."""
        m = self.model
        x = m.preprocess(torch.as_tensor(obs)[None, None])  # (1, 1, *obs)
        embed = m.encoder(x)[:, 0]  # (1, E)
        if self.state is None or is_first:
            self.state = m.dynamics.initial(1)
            self.prev_action = torch.zeros(1, m.action_size)
        first = torch.tensor([bool(is_first)])
        self.state, _ = m.dynamics.obs_step(self.state, self.prev_action, embed, first)

    @torch.no_grad()
    def imagined_returns(self, actions: torch.Tensor) -> torch.Tensor:
        """Score action sequences from the current state by the model's predicted rewards.

        Shapes: actions ``(N, H, A)`` -> returns ``(N,)``.
        """
        m, c = self.model, self.config
        state = self.state.map(lambda x: x.expand(len(actions), *x.shape[1:]))
        ret = torch.zeros(len(actions))
        alive = torch.ones(len(actions))  # prod_{k<t} c_hat_k: the chance we are still playing
        for t in range(actions.shape[1]):
            state = m.dynamics.img_step(state, actions[:, t], sample=False)
            feat = state.features()  # (N, F)
            # R = sum_t gamma^(t-1) r_hat_t prod_{k<t} c_hat_k
            ret += c.discount**t * alive * m.reward(feat)
            alive = alive * m.cont(feat)
        return ret

    @torch.no_grad()
    def plan(self) -> torch.Tensor:
        """Run CEM from the current state; the first action of the refined distribution.

        Shapes: returns ``(A,)`` (one-hot for discrete actions).
        """
        c, A = self.config, self.model.action_size
        if self.discrete:
            probs = torch.full((c.horizon, A), 1.0 / A)  # (H, A)
        else:
            mean, std = torch.zeros(c.horizon, A), torch.ones(c.horizon, A)
        for _ in range(c.iterations):
            if self.discrete:
                idx = torch.multinomial(probs, c.candidates, replacement=True).T  # (N, H)
                actions = F.one_hot(idx, A).float()  # (N, H) -> (N, H, A)
            else:
                actions = (mean + std * torch.randn(c.candidates, c.horizon, A)).clamp(-1, 1)
            elite = actions[self.imagined_returns(actions).topk(c.elites).indices]  # (K, H, A)
            if self.discrete:
                probs = (1 - c.smoothing) * elite.mean(0) + c.smoothing / A
            else:
                mean, std = elite.mean(0), elite.std(0) + 1e-3
        if self.discrete:
            return F.one_hot(probs[0].argmax(), A).float()
        return mean[0]

    def act(self, obs: np.ndarray, is_first: bool):
        """Observe a frame, plan, and return an action in the env's own format.

        Introduced in: notebooks/02_rssm.ipynb
        """
        self.observe(obs, is_first)
        action = self.plan()
        self.prev_action = action[None]
        if self.discrete:
            return int(action.argmax())
        return action.numpy().astype(np.float32)
