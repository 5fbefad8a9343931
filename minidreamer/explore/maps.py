"""Pictures of the four-rooms world: visits, the ensemble's disagreement and paths on its map.

Each function returns a matplotlib figure, as ``viz`` does; values are ``(8, 8)`` arrays over the
grid's cells, NaN on the walls, which are drawn grey. The four task targets are marked with the
first letters of their names.

Introduced in: notebooks/07_explore.ipynb
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import torch

from minidreamer.envs.spaces import encode_action
from minidreamer.explore import rooms

LABELS = {name: "".join(w[0].upper() for w in name.split("-")) for name in rooms.TARGETS}


def visits(paths: list[list[np.ndarray]]) -> np.ndarray:
    """How many frames showed the agent on each cell, over ``deploy``'s paths. ``(8, 8)``.

    Introduced in: notebooks/07_explore.ipynb
    """
    counts = np.zeros((rooms.CELLS, rooms.CELLS))
    for episode in (e for explorer in paths for e in explorer):
        np.add.at(counts, (episode[:, 0], episode[:, 1]), 1)
    counts[rooms.wall_map()] = np.nan
    return counts


@torch.no_grad()
def disagreement_map(agent, population) -> np.ndarray:
    """The ensemble's disagreement about each free cell, one step ahead: from a free neighbour's
    frame, the model steps into the cell with the action that leads there, and the ensemble
    predicts that step's latent from h. ``(8, 8)``, NaN on the walls.

    Introduced in: notebooks/07_explore.ipynb
    """
    wm, env, out = agent.world_model, rooms.FourRooms(), np.full((rooms.CELLS,) * 2, np.nan)
    free = set(rooms.free_cells())
    for cell in free:
        values = []
        for action, move in enumerate(rooms.MOVES):
            neighbour = (cell[0] - move[0], cell[1] - move[1])
            if neighbour not in free:
                continue
            frame, _ = env.reset(options={"start": neighbour})
            obs = torch.as_tensor(frame.transpose(2, 0, 1)[None, None], device=agent.device)
            embed = wm.encoder(wm.preprocess(obs))
            post, _ = wm.dynamics.observe(embed, torch.zeros(1, 1, 4, device=agent.device),
                                          torch.ones(1, 1, dtype=torch.bool,
                                                     device=agent.device))
            a = torch.as_tensor(encode_action(env.action_space, action), device=agent.device)
            state = wm.dynamics.img_step(post.map(lambda x: x[:, -1]), a[None])
            values.append(float(population.ensemble.disagreement(state.deter)))
        out[cell] = np.mean(values)
    return out


def _draw(ax, values: np.ndarray, title: str, cmap: str = "viridis"):
    walls = rooms.wall_map()
    ax.imshow(np.where(walls, 0.5, np.nan), cmap="gray", vmin=0, vmax=1)
    image = ax.imshow(values, cmap=cmap)
    for name, (row, col) in rooms.TARGETS.items():
        ax.text(col, row, LABELS[name], ha="center", va="center", color="white", fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=9)
    return image


def draw_maps(maps: dict[str, np.ndarray], suptitle: str, cmap: str = "viridis"):
    """Several maps side by side, each with its own colour bar.

    Introduced in: notebooks/07_explore.ipynb
    """
    fig, axes = plt.subplots(1, len(maps), figsize=(2.6 * len(maps), 2.6), squeeze=False)
    for ax, (title, values) in zip(axes[0], maps.items()):
        fig.colorbar(_draw(ax, values, title, cmap), ax=ax, fraction=0.046, pad=0.04)
    fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    return fig


def draw_paths(paths: list[list[np.ndarray]], suptitle: str, episodes: int = 5):
    """The first ``episodes`` episodes of each explorer (``deploy``'s paths) as lines on the
    map, one panel each, slightly jittered so that paths along the same cells stay apart.

    Introduced in: notebooks/07_explore.ipynb
    """
    fig, axes = plt.subplots(1, len(paths), figsize=(2.4 * len(paths), 2.6), squeeze=False)
    rng, floor = np.random.default_rng(0), np.where(rooms.wall_map(), np.nan, 0.0)
    for i, (ax, explorer) in enumerate(zip(axes[0], paths)):
        _draw(ax, floor, f"explorer {i + 1}" if len(paths) > 1 else "random play", "Greys")
        for episode in explorer[:episodes]:
            dy, dx = rng.normal(0, 0.08, 2)
            ax.plot(episode[:, 1] + dx, episode[:, 0] + dy, lw=1.2, alpha=0.8)
    fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    return fig
