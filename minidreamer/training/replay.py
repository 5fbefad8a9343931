"""Replay: the agent's memory of what it saw, sampled as fixed-length segments.

A world model learns from sequences, so the replay keeps steps *in order*. Each environment of a
vectorised collector writes into its own **stream**, a ring buffer of consecutive steps; episodes
follow one another in a stream, the first step of each flagged ``is_first``. Sampling draws
``B`` segments of ``T`` consecutive steps:

* **uniform** (DreamerV3's default): every stored step is equally likely to start a segment, so
  segments may cross an episode boundary; the model resets its state where ``is_first`` is set.
* **from episode starts** (a variant of the Pacman study): segments begin only at an episode's
  first step, which the study found starves the model of mid-episode situations.
* **including evaluation episodes** (the study's other variant): evaluation episodes are stored in
  a stream of their own and replayed like the rest; by default they are not stored at all.

Memory is bounded: ``capacity`` steps in all, split evenly between the streams; the oldest steps
of a full stream are overwritten first. Images are stored as ``uint8`` (one byte per pixel), so
100,000 steps of 1x32x32 frames take 100 MB; ``nbytes`` says what a buffer holds.

Shapes: ``add`` takes one step per stream, each field ``(streams, ...)``; ``sample`` returns each
field as ``(B, T, ...)``, plus ``stream`` ``(B,)`` and ``start`` ``(B,)`` saying where it came from.

References:
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104v1
          (uniform replay of fixed-length chunks; ``is_first`` resets).
    [Pacman] Worajitwannakul, Prajapati, Worajitwannakul and Hossain, "RL Project Group 5:
             Pacman", University of Bath (DreamerV3 on Atari Pacman): replay variants, Sec. 4.

Introduced in: notebooks/00_start_here.ipynb
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """How much the replay keeps and how it samples.

    Introduced in: notebooks/00_start_here.ipynb
    """

    capacity: int = 100_000  # steps kept in all streams together; DV3 keeps 1e6
    from_episode_starts: bool = False  # [Pacman] segments start only at is_first steps
    include_eval: bool = False  # [Pacman] evaluation episodes are stored and replayed too

    def __post_init__(self):
        if not isinstance(self.capacity, int) or self.capacity < 1:
            raise ValueError(f"ReplayConfig.capacity must be a positive int, got {self.capacity!r}")


class Replay:
    """Ring buffers of consecutive steps, one per collecting env, sampled as ``(B, T)`` segments.

    ``streams`` is the number of envs that add a step at a time (the width of a vector env).

    Introduced in: notebooks/00_start_here.ipynb
    """

    def __init__(self, config: ReplayConfig = ReplayConfig(), streams: int = 1):
        if not isinstance(streams, int) or streams < 1:
            raise ValueError(f"streams must be a positive int, got {streams!r}")
        self.config = config
        self.streams = streams
        total = streams + (1 if config.include_eval else 0)  # the eval stream comes last
        self.stream_capacity = config.capacity // total
        if self.stream_capacity < 1:
            raise ValueError(f"capacity {config.capacity} is less than one step per stream "
                             f"({total} streams)")
        self.data: dict[str, np.ndarray] = {}  # field -> (streams, stream_capacity, ...)
        self.head = np.zeros(total, np.int64)  # next write position of each stream
        self.filled = np.zeros(total, np.int64)  # steps stored in each stream
        self._starts_cache: tuple[int, list[np.ndarray]] | None = None
        self._version = 0  # bumped on every write, so cached episode starts know they're stale

    def __len__(self) -> int:
        return int(self.filled.sum())

    @property
    def nbytes(self) -> int:
        """Bytes allocated for all fields (allocated on the first ``add``)."""
        return sum(a.nbytes for a in self.data.values())

    def _allocate(self, step: dict[str, np.ndarray]):
        total = len(self.head)
        for key, value in step.items():
            value = np.asarray(value)
            self.data[key] = np.zeros((total, self.stream_capacity, *value.shape[1:]), value.dtype)

    def _write(self, rows: slice, step: dict[str, np.ndarray]):
        if not self.data:
            self._allocate(step)
        if set(step) != set(self.data):
            raise ValueError(f"replay fields are {sorted(self.data)}, got {sorted(step)}")
        count = rows.stop - rows.start
        idx = np.arange(rows.start, rows.stop)  # pairs (stream, head[stream]), not a cross product
        for key, value in step.items():
            value = np.asarray(value)
            if value.shape != (count, *self.data[key].shape[2:]):
                expected = (count, *self.data[key].shape[2:])
                raise ValueError(f"field {key!r}: expected shape {expected} (one row per stream), "
                                 f"got {value.shape}")
            self.data[key][idx, self.head[idx]] = value
        self.head[rows] = (self.head[rows] + 1) % self.stream_capacity
        self.filled[rows] = np.minimum(self.filled[rows] + 1, self.stream_capacity)
        self._version += 1

    def add(self, **step: np.ndarray) -> None:
        """Append one step to every training stream; each field has shape ``(streams, ...)``.

        Introduced in: notebooks/00_start_here.ipynb
        """
        self._write(slice(0, self.streams), step)

    def add_eval(self, **step: np.ndarray) -> bool:
        """Append one evaluation step (fields ``(1, ...)``) if the config replays them.

        Returns whether the step was stored: with ``include_eval=False`` (the default, as in
        DreamerV3) evaluation episodes are only scored, never replayed.

        Introduced in: notebooks/00_start_here.ipynb
        """
        if not self.config.include_eval:
            return False
        self._write(slice(self.streams, self.streams + 1), step)
        return True

    def _age(self, stream: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """How many steps were written to ``stream`` before position ``pos`` (0 = oldest kept)."""
        full = self.filled[stream] == self.stream_capacity
        return np.where(full, (pos - self.head[stream]) % self.stream_capacity, pos)

    def _episode_starts(self, seq_len: int) -> list[np.ndarray]:
        """Per stream, the positions of ``is_first`` steps with ``seq_len`` steps after them."""
        if self._starts_cache is None or self._starts_cache[0] != self._version:
            if "is_first" not in self.data:
                raise ValueError("sampling from episode starts needs an 'is_first' field")
            firsts = [np.flatnonzero(f[:n]) if n < self.stream_capacity else np.flatnonzero(f)
                      for f, n in zip(self.data["is_first"], self.filled)]
            self._starts_cache = (self._version, firsts)
        starts = []
        for s, pos in enumerate(self._starts_cache[1]):
            age = self._age(np.full(len(pos), s), pos)
            starts.append(pos[age <= self.filled[s] - seq_len])
        return starts

    def _not_enough(self, seq_len: int, what: str) -> ValueError:
        longest = int(self.filled.max()) if len(self.filled) else 0
        return ValueError(
            f"the replay holds {len(self)} steps (at most {longest} in one stream), too few to "
            f"sample {what}: each stream needs at least {seq_len} consecutive steps. Collect "
            f"about {max(seq_len - longest, 1) * self.streams} more env steps before sampling."
        )

    def sample(self, batch_size: int, seq_len: int,
               rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
        """``batch_size`` segments of ``seq_len`` consecutive steps, as the config says.

        Shapes: every field ``(B, T, ...)``; ``stream`` and ``start`` ``(B,)``.

        Introduced in: notebooks/00_start_here.ipynb
        """
        if not self.data:
            raise self._not_enough(seq_len, "anything")
        rng = np.random.default_rng() if rng is None else rng
        if self.config.from_episode_starts:
            stream, start = self._draw_episode_starts(batch_size, seq_len, rng)
        else:
            stream, start = self._draw_uniform(batch_size, seq_len, rng)
        idx = (start[:, None] + np.arange(seq_len)) % self.stream_capacity  # (B, T)
        batch = {key: value[stream[:, None], idx] for key, value in self.data.items()}
        batch["stream"], batch["start"] = stream, start
        return batch

    def _draw_uniform(self, batch_size, seq_len, rng):
        # Every window of seq_len steps that lies inside one stream is equally likely.
        windows = np.maximum(self.filled - seq_len + 1, 0)  # valid starts per stream
        if windows.sum() == 0:
            raise self._not_enough(seq_len, f"{batch_size} segments")
        u = rng.integers(windows.sum(), size=batch_size)
        stream = np.searchsorted(np.cumsum(windows), u, side="right")
        age = u - (np.cumsum(windows) - windows)[stream]  # 0 = the oldest window
        full = self.filled[stream] == self.stream_capacity
        start = np.where(full, (self.head[stream] + age) % self.stream_capacity, age)
        return stream, start

    def _draw_episode_starts(self, batch_size, seq_len, rng):
        starts = self._episode_starts(seq_len)
        stream = np.concatenate([np.full(len(p), s) for s, p in enumerate(starts)])
        if len(stream) == 0:
            raise self._not_enough(seq_len, "segments from episode starts")
        pick = rng.integers(len(stream), size=batch_size)
        return stream[pick], np.concatenate(starts)[pick]

    def save(self, path: str) -> None:
        """Write the buffer to ``path`` (a ``.npz``) atomically: a temp file, then a rename.

        Introduced in: notebooks/00_start_here.ipynb
        """
        tmp = f"{path}.tmp"
        with open(tmp, "wb") as f:
            self.write(f)
        os.replace(tmp, path)

    def write(self, f) -> None:
        """Write the buffer as ``.npz`` into an open binary file ``f`` (``save`` names a path).

        Introduced in: notebooks/00_start_here.ipynb
        """
        # the filled prefix of each stream only (a ring buffer fills from 0): a run's first
        # checkpoint of 64x64 RGB frames is 20k steps, not the 100k steps of zeros of its capacity
        n = int(self.filled.max()) if len(self.filled) else 0
        fields = {f"data_{k}": v[:, :n] for k, v in self.data.items()}
        np.savez(f, head=self.head, filled=self.filled, streams=self.streams,
                 capacity=self.config.capacity, **fields)

    def load(self, path, name: str | None = None) -> None:
        """Restore a buffer written by ``save`` (``path``: a path or an open binary file, then
        ``name`` says what it is in errors); refuses one made with other sizes.

        Introduced in: notebooks/00_start_here.ipynb
        """
        name = path if name is None else name
        with np.load(path, allow_pickle=False) as f:
            saved = (int(f["streams"]), int(f["capacity"]), len(f["head"]))
            mine = (self.streams, self.config.capacity, len(self.head))
            if saved != mine:
                raise ValueError(f"{name} holds a replay with (streams, capacity, streams incl. "
                                 f"eval) = {saved}; this one has {mine}")
            self.head, self.filled = f["head"].copy(), f["filled"].copy()
            self.data = {}
            for key in (k for k in f.files if k.startswith("data_")):
                saved = f[key]  # (streams, filled prefix, ...); older files: all of it
                self.data[key[5:]] = np.zeros((saved.shape[0], self.stream_capacity,
                                               *saved.shape[2:]), saved.dtype)
                self.data[key[5:]][:, :saved.shape[1]] = saved
        self._version += 1
