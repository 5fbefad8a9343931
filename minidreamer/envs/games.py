"""Three tiny pixel games, rendered with numpy, for agents that must learn in minutes on a CPU.

Each game keeps its state on a small logical grid and draws it onto a ``size x size`` grey image
with one precomputed fancy-indexing map, so a step costs a few microseconds. Observations are
``uint8`` arrays of shape ``(1, size, size)`` (channels first); ``render_mode="rgb_array"`` gives
the same frame as ``(size, size, 3)``. All randomness comes from ``self.np_random``, so the same
seed and the same actions give the same trajectory.

- ``CatchEnv``: a falling ball and a paddle; the grid height sets how long the agent must remember
  the ball's column once the frames black out (notebooks 00, 02, 03, 04).
- ``DodgeEnv``: survive falling projectiles, +1 a step; a tiny cousin of VizDoom Take Cover [WM].
- ``RoadEnv``: keep a car on a winding road with continuous steering, +1 a step on the road; a tiny
  cousin of the VISTA lane-following task used in [DwT].

``minidreamer.envs`` registers them as ``minidreamer/Catch-v0``, ``minidreamer/Dodge-v0`` and
``minidreamer/Road-v0``.

References:
    [WM]  Ha & Schmidhuber, "World Models", 2018, arXiv:1803.10122 (Take Cover).
    [DwT] Zeng et al., "Dreaming with Transformers", AAAI 2022 workshop (driving, sensor failures).

Introduced in: notebooks/00_start_here.ipynb
"""

import gymnasium
import numpy as np
from gymnasium import spaces

SIZES = (8, 16, 32, 64, 128, 256)  # allowed square image sizes (powers of two)


def check_size(size: int) -> int:
    """Return ``size`` if it is an allowed image size, else raise ValueError saying how to fix it.

    Introduced in: notebooks/00_start_here.ipynb
    """
    if not isinstance(size, (int, np.integer)) or isinstance(size, bool) or size not in SIZES:
        raise ValueError(f"size={size!r} is not allowed; use a power of two in {SIZES}, e.g. 32")
    return int(size)


def grid_index(rows: int, cols: int, size: int) -> np.ndarray:
    """Flat index map that upscales a ``(rows, cols)`` grid to ``(size, size)`` by fancy indexing.

    Cells need not be square: pixel ``(i, j)`` shows cell ``(i * rows // size, j * cols // size)``.

    Shapes: returns ``(size, size)`` int64 indices into ``grid.ravel()`` of length ``rows * cols``.

    Introduced in: notebooks/00_start_here.ipynb
    """
    r = np.arange(size) * rows // size  # (size,) cell row of each pixel row
    c = np.arange(size) * cols // size  # (size,) cell column of each pixel column
    return r[:, None] * cols + c[None, :]  # (size, 1) + (1, size) -> (size, size)


