"""C, the controller of World Models, and its evolution with CMA-ES.

C is deliberately tiny: one linear layer from what V and M know to the action [WM Sec. 2.3]:

    a_t = tanh(W [z_t, c_t, h_t] + b)        a_t in [-1, 1]

and Take Cover's three moves are read off that number with the paper's thresholds: below -1/3
strafe left, above +1/3 strafe right, else stay [WM code, doomreal.py]. All the intelligence sits
in V and M; C has a few hundred parameters, few enough for an evolution strategy.

**CMA-ES** [Hansen 2016] keeps a Gaussian over parameter vectors. Each generation it samples a
population, scores every candidate, and moves the mean and reshapes the covariance toward the
better ones. It needs no gradient, only a fitness per candidate: here the mean survival time over
several dreams. We use pycma (``cma``), which minimises, so we hand it negated returns.

References:
    [WM] Ha & Schmidhuber, "World Models", 2018, arXiv:1803.10122 (Sec. 2.3, 4.3).
    [CMA] Hansen, "The CMA Evolution Strategy: A Tutorial", 2016, arXiv:1604.00772.

Introduced in: notebooks/01_world_models.ipynb
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Callable

import numpy as np
import torch

THRESHOLD = 1 / 3  # [WM code] |a| > 0.3333 presses a move button
# VizDoom Take Cover's Discrete(3) actions (its gymnasium wrapper's button map): 0 none,
# 1 MOVE_RIGHT, 2 MOVE_LEFT. STAY, RIGHT, LEFT name them.
STAY, RIGHT, LEFT = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """What C sees and how CMA-ES searches for it.

    Introduced in: notebooks/01_world_models.ipynb
    """

    use_h: bool = True  # feed M's hidden state h (False: C sees z only, the ablation)
    use_c: bool = True  # feed M's cell state c as well; [WM code] feeds z, c and h
    popsize: int = 64  # candidates per generation; [WM] 64
    dreams: int = 16  # dreams per candidate; [WM] 16
    generations: int = 100  # [WM code] README: 200 are enough; its shipped run went to 2650
    sigma0: float = 0.1  # initial step size; [WM code] 0.1
    temperature: float = 1.25  # tau of the dream; [WM code] trains at 1.25
    max_steps: int = 2100  # a dream episode's cap, as the real game's [WM code]
    final_dreams: int = 512  # dreams that re-score the finalists to pick the one to keep

    def __post_init__(self):
        for name in ("popsize", "dreams", "generations", "max_steps", "final_dreams"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"ControllerConfig.{name} must be a positive int, got {value!r}")
        if self.popsize < 2:
            raise ValueError(f"ControllerConfig.popsize must be at least 2, got {self.popsize}")
        if not self.temperature >= 0:
            raise ValueError(f"ControllerConfig.temperature must be >= 0, got {self.temperature}")
        if self.use_c and not self.use_h:
            raise ValueError("ControllerConfig: use_c=True needs use_h=True (c without h)")


def input_size(config: ControllerConfig, z_size: int, hidden: int) -> int:
    """How many numbers C reads: Z, plus D for h, plus D for c.

    Introduced in: notebooks/01_world_models.ipynb
    """
    return z_size + hidden * (int(config.use_h) + int(config.use_c))


def controller_inputs(config: ControllerConfig, z: torch.Tensor, h: torch.Tensor,
                      c: torch.Tensor) -> torch.Tensor:
    """Concatenate what C is configured to see, in the paper's order ``[z, c, h]``.

    Shapes: ``z (N, Z)``, ``h, c (N, D) -> (N, input_size)``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    parts = [z] + ([c] if config.use_c else []) + ([h] if config.use_h else [])
    return torch.cat(parts, -1)


