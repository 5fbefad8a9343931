"""Four rooms and four tasks: one world, rewards that differ, for exploring without a reward.

``minidreamer/FourRooms-v0`` is an 8 x 8 grid drawn 4 pixels a cell (32 x 32 x 3, channels
last): four rooms behind a cross of walls, each wall arm with one doorway. The agent (blue)
always starts in the top-left corner and has four moves (up, down, left, right; a move into a
wall or the border stays put). The env itself pays nothing: it is the world the explorers learn.

A **task** is a target cell, one in each room (``TARGETS``); its reward is 1 on every step that
ends on the target, 0 elsewhere, so a task's return over an episode of ``T = 32`` steps is the
number of steps spent there. The four tasks share every frame and every transition and differ
only in reward, the setting of CASCADE's zero-shot evaluation [CASCADE Sec. 2]. Nothing in the
frame shows a target: a task's reward is a function of where the agent is (``task_reward``), so
data collected without any reward can be labelled afterwards, for any task. Each task is also
registered as an env of its own, ``FourRooms-<task>-v0``, for an agent trained on its reward.

A random walk of 32 steps often passes a doorway into one of the near rooms, but it does not
get to the far corner (in none of 200 episodes): within notebook 07's budget random play covers
most of the near rooms, and what a directed explorer can add is the far one.

References:
    [CASCADE] Xu et al., "Learning General World Models in a Handful of Reward-Free
              Deployments", NeurIPS 2022, arXiv:2210.12719.
    [Sutton]  Sutton, Precup & Singh, "Between MDPs and semi-MDPs", 1999 (the four-rooms grid).

Introduced in: notebooks/07_explore.ipynb
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

CELLS, CELL_PX, MAX_STEPS = 8, 4, 32
WALL = 3  # the row and the column of the cross of walls
DOORS = ((WALL, 1), (WALL, 5), (1, WALL), (5, WALL))  # one doorway in each arm
START = (0, 0)
TARGETS = {"top-left": (2, 2), "top-right": (0, 7), "bottom-left": (7, 0), "bottom-right": (7, 7)}
MOVES = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])  # up, down, left, right as (row, column)
FLOOR, WALL_RGB, AGENT_RGB = (20, 20, 30), (120, 120, 120), (60, 120, 255)


def wall_map() -> np.ndarray:
    """``bool (CELLS, CELLS)``: True where a wall is.

    Introduced in: notebooks/07_explore.ipynb
    """
    walls = np.zeros((CELLS, CELLS), bool)
    walls[WALL, :] = walls[:, WALL] = True
    for door in DOORS:
        walls[door] = False
    return walls


def free_cells() -> list[tuple[int, int]]:
    """Every cell the agent can stand on (53 of 64).

    Introduced in: notebooks/07_explore.ipynb
    """
    return [tuple(int(i) for i in cell) for cell in np.argwhere(~wall_map())]


def cell_of(frames: np.ndarray) -> np.ndarray:
    """The agent's cell ``(row, column)`` in each frame: ``uint8 (..., 32, 32, 3) -> int (..., 2)``.

    Read off the pixels (the agent is the only blue cell), so it works on replayed frames;
    channels-first frames ``(..., 3, 32, 32)``, as the agent stores them, are read too.

    Introduced in: notebooks/07_explore.ipynb
    """
    frames = np.asarray(frames)
    if frames.shape[-1] != 3 and frames.shape[-3] == 3:
        frames = np.moveaxis(frames, -3, -1)
    blue = frames[..., 2].astype(np.int16) - frames[..., 0] > 100  # (..., H, W)
    cells = blue.reshape(*blue.shape[:-2], CELLS, CELL_PX, CELLS, CELL_PX).sum((-3, -1))
    flat = cells.reshape(*cells.shape[:-2], -1).argmax(-1)
    return np.stack(np.divmod(flat, CELLS), -1)


def task_reward(frames: np.ndarray, task: str) -> np.ndarray:
    """Task ``task``'s reward for arriving in each frame: 1.0 on the target cell, else 0.0.

    Introduced in: notebooks/07_explore.ipynb
    """
    if task not in TARGETS:
        raise ValueError(f"task {task!r} is not one of {list(TARGETS)}")
    return (cell_of(frames) == np.array(TARGETS[task])).all(-1).astype(np.float32)


class FourRooms(gymnasium.Env):
    """The four-rooms world; ``task`` None pays nothing, a task name pays ``task_reward``.

    ``reset(options={"start": (row, column)})`` starts elsewhere than the corner: the held-out
    trajectories that test a world model everywhere start from every free cell.

    Introduced in: notebooks/07_explore.ipynb
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 8}

    def __init__(self, task: str | None = None, max_steps: int = MAX_STEPS,
                 render_mode: str | None = None):
        if task is not None and task not in TARGETS:
            raise ValueError(f"task {task!r} is not one of {list(TARGETS)} (or None: no reward)")
        if max_steps < 1:
            raise ValueError(f"max_steps={max_steps!r} must be >= 1")
        self.task, self.max_steps, self.render_mode = task, max_steps, render_mode
        self.walls = wall_map()
        side = CELLS * CELL_PX
        self.observation_space = spaces.Box(0, 255, (side, side, 3), np.uint8)
        self.action_space = spaces.Discrete(4)

    def _frame(self) -> np.ndarray:
        grid = np.where(self.walls[..., None], WALL_RGB, FLOOR).astype(np.uint8)  # (8, 8, 3)
        grid[tuple(self.agent)] = AGENT_RGB
        return grid.repeat(CELL_PX, 0).repeat(CELL_PX, 1)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        start = (options or {}).get("start", START)
        if tuple(start) not in free_cells():
            raise ValueError(f"start {start!r} is not a free cell (row, column) of the grid")
        self.agent, self.t = np.array(start), 0
        return self._frame(), {}

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        self.t += 1
        cell = np.clip(self.agent + MOVES[int(action)], 0, CELLS - 1)
        if not self.walls[tuple(cell)]:
            self.agent = cell
        frame = self._frame()
        reward = 0.0 if self.task is None else float(task_reward(frame, self.task))
        return frame, reward, False, self.t >= self.max_steps, {"cell": tuple(self.agent)}

    def render(self):
        return self._frame()


# the world, and each task as an env of its own (what a task-trained agent learns on)
for _id, _task in [("FourRooms-v0", None)] + [(f"FourRooms-{t}-v0", t) for t in TARGETS]:
    if _id not in gymnasium.registry:  # re-importing (autoreload) must not re-register
        gymnasium.register(_id, entry_point=FourRooms, kwargs={"task": _task})
