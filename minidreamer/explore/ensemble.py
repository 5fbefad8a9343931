"""Plan2Explore's intrinsic reward: go where an ensemble of one-step predictors disagrees.

K small networks each predict the next latent z_t (the posterior's one-hot sample, flattened)
from the model state h_t that the RSSM computed from the past and the action a_{t-1}. They are
trained on the same replayed posteriors and differ only in their random initialisation, so
where the data are plentiful they agree, and where the agent has seldom been they disagree.
Their disagreement, the standard deviation over members of their predictions averaged over
the outputs, is an estimate of what a visit there would teach the model [P2E Sec. 3]:

    r_t = mean_j std_k( f_k(h_t)_j )

It needs no reward from the env: the explorer's actor-critic (the Dreamer's, unchanged) learns
in imagination to maximise it, through ``WithReward``, a world model whose reward head is
replaced by a function of the dreamed states.

Where this departs from the reference code [P2E code]: its members read the features and the
action of step t-1 (``disag_action_cond``, ``disag_offset: 1``); ours read h_t, which the RSSM
computes from exactly those, so a dreamed state's reward is a function of that state alone,
as the world model's own reward head is. The reference scales the reward by a running mean of
its size that its settings switch off (``expl_reward_norm: momentum 1.0``); ours divides by it
(``RewardScale``), so that the return normaliser sees returns of order one whatever the
ensemble's scale: a disagreement of 0.01 a step would otherwise sit below the entropy bonus.

References:
    [P2E]      Sekar et al., "Planning to Explore via Self-Supervised World Models", ICML 2020,
               arXiv:2005.05960.
    [P2E code] the Plan2Explore of CASCADE's release (facebookresearch/cascade,
               dreamerv2/expl.py and configs.yaml: 10 members, MLP heads, Adam 3e-4, target
               ``stoch``).

Introduced in: notebooks/07_explore.ipynb
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from minidreamer.blocks.nn import MLP, OneHotFeatures


@dataclasses.dataclass(frozen=True)
class ExploreConfig:
    """The ensemble and the population of explorers ([P2E code] and [CASCADE] in the comments).

    Introduced in: notebooks/07_explore.ipynb
    """

    members: int = 10  # K; [P2E code] disag_models 10
    units: int = 400  # MLP width; [P2E code] expl_head 400
    layers: int = 4  # MLP hidden layers; [P2E code] expl_head 4
    lr: float = 3e-4  # Adam; [P2E code] expl_opt 3e-4
    population: int = 1  # N explorers; 1 is Plan2Explore
    cascade: float = 0.0  # alpha, the diversity term's weight; 0 is a naive population
    neighbours: int = 5  # k of the k-nearest-neighbour distance; [CASCADE code] cascade_k 5
    samples: int = 10  # final states kept per earlier explorer; [CASCADE code] cascade_sample 10
    uniform_start: bool = False  # explorers start as uniform random play (zero output layer)

    def __post_init__(self):
        if self.members < 2:
            raise ValueError(f"members={self.members!r}: a disagreement needs >= 2 members")
        if self.population < 1 or self.neighbours < 1 or self.samples < 1:
            raise ValueError(f"population, neighbours and samples must be >= 1, got "
                             f"{self.population}, {self.neighbours}, {self.samples}")
        if not 0 <= self.cascade <= 1:
            raise ValueError(f"cascade={self.cascade!r} must be in [0, 1] (a mixing weight)")


def deter_of(features, deter_size: int) -> torch.Tensor:
    """h of model features: ``OneHotFeatures.dense``, or the first ``deter_size`` columns.

    Introduced in: notebooks/07_explore.ipynb
    """
    if isinstance(features, OneHotFeatures):
        return features.dense
    return features[..., :deter_size]


class Ensemble(nn.Module):
    """K predictors of z_t from h_t, their training step and their disagreement.

    Introduced in: notebooks/07_explore.ipynb
    """

    def __init__(self, config: ExploreConfig, deter_size: int, target_size: int):
        super().__init__()
        self.deter_size = deter_size
        self.members = nn.ModuleList(MLP(deter_size, target_size, config.units, config.layers)
                                     for _ in range(config.members))
        self.opt = torch.optim.Adam(self.parameters(), config.lr, eps=1e-5)

    def predict(self, deter: torch.Tensor) -> torch.Tensor:
        """Every member's prediction. Shapes: ``(..., D) -> (K, ..., Z)``."""
        return torch.stack([member(deter.float()) for member in self.members])

    def disagreement(self, deter: torch.Tensor) -> torch.Tensor:
        """std over members, mean over outputs [P2E]. Shapes: ``(..., D) -> (...)``."""
        return self.predict(deter).std(0, unbiased=False).mean(-1)

    def update(self, deter: torch.Tensor, stoch: torch.Tensor) -> float:
        """One Adam step of every member towards the replayed posteriors' ``stoch``; the loss.

        Each member's loss is the squared error summed over outputs (the log-likelihood of a
        unit-variance Normal, [P2E code]'s ``dist: mse``), the members' losses summed.

        Shapes: deter ``(B, T, D)``, stoch ``(B, T, S, V)`` (or any ``(..., Z)`` after h's).
        """
        target = stoch.detach().float().flatten(deter.dim() - 1)  # (..., S, V) -> (..., Z)
        error = self.predict(deter.detach()) - target  # (K, ..., Z)
        loss = 0.5 * error.pow(2).sum(-1).mean(tuple(range(1, error.dim() - 1))).sum()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return float(loss.detach())


class RewardScale(nn.Module):
    """Divides a reward by an EMA of its mean size, so that it is of order one.

    Introduced in: notebooks/07_explore.ipynb
    """

    def __init__(self, decay: float = 0.99):
        super().__init__()
        self.decay = decay
        self.register_buffer("size", torch.zeros(()))
        self.register_buffer("seen", torch.zeros((), dtype=torch.bool))

    def forward(self, reward: torch.Tensor, update: bool = True) -> torch.Tensor:
        if update:
            size = reward.detach().abs().mean().float()
            new = torch.where(self.seen, self.decay * self.size + (1 - self.decay) * size, size)
            self.size.copy_(new)
            self.seen.fill_(True)
        return reward / self.size.clamp(min=1e-8)


class WithReward:
    """A world model whose reward is ``reward(features)``: what an explorer or a zero-shot task
    actor dreams in. The dynamics and the continue head are the world model's own.

    ``reward`` maps features ``(N, H+1, ...)`` (a tensor, or ``OneHotFeatures``) to ``(N, H+1)``,
    as ``WorldModel.reward`` does; ``ActorCritic`` reads its ``[:, 1:]``.

    Introduced in: notebooks/07_explore.ipynb
    """

    def __init__(self, world_model, reward):
        self.dynamics, self.cont, self.reward = world_model.dynamics, world_model.cont, reward
