"""Several processes training one agent: ``torch.distributed``, as ``torchrun`` starts it.

``torchrun --nproc-per-node N -m minidreamer train ...`` starts N copies of the command, its
*ranks*, and tells each its number through the environment (``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK``, ``MASTER_ADDR``). Data parallelism, the simplest way to use them:

* every rank steps its own envs into its own replay and samples its own batch;
* after each backward pass the gradients are **averaged over the ranks** (one all-reduce of all
  of a network's gradients, ``average_gradients``), before the gradient clip, so every rank
  takes the same optimiser step and the parameters stay identical. N ranks with batches b_1..b_N
  take the step one process takes on their union (the losses are means over the batch);
* what must agree across the batch, the return normaliser's percentiles, is computed on all
  ranks' returns (``gather``);
* rank 0 alone writes the run folder.

Without ``torchrun`` (no ``WORLD_SIZE`` in the environment) every function here is a no-op and
nothing changes. The backend is chosen by the device: ``nccl`` between GPUs, ``gloo`` on the CPU
(CPU-side messages, such as the stop flag and the replays written at a checkpoint, always go
through a ``gloo`` group). A CUDA rank uses the GPU ``LOCAL_RANK``.

This is the recipe of PyTorch's DistributedDataParallel with the all-reduce written out, so that
the update code stays the same function with or without ranks [DDP]; how to scale the batch and
the learning rate with N is in ``docs/studies/scaling.md``.

References:
    [DDP] Li et al., "PyTorch Distributed: Experiences on Accelerating Data Parallel Training",
          VLDB 2020, arXiv:2006.15704 (gradient averaging by all-reduce, identical replicas).

Introduced in: notebooks/03_dreamer.ipynb
"""

from __future__ import annotations

import datetime
import os
import signal
import threading

import torch
import torch.distributed as dist

_CPU_GROUP = None  # a gloo group for CPU-side messages when the main backend is nccl


def launched() -> bool:
    """Whether this process was started by ``torchrun`` (or another launcher) as one of several.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    return int(os.environ.get("WORLD_SIZE", "1")) > 1


def init(device: str | torch.device | None = None, wait_hours: float = 2.0) -> tuple[int, int]:
    """Join the launcher's process group, once; ``(rank, world size)``, ``(0, 1)`` without one.

    The backend: ``nccl`` where the device is CUDA (each rank on the GPU ``LOCAL_RANK``),
    ``gloo`` on the CPU. ``wait_hours``: how long a rank waits for the others at a collective
    before it gives up (rank 0 evaluates and writes checkpoints, or trains V and M, meanwhile).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    global _CPU_GROUP
    if not launched():
        return 0, 1
    if not dist.is_initialized():
        cuda = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu")).type
        cuda = cuda == "cuda"
        if cuda:
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
        dist.init_process_group("nccl" if cuda else "gloo",
                                timeout=datetime.timedelta(hours=wait_hours))
        _CPU_GROUP = dist.new_group(backend="gloo") if cuda else None
    return dist.get_rank(), dist.get_world_size()


def rank() -> int:
    """This process's rank, 0 without a process group.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    return dist.get_rank() if dist.is_initialized() else 0


def world() -> int:
    """How many ranks train together, 1 without a process group.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    return dist.get_world_size() if dist.is_initialized() else 1


def average_gradients(parameters) -> None:
    """Replace every gradient by its mean over the ranks: one all-reduce of them all, flattened.

    Call it between ``backward`` and the gradient clip. Parameters without a gradient are left
    out (the same ones on every rank: the ranks run the same code on same-shaped batches).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if world() == 1:
        return
    grads = [p.grad for p in parameters if p.grad is not None]
    if not grads:
        return
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat)
    flat /= world()
    for g, part in zip(grads, flat.split([g.numel() for g in grads])):
        g.copy_(part.view_as(g))


@torch.compiler.disable
def gather(x: torch.Tensor) -> torch.Tensor:
    """Every rank's ``x`` (the same shape on each), concatenated along the first dim in rank
    order; ``x`` itself with one rank.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if world() == 1:
        return x
    parts = [torch.empty_like(x) for _ in range(world())]
    dist.all_gather(parts, x.contiguous())
    return torch.cat(parts)


def broadcast_parameters(module: torch.nn.Module) -> None:
    """Copy rank 0's parameters and buffers to every rank (fresh networks start identical).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if world() == 1:
        return
    with torch.no_grad():
        for tensor in [*module.parameters(), *module.buffers()]:
            dist.broadcast(tensor, 0)


def any_rank(flag: bool) -> bool:
    """Whether ``flag`` is true on at least one rank (every rank must ask, at the same point).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if world() == 1:
        return flag
    t = torch.tensor([int(flag)])
    dist.all_reduce(t, op=dist.ReduceOp.MAX, group=_CPU_GROUP)
    return bool(t.item())


def gather_objects(obj) -> list | None:
    """Every rank's ``obj`` (anything picklable), as a list in rank order, on rank 0; None on
    the others. ``[obj]`` with one rank.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if world() == 1:
        return [obj]
    out = [None] * world() if rank() == 0 else None
    dist.gather_object(obj, out, dst=0, group=_CPU_GROUP)
    return out


def scatter_objects(objs: list | None):
    """Rank 0's ``objs[r]`` on rank r (``objs``: one per rank on rank 0, None elsewhere);
    ``objs[0]`` with one rank.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if world() == 1:
        return objs[0]
    out = [None]
    dist.scatter_object_list(out, objs if rank() == 0 else None, src=0, group=_CPU_GROUP)
    return out[0]


def on_main(fn):
    """``fn()`` run by rank 0 alone, its result on every rank; an error it raises is raised on
    every rank (so no rank waits for a rank that has stopped). ``fn()`` with one rank.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if world() == 1:
        return fn()
    result, error = None, None
    if rank() == 0:
        try:
            result = fn()
        except Exception as e:  # sent to the others, then raised everywhere
            error = e
    result, error = share((result, error))
    if error is not None:
        raise error
    return result


def share(obj, src: int = 0):
    """Rank ``src``'s ``obj`` on every rank (``obj`` itself with one rank).

    Introduced in: notebooks/03_dreamer.ipynb
    """
    if world() == 1:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=src, group=_CPU_GROUP)
    return box[0]


class StopFlag:
    """Ctrl-C and SIGTERM on any rank, turned into a flag the ranks agree on.

    An interrupt that raised at once would stop one rank in the middle of an all-reduce and
    leave the others waiting for it. Instead, while the flag is installed, SIGINT and SIGTERM set
    it; the loop asks ``requested()`` (all ranks, once an iteration), and every rank leaves at
    the same step, saving first. Use as a context manager; it puts the old handlers back.

    Introduced in: notebooks/03_dreamer.ipynb
    """

    def __init__(self):
        self.set, self.held = False, {}

    def _handler(self, signum, frame):
        self.set = True

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.held[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc):
        for sig, handler in self.held.items():
            signal.signal(sig, handler)
        return False

    def requested(self) -> bool:
        return any_rank(self.set)
