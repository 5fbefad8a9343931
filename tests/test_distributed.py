"""Training on several ranks (``torch.distributed``, gloo on the CPU), under the tiny preset.

Two processes started by ``torch.multiprocessing`` with the variables ``torchrun`` would set, so
no ``torchrun`` is needed: the ranks' parameters stay identical, a two-rank update on batches b1,
b2 is the one-process update on b1 + b2, rank 0 alone writes the run folder, a stopped run
resumes (with the same number of ranks; another is refused).
"""

import json
import os
import signal
import socket
import sys
import threading

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from minidreamer import distributed
from minidreamer.dreamer.returns import ReturnNorm
from minidreamer.envs.make import make_env
from minidreamer.run_folder import setup_run
from minidreamer.training.collect import collect
from minidreamer.training.loop import read_metrics, train_agent
from minidreamer.training.replay import Replay

ENV = "minidreamer/Catch-v0"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _entry(rank, world, port, fn, args):
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port),
                      MINIDREAMER_PRECISION="float32", MINIDREAMER_DEVICE="cpu")
    torch.set_num_threads(1)
    distributed.init("cpu")
    try:
        fn(rank, *args)
    finally:
        torch.distributed.destroy_process_group()


def run_ranks(fn, *args, world=2):
    """``fn(rank, *args)`` in ``world`` processes joined into one gloo group."""
    mp.start_processes(_entry, args=(world, _free_port(), fn, args), nprocs=world,
                       join=True, start_method="spawn")


def _no_noise():
    """Every categorical sample from u = 0.5 (``sample_straight_through`` draws one uniform
    per sample): the update is a function of the batch alone, the same in any process."""
    torch.rand_like = lambda x, **kw: torch.full_like(x, 0.5, **kw)


def _agent(seed=0):
    torch.manual_seed(seed)
    return setup_run(ENV, "tiny", device="cpu")


def _batches(k=3, B=4, T=8):
    """k pairs of batches (b1, b2) of random Catch play, the same in every process."""
    replay = Replay(streams=1)
    env = make_env(ENV, size=16)
    env.action_space.seed(0)  # random play's actions, the same in every process
    collect(env, replay, 400, seed=0, progress=False)
    rng = np.random.default_rng(0)
    return [tuple({k: v for k, v in replay.sample(B, T, rng).items()
                   if k not in ("stream", "start")} for _ in range(2)) for _ in range(k)]


def _rank_updates(rank, out_path):
    from minidreamer.training.parallel import share_agent

    _no_noise()
    for k, init in ((3, rank), (1, 0)):  # rank 1's own init is replaced by rank 0's
        _, agent, _ = _agent(seed=init)
        share_agent(agent)
        for pair in _batches()[:k]:
            agent.train_step(pair[rank])
        grads = {n: p.grad.clone() for n, p in agent.named_parameters() if p.grad is not None}
        torch.save({"params": agent.state_dict(), "grads": grads}, f"{out_path}.{k}.{rank}")
    norm = ReturnNorm(decay=0.0)  # the percentile range of this batch alone
    norm.update(_returns()[rank])
    torch.save(norm.range, f"{out_path}.norm.{rank}")


def _returns():
    """Two ranks' returns, far apart: the percentiles of their union are those of neither."""
    return torch.linspace(0, 1, 40), torch.linspace(0, 50, 40) ** 2


