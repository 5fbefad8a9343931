"""World Models' rollouts over several processes give what one process gives (tiny sizes)."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from minidreamer import presets
from minidreamer.worldmodels import pipeline as W
from minidreamer.worldmodels.controller import ControllerConfig, evolve
from minidreamer.worldmodels.dream import dream_returns
from minidreamer.worldmodels.mdnrnn import MDNRNN, MDNRNNConfig
from minidreamer.worldmodels.vae import VAE
from minidreamer.worldmodels.workers import (RankWorkers, Workers, dream_fitness, serve,
                                             shares)
from test_distributed import run_ranks

Z, HIDDEN = 4, 8


def _dream_model():
    """A random M whose dreams end after different numbers of steps (not all at the cap)."""
    torch.manual_seed(0)
    rnn = MDNRNN(MDNRNNConfig(hidden=HIDDEN), Z, 3).eval()
    with torch.no_grad():
        rnn.head.weight[0] *= 10
        rnn.head.bias[0] = -1.0
    starts = (torch.randn(5, Z), torch.zeros(5, Z))
    return rnn, starts


CONFIG = ControllerConfig(temperature=1.0, max_steps=40, use_c=False, popsize=6, dreams=3,
                          generations=3, final_dreams=4)


def test_shares_cut_a_range_in_order():
    assert shares(5, 2) == [range(0, 2), range(2, 5)]
    assert shares(7, 3) == [range(0, 2), range(2, 4), range(4, 7)]
    assert shares(1, 2) == [range(0, 0), range(0, 1)]
    with pytest.raises(ValueError, match="parts=0"):
        shares(3, 0)


def test_a_share_of_the_candidates_dreams_as_in_the_whole_batch():
    rnn, starts = _dream_model()
    params = np.random.default_rng(0).normal(0, 1, (6, Z + HIDDEN + 1))
    whole = dream_returns(rnn, CONFIG, params, 3, starts, seed=4)
    assert len(np.unique(whole)) > 3, whole  # dreams of many lengths: the noise matters
    parts = [dream_returns(rnn, CONFIG, params, 3, starts, seed=4, candidates=part)
             for part in (range(0, 1), range(1, 4), range(4, 6))]
    np.testing.assert_array_equal(np.concatenate(parts), whole)
    other = dream_returns(rnn, CONFIG, params, 3, starts, seed=5)
    assert not np.array_equal(other, whole)  # another seed, other dreams


@pytest.fixture(scope="module")
def two_workers():
    with Workers(2) as workers:  # started once: a worker process takes seconds to start
        yield workers


def test_cma_es_with_two_workers_gives_the_same_controller(two_workers):
    rnn, starts = _dream_model()
    size = Z + HIDDEN + 1
    one = evolve(dream_fitness(rnn, CONFIG, starts), size, CONFIG, seed=2, progress=False)
    two = evolve(dream_fitness(rnn, CONFIG, starts, two_workers), size, CONFIG, seed=2,
                 progress=False)
    np.testing.assert_array_equal(one.params, two.params)
    assert one.history == two.history and one.score == two.score


def test_real_episodes_split_over_workers_score_as_in_one_process(two_workers):
    run = dataclasses.replace(presets.load_preset("tiny").worldmodels, max_steps=200)
    torch.manual_seed(0)
    vae, rnn = VAE(run.vae).eval(), MDNRNN(run.rnn, run.vae.z_size, 3).eval()
    params = np.random.default_rng(1).normal(0, 1, run.vae.z_size + 2 * run.rnn.hidden + 1)
    one = W.score_real(run, vae, rnn, run.controller, params, 3, seed=5, envs=2,
                       progress=False)
    two = W.score_real(run, vae, rnn, run.controller, params, 3, seed=5, envs=2,
                       workers=two_workers)
    np.testing.assert_array_equal(one, two)


def _rank_evolves(rank, out):
    rnn, starts = _dream_model()
    if rank > 0:
        serve()
        return
    with RankWorkers() as workers:
        ev = evolve(dream_fitness(rnn, CONFIG, starts, workers), Z + HIDDEN + 1, CONFIG,
                    seed=2, progress=False)
    with open(out, "w") as f:
        json.dump(ev.params.tolist(), f)


def test_torchrun_ranks_as_workers_give_the_same_controller(tmp_path):
    out = str(tmp_path / "params.json")
    run_ranks(_rank_evolves, out)
    rnn, starts = _dream_model()
    one = evolve(dream_fitness(rnn, CONFIG, starts), Z + HIDDEN + 1, CONFIG, seed=2,
                 progress=False)
    np.testing.assert_array_equal(np.array(json.load(open(out))), one.params)
