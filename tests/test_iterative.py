"""The iterative procedure of World Models: exploration, recorded real play, a round under tiny."""

import dataclasses
import json
import os

import numpy as np
import pytest
import torch

from minidreamer import presets
from minidreamer.worldmodels import iterative, pipeline as W
from minidreamer.worldmodels.dream import explore_moves, play_real
from minidreamer.worldmodels.mdnrnn import MDNRNN
from minidreamer.worldmodels.vae import VAE


def test_explore_moves_hold_random_moves_and_leave_the_rest_to_c():
    rng = np.random.default_rng(0)
    N = 2000
    hold, held = np.zeros(N, int), np.zeros(N, int)
    eps = np.where(np.arange(N) < N // 2, 0.0, 1.0)  # half never explore, half always start one
    c_moves = torch.zeros(N, dtype=torch.long)  # C always stays
    first = explore_moves(c_moves, hold, held, eps, rng)
    assert torch.all(first[:N // 2] == 0) and torch.all(c_moves == 0)  # eps 0: C's moves, untouched
    assert np.all(hold[N // 2:] >= 0) and np.all(hold[N // 2:] <= 9)  # 1-10 tics, one spent
    # random moves in [-1, 1] through the thresholds: a third each of stay, right, left
    shares = np.bincount(first[N // 2:].numpy(), minlength=3) / (N // 2)
    np.testing.assert_allclose(shares, [1 / 3] * 3, atol=0.05)
    # while a hold lasts the same move repeats, and no new one starts
    lasting = hold > 0
    again = explore_moves(c_moves, hold, held, eps, rng)
    assert torch.equal(again[torch.from_numpy(lasting)], first[torch.from_numpy(lasting)])


def test_play_real_records_what_it_played():
    run = dataclasses.replace(presets.load_preset("tiny").worldmodels, max_steps=80)
    torch.manual_seed(0)
    vae, rnn = VAE(run.vae).eval(), MDNRNN(run.rnn, run.vae.z_size, 3).eval()
    params = np.zeros(run.vae.z_size + 2 * run.rnn.hidden + 1)
    params[-1] = 2.0  # always strafe right
    plain = W.score_real(run, vae, rnn, run.controller, params, 3, seed=9, envs=2,
                         progress=False)
    returns, episodes = play_real(lambda: W.make_game(run), vae, rnn, run.controller, params, 3,
                                  seed=9, envs=2, record=True, progress=False)
    np.testing.assert_array_equal(returns, plain)  # recording changes nothing
    assert [len(e["action"]) for e in episodes] == returns.astype(int).tolist()  # +1 a tic
    for e, r in zip(episodes, returns):
        assert e["obs"].shape == (len(e["action"]), 3, 64, 64) and e["obs"].dtype == np.uint8
        assert np.all(e["action"] == 1)  # RIGHT, as C chose: no exploration asked
        assert e["done"][:-1].sum() == 0 and e["done"][-1] == (r < run.max_steps)
    _, explored = play_real(lambda: W.make_game(run), vae, rnn, run.controller, params, 3,
                            seed=9, envs=2, explore=1.0, record=True, progress=False)
    moves = np.concatenate([e["action"] for e in explored])
    assert (moves != 1).any()  # random held moves took over now and then


def test_a_round_runs_end_to_end_under_tiny_and_resumes(tmp_path):
    run = presets.load_preset("tiny").worldmodels
    out = str(tmp_path)
    with pytest.raises(FileNotFoundError, match="evolve C in the one-shot dream first"):
        iterative.iterate(run, out, VAE(run.vae), run.controller, progress=False)
    W.collect(run, out, progress=False)
    data = W.load_rollouts(out)
    vae, _ = W.train_vae(run, out, data, progress=False)
    latents = W.encode(vae, data, out)
    rnn, _ = W.train_mdnrnn(run, out, data, latents, progress=False)
    W.evolve_and_score(run, out, vae, rnn, W.start_states(data, latents), run.controller,
                       progress=False)
    results = iterative.iterate(run, out, vae, run.controller, progress=False)
    assert len(results) == run.rounds == 1
    r = results[0]
    assert r["real"].shape == (run.eval_episodes,) and r["dream"].shape == (run.eval_episodes,)
    assert len(r["played"]) == run.round_episodes and np.all(r["played"] >= 1)
    folder = iterative.round_folder(out, 1)
    both, lat = iterative.all_episodes(out, 1)
    assert len(both["lengths"]) == run.episodes + run.round_episodes
    assert len(lat["mu"]) == len(both["action"]) == int(both["lengths"].sum())
    saved = torch.load(os.path.join(folder, "mdnrnn.pt"), weights_only=True)
    assert int(saved["steps"]) == 2 * run.rnn_steps  # continued from the one-shot M's updates
    returned = r["rnn"].state_dict()  # the round's M comes back with its results
    assert all(torch.equal(returned[k], v) for k, v in saved["model"].items())
    assert not torch.equal(returned["head.weight"], rnn.state_dict()["head.weight"])
    again = iterative.iterate(run, out, vae, run.controller, progress=False)  # all cached
    np.testing.assert_array_equal(again[0]["params"], r["params"])
    assert int(torch.load(os.path.join(folder, "mdnrnn.pt"), weights_only=True)["steps"]) \
        == 2 * run.rnn_steps


def test_round_settings_are_checked():
    run = presets.load_preset("tiny").worldmodels
    with pytest.raises(ValueError, match="rounds must be an int >= 0, got -1"):
        dataclasses.replace(run, rounds=-1)
    with pytest.raises(ValueError, match=r"explore must be in \[0, 1\], got 1.5"):
        dataclasses.replace(run, explore=1.5)


def test_a_round_is_played_by_c_in_chunks_and_remembers_its_settings(tmp_path, monkeypatch):
    played = []

    def fake_play_real(make_game, vae, rnn, config, params, episodes, seed, **kwargs):
        played.append((params.copy(), episodes, seed))
        one = {"obs": np.zeros((1, 3, 64, 64), np.uint8), "action": np.zeros(1, np.int8),
               "done": np.ones(1, bool)}
        return np.ones(episodes), [one] * episodes

    monkeypatch.setattr(iterative, "play_real", fake_play_real)
    tiny = presets.load_preset("tiny").worldmodels
    params = np.arange(400, dtype=float) / 400
    run = dataclasses.replace(tiny, round_episodes=2 * W.CHUNK + 1)
    folder = str(tmp_path / "round")
    iterative.collect_with_controller(run, folder, None, None, run.controller, params, seed=5)
    assert [n for _, n, _ in played] == [W.CHUNK, W.CHUNK, 1]  # three chunks, the last short
    assert [s for _, _, s in played] == [5, 5 + W.CHUNK, 5 + 2 * W.CHUNK]
    assert all(np.array_equal(p, params) for p, _, _ in played)  # C plays every chunk
    # A round folder remembers what played it: the same settings reuse it, others are refused.
    iterative.collect_with_controller(run, folder, None, None, run.controller, params, seed=5)
    assert len(played) == 3  # every chunk was there already
    with pytest.raises(ValueError, match="explore: 0.5 -> 0.2.*another --out"):
        iterative.collect_with_controller(dataclasses.replace(run, explore=0.2), folder,
                                          None, None, run.controller, params, seed=5)
    # a round recorded when rounds had a spread setting, at 0 (C alone): the same round
    settings = json.load(open(os.path.join(folder, "round.json")))
    json.dump({**settings, "round_spread": 0.0}, open(os.path.join(folder, "round.json"), "w"))
    iterative.collect_with_controller(run, folder, None, None, run.controller, params, seed=5)
    with pytest.raises(ValueError, match="seed: 5 -> 6"):
        iterative.collect_with_controller(run, folder, None, None, run.controller, params, seed=6)
    os.remove(os.path.join(folder, "round.json"))  # a round from before the settings were kept
    with pytest.raises(ValueError, match="no round.json.*delete"):
        iterative.collect_with_controller(run, folder, None, None, run.controller, params, seed=5)
    assert len(played) == 3
