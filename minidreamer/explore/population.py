"""A population of explorers, and CASCADE's cascading objective that makes them differ.

N explorers, each the Dreamer's actor-critic unchanged, learn in imagination from the same
replayed start states. With no diversity term (``cascade = 0``) each maximises Plan2Explore's
disagreement alone, and N explorers trained so tend to go to the same places: a naive
population. CASCADE [CASCADE Sec. 4] asks instead that explorer i's trajectories add
information *beyond those of explorers 1..i-1*: the population's objective is the information
gain of all their trajectories together, maximised greedily one explorer at a time, so each is
trained against the explorers before it (a cascade) and never against those after it.

Its practical form [CASCADE code]: explorer i's reward is

    r = (1 - alpha) * disagreement + alpha * diversity,

where the diversity is paid at a dream's last step and measures how far its final state lies
from the final states that the earlier explorers' dreams reached in the same update (h, the
RSSM's deterministic state, ``cascade_feat: deter``): the mean distance to its k nearest of
them (``get_dists``, k = 5), each earlier explorer contributing ``samples`` final states.
Where ours departs: the released code pays every dream of explorer i one number, the variance
of the pooled final states (its k-nearest-neighbour helper is there but unused); we pay each
dream its own distance, so that a discrete actor's REINFORCE can tell which dreams went
somewhere new. The first explorer has no one before it: its diversity is 0, and with
``cascade = 0`` every explorer is a Plan2Explore explorer.

References:
    [CASCADE]      Xu et al., "Learning General World Models in a Handful of Reward-Free
                   Deployments", NeurIPS 2022, arXiv:2210.12719.
    [CASCADE code] facebookresearch/cascade, dreamerv2/expl.py (``_intr_reward_incr``).

Introduced in: notebooks/07_explore.ipynb
"""

from __future__ import annotations

import torch
from torch import nn

from minidreamer.dreamer.actor_critic import ActorCritic
from minidreamer.explore.ensemble import (Ensemble, ExploreConfig, RewardScale, WithReward,
                                          deter_of)


def diversity(finals: torch.Tensor, earlier: torch.Tensor | None, k: int) -> torch.Tensor:
    """Each final state's mean distance to its ``k`` nearest ``earlier`` final states; 0 when
    there are none. Shapes: finals ``(N, D)``, earlier ``(P, D)`` -> ``(N,)``.

    Introduced in: notebooks/07_explore.ipynb
    """
    if earlier is None or len(earlier) == 0:
        return finals.new_zeros(len(finals))
    distances = torch.cdist(finals.float(), earlier.float())  # (N, P)
    return distances.topk(min(k, len(earlier)), -1, largest=False).values.mean(-1)


class Population(nn.Module):
    """The ensemble and N explorers; ``update`` trains them all on one replayed batch.

    Introduced in: notebooks/07_explore.ipynb
    """

    def __init__(self, config: ExploreConfig, actor_critic_config, feature_size: int,
                 action_size: int, discrete: bool, deter_size: int, stoch_size: int):
        super().__init__()
        self.config, self.deter_size = config, deter_size
        self.ensemble = Ensemble(config, deter_size, stoch_size)
        self.explorers = nn.ModuleList(
            ActorCritic(actor_critic_config, feature_size, action_size, discrete)
            for _ in range(config.population))
        if config.uniform_start:  # before any data, an explorer is random play
            for explorer in self.explorers:
                nn.init.zeros_(explorer.actor.net.net[-1].weight)
                nn.init.zeros_(explorer.actor.net.net[-1].bias)
        # each explorer's disagreement and diversity scaled to order one (ensemble.RewardScale)
        self.disagreement_scales = nn.ModuleList(RewardScale() for _ in self.explorers)
        self.diversity_scales = nn.ModuleList(RewardScale() for _ in self.explorers)

    def reward(self, i: int, earlier: torch.Tensor | None, finals: list):
        """Explorer ``i``'s reward function for ``WithReward``; it appends ``samples`` of its
        dreams' final h to ``finals``, the pool the explorers after it are measured against."""
        c = self.config

        def reward(features) -> torch.Tensor:  # (N, H+1, ...) -> (N, H+1)
            deter = deter_of(features, self.deter_size).float()  # (N, H+1, D)
            with torch.no_grad():
                r = (1 - c.cascade) * self.disagreement_scales[i](
                    self.ensemble.disagreement(deter))
                if c.cascade > 0:
                    last = diversity(deter[:, -1], earlier, c.neighbours)  # (N,)
                    if earlier is not None:  # the first explorer's 0 is no scale to learn
                        last = self.diversity_scales[i](last)
                    r[:, -1] += c.cascade * last
            pick = torch.randperm(len(deter), device=deter.device)[:c.samples]
            finals.append(deter[pick, -1].detach())
            return r

        return reward

    def update(self, world_model, start, start_cont: torch.Tensor, post,
               dtype: torch.dtype = torch.float32) -> dict[str, float]:
        """One ensemble step on the replayed posteriors ``post`` (B, T, ...), then one step of
        each explorer, in order, on dreams from ``start`` (the same posteriors, flattened)."""
        metrics = {"ensemble_loss": self.ensemble.update(post.deter, post.stoch)}
        finals: list[torch.Tensor] = []
        for i, explorer in enumerate(self.explorers):
            earlier = torch.cat(finals) if finals else None  # explorers 0..i-1, this update
            model = WithReward(world_model, self.reward(i, earlier, finals))
            out = explorer.update(model, start, start_cont, dtype)
            for key in ("return", "entropy", "imagined_reward"):
                metrics[f"explorer{i}_{key}"] = float(out[key])
        return metrics