class PixelEnv(gymnasium.Env):
    """Shared plumbing of the tiny games: image observation space, ``render()``, the seed.

    A subclass sets ``action_space`` and implements ``_draw() -> (1, size, size) uint8``.

    Introduced in: notebooks/00_start_here.ipynb
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(self, size: int, render_mode: str | None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}; use None or 'rgb_array'")
        self.size = check_size(size)
        self.render_mode = render_mode
        self.observation_space = spaces.Box(0, 255, (1, self.size, self.size), np.uint8)

    def render(self) -> np.ndarray:
        """The current frame as an ``(H, W, 3)`` uint8 RGB image.

        Introduced in: notebooks/00_start_here.ipynb
        """
        return np.repeat(self._draw()[0][:, :, None], 3, axis=2)  # (H, W) -> (H, W, 3)

    def _discrete(self, action) -> int:
        # An invalid move is a bug in the caller; failing loudly beats silently clipping it.
        if not self.action_space.contains(action):
            raise ValueError(f"action={action!r} is not in Discrete(3): "
                             "use 0 left, 1 stay, 2 right")
        return int(action)


class CatchEnv(PixelEnv):
    """Catch a falling ball with a one-cell paddle; +1 if caught, -1 if missed, at the last step.

    The ball starts in the top row at a random column and falls one row a step; the paddle sits in
    the bottom row, centred, and moves with ``Discrete(3)``: 0 left, 1 stay, 2 right (stopped by
    the walls). An episode is exactly ``height - 1`` steps. Ball and paddle are 255, the rest 0.

    ``occluded=True`` hides the ball while it falls, as if behind a screen: it is drawn in the
    reset frame and in the last frame (where it lands, too late to act on), the paddle always.
    Notebook 04's memory task: the agent must remember the column it saw for ``height - 2``
    frames. ``info["ball_col"]`` always tells the truth, for plots.

    ``rows`` (default ``height``) draws the board in fewer rows than it has steps: the ball's row
    r is drawn in row ``r * (rows - 1) // (height - 1)``, so top and bottom stay where they are
    and a tall board (a long memory) keeps a ball as big as a short one's. At 32 pixels a board of
    height 33 drawn in its own rows has a ball one pixel tall, which the world models of notebook
    04 never learned to draw; with ``rows=9`` it is four pixels tall, as at height 9.

    Introduced in: notebooks/00_start_here.ipynb
    """

    def __init__(self, size: int = 32, height: int = 10, width: int = 5, render_mode=None,
                 occluded: bool = False, rows: int | None = None):
        super().__init__(size, render_mode)
        if height < 2 or width < 1:
            raise ValueError(f"height={height}, width={width}: need height >= 2 and width >= 1")
        rows = height if rows is None else rows
        if not isinstance(rows, (int, np.integer)) or not 2 <= rows <= height:
            raise ValueError(f"rows={rows!r}: the board is drawn in 2 .. height={height} rows")
        self.height, self.width, self.occluded = height, width, bool(occluded)
        self.rows = int(rows)
        self.action_space = spaces.Discrete(3)
        self._index = grid_index(self.rows, width, self.size)
        self.ball_row = self.ball_col = self.paddle_col = 0

    def _draw(self) -> np.ndarray:
        grid = np.zeros(self.rows * self.width, np.uint8)
        if not self.occluded or self.ball_row in (0, self.height - 1):
            row = self.ball_row * (self.rows - 1) // (self.height - 1)
            grid[row * self.width + self.ball_col] = 255
        grid[(self.rows - 1) * self.width + self.paddle_col] = 255
        return grid[self._index][None]  # (rows*cols,) -> (1, size, size)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.ball_row, self.ball_col = 0, int(self.np_random.integers(self.width))
        self.paddle_col = self.width // 2
        return self._draw(), {"ball_col": self.ball_col}

    def step(self, action):
        move = self._discrete(action) - 1  # -1 left, 0 stay, +1 right
        self.paddle_col = min(max(self.paddle_col + move, 0), self.width - 1)
        self.ball_row += 1
        terminated = self.ball_row == self.height - 1
        reward = (1.0 if self.paddle_col == self.ball_col else -1.0) if terminated else 0.0
        return self._draw(), reward, terminated, False, {"ball_col": self.ball_col}


class DodgeEnv(PixelEnv):
    """Dodge falling projectiles in the bottom row; +1 for every step survived.

    Each step: (1) the agent moves one column with ``Discrete(3)`` (0 left, 1 stay, 2 right);
    (2) every projectile falls one row and those below the grid vanish; (3) with probability
    ``spawn_prob`` a new one appears in the top row at a random column. The agent is hit, and the
    episode terminates, when after its move a projectile is in its cell or falls into it. Since
    projectiles move only down and the agent only sideways, nothing can pass through it. Survivors
    are truncated after ``max_steps``. Agent 255, projectiles 160, background 0.

    Introduced in: notebooks/00_start_here.ipynb
    """

    def __init__(self, size: int = 32, height: int = 8, width: int = 8, spawn_prob: float = 0.5,
                 max_steps: int = 200, render_mode=None):
        super().__init__(size, render_mode)
        if not 0.0 <= spawn_prob <= 1.0:
            raise ValueError(f"spawn_prob={spawn_prob} must lie in [0, 1]")
        self.height, self.width = height, width
        self.spawn_prob, self.max_steps = spawn_prob, max_steps
        self.action_space = spaces.Discrete(3)
        self._index = grid_index(height, width, self.size)
        self.projectiles = np.zeros((height, width), bool)  # (rows, cols) occupancy
        self.agent_col = self.t = 0

    def _draw(self) -> np.ndarray:
        grid = self.projectiles.ravel() * np.uint8(160)  # (rows*cols,) uint8
        grid[(self.height - 1) * self.width + self.agent_col] = 255
        return grid[self._index][None]  # (rows*cols,) -> (1, size, size)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.projectiles[:] = False
        self.agent_col, self.t = self.width // 2, 0
        return self._draw(), {}

    def step(self, action):
        move = self._discrete(action) - 1
        col = self.agent_col = min(max(self.agent_col + move, 0), self.width - 1)
        p = self.projectiles
        hit = bool(p[-1, col] or p[-2, col])  # already in the agent's cell, or falling into it
        p[1:] = p[:-1].copy()  # fall one row; the bottom row drops off the grid
        p[0] = False
        if self.np_random.random() < self.spawn_prob:
            p[0, self.np_random.integers(self.width)] = True
        self.t += 1
        truncated = not hit and self.t >= self.max_steps
        return self._draw(), 0.0 if hit else 1.0, hit, truncated, {}


class RoadEnv(PixelEnv):
    """Keep a car on a winding road seen from above; +1 a step on the road, leaving it ends it.

    Positions are fractions of the frame width. The road centre along the track is a sum of three
    sinusoids with random periods (40-120 rows), phases and amplitudes, drawn at reset; its slope
    stays below ``steer_speed`` so a good driver can always follow it. The view shows
    ``view_rows`` track rows and scrolls one row a step; the car sits in the second row from the
    bottom. Steering ``Box(-1, 1, (1,))`` moves the car by ``steer * steer_speed`` a step. Road 100,
    car 255, off-road 0. Columns are drawn at full resolution so small steering moves are visible.

    Introduced in: notebooks/00_start_here.ipynb
    """

    CAR_ROW = 1  # car's track row, counted from the bottom of the view

    def __init__(self, size: int = 32, view_rows: int = 16, half_width: float = 0.15,
                 steer_speed: float = 0.08, max_steps: int = 500, render_mode=None):
        super().__init__(size, render_mode)
        self.view_rows, self.half_width = view_rows, half_width
        self.steer_speed, self.max_steps = steer_speed, max_steps
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._rows = (view_rows - 1) - np.arange(self.size) * view_rows // self.size  # top = ahead
        car_pixels = np.flatnonzero(self._rows == self.CAR_ROW)  # pixel rows showing the car
        self._car_rows = slice(car_pixels[0], car_pixels[-1] + 1)
        self._car_half = round(0.04 * self.size)  # car half-width in pixels (0 = one pixel)
        self.track = np.full(max_steps + view_rows + 1, 0.5)  # road centre per track row
        self.car_x, self.t = 0.5, 0

    def _new_track(self) -> np.ndarray:
        rng = self.np_random
        y = np.arange(self.max_steps + self.view_rows + 1)
        omega = 2 * np.pi / rng.uniform(40, 120, 3)  # (3,) rad per row
        amp = rng.dirichlet(np.ones(3)) * (0.45 - self.half_width)  # keeps the road in frame
        # NOTE: max slope = sum(amp * omega) <= 0.3 * 2pi/40 ~ 0.047 < steer_speed by default.
        return 0.5 + (amp * np.sin(y[:, None] * omega + rng.uniform(0, 2 * np.pi, 3))).sum(1)

    def _draw_road(self) -> np.ndarray:
        # Drawn once per episode, so a step only gathers its view's rows: 2 us instead of 20.
        xs = (np.arange(self.size) + 0.5) / self.size  # (size,) pixel-column centres
        road = np.abs(xs[None, :] - self.track[:, None]) < self.half_width  # (track, size)
        return road * np.uint8(100)

    def _draw(self) -> np.ndarray:
        img = self._road[self.t + self._rows]  # (track, size) -> (size, size); top = ahead
        col = min(int(self.car_x * self.size), self.size - 1)
        img[self._car_rows, max(col - self._car_half, 0):col + self._car_half + 1] = 255
        return img[None]  # (size, size) -> (1, size, size)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.track, self.t = self._new_track(), 0
        self._road = self._draw_road()
        self.car_x = float(self.track[self.CAR_ROW])
        return self._draw(), {"car_x": self.car_x}

    def step(self, action):
        steer = np.asarray(action, dtype=np.float64)
        if steer.size != 1 or not (-1.0 <= steer.item() <= 1.0):  # NaN fails the comparison too
            raise ValueError(f"action={action!r} is outside Box(-1, 1, (1,)): steer in [-1, 1]")
        self.car_x = min(max(self.car_x + steer.item() * self.steer_speed, 0.0), 1.0)
        self.t += 1
        on_road = abs(self.car_x - self.track[self.t + self.CAR_ROW]) < self.half_width
        truncated = on_road and self.t >= self.max_steps
        return self._draw(), float(on_road), not on_road, truncated, {"car_x": self.car_x}