def linear_actions(params: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Each row of ``params`` is one controller ``[W, b]``: ``a = tanh(W x + b)`` per row.

    Shapes: ``params (N, I + 1)``, ``x (N, I) -> a (N,)``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    W, b = params[:, :-1], params[:, -1]  # (N, I), (N,)
    return torch.tanh((W * x).sum(-1) + b)


def to_discrete(a: torch.Tensor) -> torch.Tensor:
    """Map C's number in [-1, 1] to Take Cover's action index with the paper's thresholds.

    Introduced in: notebooks/01_world_models.ipynb
    """
    index = torch.full(a.shape, STAY, dtype=torch.long, device=a.device)
    index[a > THRESHOLD] = RIGHT
    index[a < -THRESHOLD] = LEFT
    return index


def _check_finite(scores: np.ndarray, gen: int):
    if not np.all(np.isfinite(scores)):
        raise FloatingPointError(
            f"CMA-ES generation {gen}: fitness is not finite for candidates "
            f"{np.flatnonzero(~np.isfinite(scores)).tolist()}; the dream model (M) probably "
            "produced NaN latents: retrain M with a lower learning rate or check its loss")


def _load_generations(path: str | None, shape: tuple[int, int]) -> dict:
    """The scores, first candidates and seconds of the generations a resumable ``evolve`` saved."""
    if path is None or not os.path.exists(path):
        return {"scores": [], "first": [], "seconds": []}
    with np.load(path) as f:  # a file written before "seconds" was saved: their time is unknown
        saved = {"scores": list(f["scores"]), "first": list(f["first"]),
                 "seconds": list(f["seconds"]) if "seconds" in f else [np.nan] * len(f["scores"])}
    if saved["scores"] and (saved["scores"][0].shape[0], saved["first"][0].shape[0]) != shape:
        raise ValueError(f"{path} holds a CMA-ES run of {saved['scores'][0].shape[0]} candidates "
                         f"x {saved['first'][0].shape[0]} parameters, not {shape[0]} x "
                         f"{shape[1]}; delete it to start again")
    return saved


@dataclasses.dataclass
class Evolution:
    """What ``evolve`` returns: the chosen parameters and the per-generation history.

    Introduced in: notebooks/01_world_models.ipynb
    """

    params: np.ndarray  # (I + 1,) the kept controller
    score: float  # its mean over ``final_dreams`` re-scoring dreams
    history: list[dict]  # per generation: best, mean, worst fitness, sigma
    seconds: float = float("nan")  # wall time of every generation (resumed ones too) + re-scoring


def evolve(fitness: Callable[[np.ndarray, int, int], np.ndarray], num_params: int,
           config: ControllerConfig, seed: int = 0, progress: bool = True,
           resume: str | None = None) -> Evolution:
    """CMA-ES over controller parameters; ``fitness(P x num_params, dreams, seed) -> (P,)``.

    Higher fitness is better (pycma minimises, so it is told ``-fitness``). After the last
    generation, the final CMA mean and the best candidate of each of the last generations are
    re-scored on ``final_dreams`` fresh dreams and the best of them is kept: a single lucky
    16-dream score does not pick the controller.

    ``resume``: a file where every generation's scores are saved as it ends. A run started
    again with the same file replays them (pycma, seeded, asks for the same candidates, and is
    told the saved scores without a dream) and goes on from the first generation not scored.

    Introduced in: notebooks/01_world_models.ipynb
    """
    import cma
    from tqdm.auto import trange

    es = cma.CMAEvolutionStrategy(np.zeros(num_params), config.sigma0,
                                  {"popsize": config.popsize, "seed": seed + 1, "verbose": -9})
    history, finalists = [], []
    saved = _load_generations(resume, (config.popsize, num_params))
    bar = trange(config.generations, desc="CMA-ES in the dream", disable=not progress)
    for gen in bar:
        t0 = time.time()
        candidates = np.asarray(es.ask())  # (P, num_params)
        if gen < len(saved["scores"]):
            scores = saved["scores"][gen]
            # Equal up to rounding: pycma's eigendecomposition differs in the last bits with
            # numpy's BLAS thread count (measured 3e-9 relative, 1 vs 2 threads); another run
            # (seed, sigma0, a changed fitness history) differs at order 1.
            first = saved["first"][gen]
            if np.abs(candidates[0] - first).max() > 1e-6 * np.abs(first).max():
                raise RuntimeError(f"{resume}: CMA-ES asked for other candidates than the saved "
                                   f"run at generation {gen}; delete the file to start again")
        else:
            scores = np.asarray(fitness(candidates, config.dreams, seed * 100_003 + gen))
            _check_finite(scores, gen)
            saved = {"scores": [*saved["scores"], scores],
                     "first": [*saved["first"], candidates[0]],
                     "seconds": [*saved["seconds"], time.time() - t0]}
            if resume is not None:
                np.savez(f"{resume}.tmp.npz", **saved)
                os.replace(f"{resume}.tmp.npz", resume)
        es.tell(list(candidates), list(-scores))
        history.append({"generation": gen, "best": float(scores.max()),
                        "mean": float(scores.mean()), "worst": float(scores.min()),
                        "sigma": float(es.sigma)})
        finalists = (finalists + [candidates[scores.argmax()]])[-4:]
        bar.set_postfix(best=f"{scores.max():.0f}", mean=f"{scores.mean():.0f}")
    finalists = np.stack(finalists + [es.mean])  # (F, num_params)
    t0 = time.time()
    final = np.asarray(fitness(finalists, config.final_dreams, seed * 100_003 + 99_991))
    keep = int(final.argmax())
    seconds = float(np.sum(saved["seconds"][:config.generations])) + time.time() - t0
    return Evolution(finalists[keep], float(final[keep]), history, seconds)