def test_ranks_stay_identical_and_match_the_union_batch(tmp_path, monkeypatch):
    run_ranks(_rank_updates, str(tmp_path / "u"))
    # 3 updates on different batches: the two ranks end with the same parameters, bit for bit
    a, b = (torch.load(tmp_path / f"u.3.{r}", weights_only=True)["params"] for r in (0, 1))
    assert a.keys() == b.keys()
    assert all(torch.equal(a[n], b[n]) for n in a), "the ranks' parameters differ"
    # one two-rank update on (b1, b2) against one process's update on their union
    two = torch.load(tmp_path / "u.1.0", weights_only=True)
    monkeypatch.setenv("MINIDREAMER_PRECISION", "float32")
    monkeypatch.setattr(torch, "rand_like", lambda x, **kw: torch.full_like(x, 0.5, **kw))
    _, agent, _ = _agent()
    b1, b2 = _batches()[0]
    agent.train_step({k: np.concatenate([b1[k], b2[k]]) for k in b1})
    grads = {n: p.grad for n, p in agent.named_parameters() if p.grad is not None}
    assert grads.keys() == two["grads"].keys()
    # tolerance: float32 sums in another order (the mean of two means against one mean)
    for name, g in grads.items():
        torch.testing.assert_close(two["grads"][name], g, rtol=1e-4, atol=1e-6, msg=name)
    params = agent.state_dict()
    worst = max(float((two["params"][n] - params[n]).abs().max()) for n in params)
    # Adam's first step moves a weight by lr * g / (|g| + eps): about lr where g is well above
    # eps, so a gradient equal to 1e-4 relative moves it the same; lr is 1e-4..3e-4 here
    assert worst < 1e-6, f"parameters differ by up to {worst:.2e} after one update"
    # the return normaliser's scale: the percentiles of both ranks' returns, on each rank
    union = ReturnNorm(decay=0.0)
    union.update(torch.cat(_returns()))
    for r in (0, 1):
        assert torch.load(tmp_path / f"u.norm.{r}", weights_only=True) == union.range


def _rank_trains(rank, out_dir, steps, log, kill_after=None):
    written = []
    if rank == 1:  # every file rank 1 opens for writing, creates, renames or removes in out_dir
        def audit(event, args):
            if event in ("open", "os.rename", "os.replace", "os.mkdir", "os.remove") and \
                    str(args[0]).startswith(out_dir) and (event != "open" or args[1] not in
                                                          (None, "r", "rb")):
                written.append((event, str(args[0])))
        sys.addaudithook(audit)
    _, agent, run = setup_run(ENV, "tiny", device="cpu", steps=steps)
    if kill_after is not None and rank == 1:  # `kill` of one rank, in the middle of training
        threading.Timer(kill_after, os.kill, (os.getpid(), signal.SIGTERM)).start()
    summary = train_agent(agent, run, out_dir, progress=False)
    with open(f"{log}.{rank}", "w") as f:
        json.dump({"summary": summary, "written": written}, f)


def test_sigterm_on_one_rank_stops_all_rank_zero_writes_and_the_run_resumes(tmp_path):
    out, log = str(tmp_path / "run"), str(tmp_path / "log")
    run_ranks(_rank_trains, out, 10**6, log, 4.0)
    ranks = [json.load(open(f"{log}.{r}")) for r in (0, 1)]
    stopped = ranks[0]["summary"]["steps"]
    assert ranks[0]["summary"]["interrupted"] and ranks[1]["summary"]["interrupted"]
    assert 0 < stopped == ranks[1]["summary"]["steps"] < 10**6  # both at the same step
    assert ranks[1]["written"] == [], f"rank 1 wrote into the run folder: {ranks[1]['written']}"
    assert sorted(os.listdir(out)) == ["checkpoint.pt", "metrics.csv", "replay.npz",
                                       "replay.rank1.npz"]
    first = read_metrics(out)
    run_ranks(_rank_trains, out, stopped + 120, log)  # the same folder: it goes on from there
    summary = json.load(open(f"{log}.0"))["summary"]
    assert summary["steps"] == stopped + 120 and not summary["interrupted"]
    assert summary["updates"] > ranks[0]["summary"]["updates"]
    after = read_metrics(out)
    assert after["step"][: len(first["step"])].tolist() == first["step"].tolist()
    assert after["step"][-1] == stopped + 120
    # one process cannot take over a two-rank run: its replays are one per rank
    _, agent, run = setup_run(ENV, "tiny", device="cpu", steps=stopped + 240)
    with pytest.raises(ValueError, match="trained with 2 rank"):
        train_agent(agent, run, out, progress=False)


def test_one_process_is_unchanged():
    assert not distributed.launched() and distributed.world() == 1 and distributed.rank() == 0
    x = torch.arange(3.0)
    assert distributed.gather(x) is x and distributed.any_rank(True) and distributed.share(5) == 5
