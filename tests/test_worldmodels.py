"""World Models: V, M, C, the dream, and the pipeline end to end under ``tiny``."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from minidreamer import presets
from minidreamer.worldmodels import pipeline as W
from minidreamer.worldmodels.controller import (LEFT, RIGHT, STAY, ControllerConfig, evolve,
                                                to_discrete)
from minidreamer.worldmodels.dream import DreamEnv, LatentGameEnv, dream_returns, play
from minidreamer.worldmodels.mdnrnn import (MDNOutput, MDNRNN, MDNRNNConfig, mdn_nll, mdnrnn_loss,
                                            sample_mdn)
from minidreamer.worldmodels.vae import VAE, VAEConfig, gaussian_kl, vae_loss


def squares(n=64, seed=0):
    """Frames with one bright square at a random place: a toy set V must learn to draw."""
    g = np.random.default_rng(seed)
    x = np.zeros((n, 3, 64, 64), np.uint8)
    for i, (r, c) in enumerate(g.integers(0, 48, (n, 2))):
        x[i, :, r:r + 16, c:c + 16] = 255
    return torch.from_numpy(x)


def test_vae_loss_falls_on_synthetic_frames():
    torch.manual_seed(0)
    model = VAE(VAEConfig(z_size=8, depth=8, lr=1e-3))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    x = squares()
    first = vae_loss(model, x).recon.item()
    for _ in range(80):
        loss = vae_loss(model, x).loss
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert vae_loss(model, x).recon.item() < 0.5 * first


def test_vae_rejects_other_frame_sizes():
    with pytest.raises(ValueError, match=r"\(3, 64, 64\)"):
        VAE(VAEConfig(z_size=4, depth=4)).encode(torch.zeros(2, 3, 32, 32))


def test_gaussian_kl_matches_torch():
    mu, logvar = torch.randn(5, 3), torch.randn(5, 3)
    q = torch.distributions.Normal(mu, torch.exp(0.5 * logvar))
    p = torch.distributions.Normal(torch.zeros(3), torch.ones(3))
    ref = torch.distributions.kl_divergence(q, p).sum(-1)
    torch.testing.assert_close(gaussian_kl(mu, logvar), ref)


def random_output(shape=(4, 6), K=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    logmix = torch.log_softmax(torch.randn(*shape, K, generator=g), -1)
    return MDNOutput(logmix, torch.randn(*shape, K, generator=g),
                     0.3 * torch.randn(*shape, K, generator=g), torch.zeros(shape[:-1]))


def test_mdn_nll_matches_mixture_same_family():
    out = random_output()
    y = torch.randn(4, 6)
    mix = torch.distributions.MixtureSameFamily(
        torch.distributions.Categorical(logits=out.logmix),
        torch.distributions.Normal(out.mean, out.logstd.exp()))
    torch.testing.assert_close(mdn_nll(out, y), -mix.log_prob(y))


def test_mdn_fit_recovers_the_means_of_a_known_mixture():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    means, weights = torch.tensor([-4.0, 0.0, 3.0]), torch.tensor([0.3, 0.5, 0.2])
    model = MDNRNN(MDNRNNConfig(hidden=8, mixtures=3), z_size=1, action_size=1)
    opt = torch.optim.Adam(model.parameters(), lr=3e-2)
    for _ in range(400):
        k = torch.multinomial(weights, 512, replacement=True, generator=g)
        target = means[k] + 0.3 * torch.randn(512, generator=g)
        # sequences of length 2 whose inputs are constant: M must learn the marginal mixture
        z = torch.stack([torch.zeros(512), target], 1)[..., None]  # (512, 2, 1)
        terms = mdnrnn_loss(model, z, torch.zeros(512, 2, 1), torch.zeros(512, 2, dtype=bool))
        opt.zero_grad()
        terms.loss.backward()
        opt.step()
    out, _ = model(torch.zeros(1, 1, 1), torch.zeros(1, 1, 1))
    order = out.mean[0, 0, 0].argsort()
    torch.testing.assert_close(out.mean[0, 0, 0][order], means, atol=0.25, rtol=0)
    torch.testing.assert_close(out.logmix[0, 0, 0][order].exp(), weights, atol=0.05, rtol=0)


def test_temperature_zero_picks_the_top_component_mean():
    out = random_output()
    top = out.mean.gather(-1, out.logmix.argmax(-1, keepdim=True))[..., 0]
    torch.testing.assert_close(sample_mdn(out, 0.0), top)
    near_zero = sample_mdn(out, 1e-6, torch.Generator().manual_seed(1))
    torch.testing.assert_close(near_zero, top, atol=1e-2, rtol=0)
    assert not torch.allclose(sample_mdn(out, 1.0, torch.Generator().manual_seed(1)), top)
    with pytest.raises(ValueError, match="temperature"):
        sample_mdn(out, -1.0)


def test_controller_settings_are_checked():
    with pytest.raises(ValueError, match="final_dreams must be a positive int, got 0"):
        ControllerConfig(final_dreams=0)
    with pytest.raises(ValueError, match="popsize must be at least 2, got 1"):
        ControllerConfig(popsize=1)


def test_cma_es_finds_the_optimum_of_a_quadratic():
    target = np.array([0.5, -0.3, 0.2, 0.1])
    config = ControllerConfig(popsize=12, generations=60, sigma0=0.3, final_dreams=1)
    ev = evolve(lambda p, n, s: -((p - target) ** 2).sum(1), 4, config, progress=False)
    np.testing.assert_allclose(ev.params, target, atol=1e-2)
    assert ev.history[-1]["best"] > ev.history[0]["best"]


class _Clock:  # a clock that advances one second each time it is read
    def __init__(self):
        self.now = 0.0

    def time(self):
        self.now += 1.0
        return self.now


def test_stopped_cma_es_resumes_as_if_never_stopped(tmp_path, monkeypatch):
    monkeypatch.setattr("minidreamer.worldmodels.controller.time", _Clock())
    target = np.array([0.5, -0.3, 0.2, 0.1])
    config = ControllerConfig(popsize=6, generations=8, sigma0=0.3, final_dreams=1)
    calls = []

    def fitness(p, n, seed):  # noisy through its seed, as the dreams are
        calls.append(seed)
        return -((p - target) ** 2).sum(1) + np.random.default_rng(seed).normal(0, 0.01, len(p))

    def stop_at_gen_5(p, n, seed):
        if len(calls) == 5:
            raise KeyboardInterrupt
        return fitness(p, n, seed)

    whole = evolve(fitness, 4, config, seed=3, progress=False)
    calls.clear()
    path = str(tmp_path / "gens.npz")
    with pytest.raises(KeyboardInterrupt):
        evolve(stop_at_gen_5, 4, config, seed=3, progress=False, resume=path)
    with np.load(path) as f:
        stopped_seconds = f["seconds"]  # each saved generation's wall time
    assert len(stopped_seconds) == 5
    calls.clear()
    resumed = evolve(fitness, 4, config, seed=3, progress=False, resume=path)
    assert len(calls) == 8 - 5 + 1  # generations 5-7 and the final re-scoring: 0-4 replayed
    assert stopped_seconds.tolist() == [1.0] * 5  # each generation reads the clock twice
    assert resumed.seconds == whole.seconds == 8 + 1  # the stopped run's generations counted
    np.testing.assert_array_equal(resumed.params, whole.params)
    assert resumed.history == whole.history
    with pytest.raises(ValueError, match="6 candidates x 4 parameters, not 6 x 5"):
        evolve(fitness, 5, config, seed=3, progress=False, resume=path)
    with pytest.raises(RuntimeError, match="other candidates"):
        evolve(fitness, 4, config, seed=4, progress=False, resume=path)
    # a file saved where BLAS rounds otherwise (another thread count): within 1e-6, it resumes
    with np.load(path) as f:
        saved = {k: f[k] for k in f.files}
    np.savez(path, **{**saved, "first": saved["first"] * (1 + 1e-9)})
    again = evolve(fitness, 4, config, seed=3, progress=False, resume=path)
    np.testing.assert_allclose(again.params, whole.params, rtol=1e-6)
    np.savez(path, **{**saved, "first": saved["first"] * (1 + 1e-4)})
    with pytest.raises(RuntimeError, match="other candidates"):
        evolve(fitness, 4, config, seed=3, progress=False, resume=path)


def test_nan_fitness_stops_with_a_message():
    config = ControllerConfig(popsize=4, generations=2)
    with pytest.raises(FloatingPointError, match="not finite"):
        evolve(lambda p, n, s: np.full(len(p), np.nan), 3, config, progress=False)


def test_discrete_actions_follow_the_thresholds_and_the_button_map():
    a = torch.tensor([-0.9, -0.2, 0.0, 0.3, 0.5])
    assert to_discrete(a).tolist() == [LEFT, STAY, STAY, STAY, RIGHT]
    env = W.make_game(presets.load_preset("tiny").worldmodels)
    buttons = [str(b) for b in env.unwrapped.game.get_available_buttons()]
    pressed = {i: [buttons[j] for j in np.flatnonzero(m)]
               for i, m in enumerate(env.unwrapped.button_map)}
    env.close()
    assert pressed[STAY] == [] and "LEFT" in pressed[LEFT][0] and "RIGHT" in pressed[RIGHT][0]


def test_batched_dreams_match_the_dream_env_when_deterministic():
    torch.manual_seed(0)
    vae, rnn = VAE(VAEConfig(z_size=4, depth=4)), MDNRNN(MDNRNNConfig(hidden=8), 4, 3)
    starts = (torch.randn(1, 4), torch.full((1, 4), -math.inf))  # sigma 0: z0 = mu exactly
    config = ControllerConfig(temperature=0.0, max_steps=40, use_c=False)
    params = np.random.default_rng(0).normal(0, 1, (8, 4 + 8 + 1))
    with torch.no_grad():  # a done head whose threshold some controllers' dreams cross
        rnn.head.weight[0] *= 10
        rnn.lstm.weight_ih_l0[:, 4:] *= 10  # the action moves h, so controllers' dreams differ
        for bias in np.linspace(-2, 2, 161):
            rnn.head.bias[0] = float(bias)
            batched = dream_returns(rnn, config, params, 1, starts)[:, 0]
            if len(set(batched)) > 2:
                break
    assert len(set(batched)) > 2, batched  # dreams of different lengths, not all at the cap
    env = DreamEnv(vae, rnn, starts, temperature=0.0, max_steps=40)
    single = [play(env, config, p, 1, 4, progress=False)[0] for p in params]
    np.testing.assert_array_equal(batched, single)
    assert env.render().shape == (64, 64, 3)


def test_pipeline_runs_end_to_end_under_tiny(tmp_path):
    run = presets.load_preset("tiny").worldmodels
    with pytest.raises(FileNotFoundError, match="no rollouts"):
        W.load_rollouts(str(tmp_path))
    W.collect(run, str(tmp_path), progress=False)
    data = W.load_rollouts(str(tmp_path))
    assert data["obs"].shape[1:] == (3, 64, 64) and data["obs"].dtype == np.uint8
    assert len(data["lengths"]) == run.episodes == len(data["starts"])
    vae, _ = W.train_vae(run, str(tmp_path), data, progress=False)
    latents = W.encode(vae, data, str(tmp_path))
    assert latents["mu"].shape == (len(data["obs"]), run.vae.z_size)
    rnn, hist = W.train_mdnrnn(run, str(tmp_path), data, latents, progress=False)
    assert len(hist) == run.rnn_steps
    starts = W.start_states(data, latents)
    result = W.evolve_and_score(run, str(tmp_path), vae, rnn, starts, run.controller,
                                progress=False)
    assert result["real"].shape == (run.eval_episodes,)
    assert np.all(result["real"] >= 1) and np.all(result["real"] <= run.max_steps)
    assert result["dream"].shape == (run.eval_episodes,)
    # a rerun finds every artefact and trains nothing more
    rnn2, hist2 = W.train_mdnrnn(run, str(tmp_path), data, latents, progress=False)
    assert len(hist2) == len(hist)
    torch.testing.assert_close(rnn2.head.weight, rnn.head.weight)


def test_training_resumes_and_refuses_another_config(tmp_path):
    run = presets.load_preset("tiny").worldmodels
    W.collect(dataclasses.replace(run, episodes=1), str(tmp_path), progress=False)
    data = W.load_rollouts(str(tmp_path))
    short = dataclasses.replace(run, vae_epochs=1.0)
    _, first = W.train_vae(short, str(tmp_path), data, progress=False)
    _, longer = W.train_vae(dataclasses.replace(run, vae_epochs=3.0), str(tmp_path), data,
                            progress=False)
    assert len(longer) > len(first) and longer[:len(first)] == first
    # and exactly as one uninterrupted run: the random state was saved with the checkpoint
    _, whole = W.train_vae(dataclasses.replace(run, vae_epochs=3.0), str(tmp_path / "whole"),
                           data, progress=False)
    assert whole == longer
    other = dataclasses.replace(run, vae=dataclasses.replace(run.vae, z_size=5))
    with pytest.raises(ValueError, match="z_size: 8 -> 5"):
        W.train_vae(other, str(tmp_path), data, progress=False)


def test_batched_real_scoring_matches_the_one_env_loop():
    """With C's weights at zero its move ignores what it sees, so both loops play the same games."""
    run = dataclasses.replace(presets.load_preset("tiny").worldmodels, max_steps=1000)
    torch.manual_seed(0)
    vae, rnn = VAE(run.vae).eval(), MDNRNN(run.rnn, run.vae.z_size, 3).eval()
    config = run.controller
    params = np.zeros(run.vae.z_size + 2 * run.rnn.hidden + 1)
    params[-1] = -2.0  # tanh(-2) < -1/3: always strafe left
    batched = W.score_real(run, vae, rnn, config, params, 3, seed=5, envs=2, progress=False)
    env = LatentGameEnv(W.make_game(run), vae, rnn)
    single = play(env, config, params, 3, run.vae.z_size, seed=5, progress=False)
    np.testing.assert_array_equal(batched, single)
    assert batched.max() < run.max_steps and len(set(batched)) > 1  # real deaths, not the cap


def fake_rollouts(lengths, z_size=4, seed=0):
    """Recorded episodes of the given lengths with latents; logvar so low that z = mu."""
    g = np.random.default_rng(seed)
    n = sum(lengths)
    done = np.zeros(n, bool)
    done[np.cumsum(lengths) - 1] = True
    data = {"lengths": np.array(lengths), "starts": np.concatenate([[0], np.cumsum(lengths)[:-1]]),
            "action": g.integers(0, 3, n).astype(np.int8), "done": done}
    latents = {"mu": g.normal(size=(n, z_size)).astype(np.float32),
               "logvar": np.full((n, z_size), -40.0, np.float32)}
    return data, latents


def test_chunked_batches_draw_every_chunk_alike_and_carry_its_episode():
    data, latents = fake_rollouts([3, 10, 25])  # chunks of 4 steps: 1 + 3 + 7 = 11
    config = MDNRNNConfig(hidden=8, batch_size=2, seq_len=4, chunked=True)
    g = torch.Generator().manual_seed(0)
    counts, draws = np.zeros(7), 3000
    for _ in range(draws):
        z, action, done, mask, burn_in = W.sequence_batch(data, latents, config, g)
        k = burn_in // 4
        assert burn_in == 4 * k and z.shape[1] <= burn_in + 4 and action.shape[:2] == z.shape[:2]
        assert mask[:, :burn_in].all()  # each row's episode is longer than the burn-in
        for b in range(2):  # the row is one episode from its first step, done at its last
            episode = int(np.argmin(np.abs(latents["mu"][data["starts"]] - z[b, 0].numpy())
                                    .sum(1)))
            n = int(mask[b].sum())
            start = data["starts"][episode]
            np.testing.assert_allclose(z[b, :n].numpy(), latents["mu"][start:start + n],
                                       atol=1e-5)
            assert done[b].sum() == (n == data["lengths"][episode])
        counts[k] += 1
    # chunk k is in 3, 2, 2, 1, 1, 1, 1 episodes: every chunk is drawn alike (1 sd ~ 0.008)
    expected = np.array([3, 2, 2, 1, 1, 1, 1]) / 11
    assert np.abs(counts / draws - expected).max() < 0.04


def test_burn_in_starts_the_chunk_from_the_state_of_the_steps_before_it():
    torch.manual_seed(0)
    model = MDNRNN(MDNRNNConfig(hidden=8, mixtures=2), 4, 3)
    z, action = torch.randn(2, 9, 4), torch.eye(3)[torch.randint(0, 3, (2, 9))]
    done = torch.zeros(2, 9, dtype=torch.bool)
    done[:, -1] = True
    _, state = model(z[:, :5], action[:, :5])

    class FromState(torch.nn.Module):  # the same M, but started from the burned-in state
        config = model.config

        def forward(self, z, action, _=None):
            return model(z, action, state)

    chunk = mdnrnn_loss(model, z, action, done, burn_in=5)
    torch.testing.assert_close(chunk.loss, mdnrnn_loss(FromState(), z[:, 5:], action[:, 5:],
                                                       done[:, 5:]).loss)
    zero_state = mdnrnn_loss(model, z[:, 5:], action[:, 5:], done[:, 5:]).loss
    assert not torch.isclose(chunk.loss, zero_state)
    chunk.loss.backward()  # no gradient reaches the burn-in's inputs: it is run without them
    assert model.head.weight.grad is not None


@pytest.mark.parametrize("chunked", [False, True])
def test_interrupted_m_training_resumes_as_if_never_stopped(tmp_path, chunked):
    data, latents = fake_rollouts([3, 10, 25], z_size=8)
    run = presets.load_preset("tiny").worldmodels
    run = dataclasses.replace(run, rnn=dataclasses.replace(run.rnn, seq_len=4, chunked=chunked))
    whole, hist = W.train_mdnrnn(dataclasses.replace(run, rnn_steps=6), str(tmp_path / "a"),
                                 data, latents, progress=False)
    W.train_mdnrnn(dataclasses.replace(run, rnn_steps=3), str(tmp_path / "b"), data, latents,
                   progress=False)  # stops after 3 updates, its checkpoint written
    resumed, hist2 = W.train_mdnrnn(dataclasses.replace(run, rnn_steps=6), str(tmp_path / "b"),
                                    data, latents, progress=False)
    assert hist2 == hist
    for a, b in zip(whole.parameters(), resumed.parameters()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_the_shipped_long_v_and_m_load_decode_and_dream():
    """data/worldmodels_long: what notebook 01 loads (made by the command in its info.json)."""
    import json
    import os

    from minidreamer.worldmodels.files import load_shipped

    folder = os.path.join(os.path.dirname(__file__), "..", "data", "worldmodels_long")
    for name in ("vae.pt", "mdnrnn.pt", "starts.npz"):
        assert os.path.getsize(os.path.join(folder, name)) <= 20 * 2 ** 20  # 20 MB at most
    info = json.load(open(os.path.join(folder, "info.json")))
    run = presets.load_preset("long").worldmodels
    vae, rnn, starts = load_shipped(run, folder, info["command"])  # weights_only=True inside
    assert starts[0].shape == (info["episodes"], run.vae.z_size) == starts[1].shape
    with torch.no_grad():
        frame = vae.decode(starts[0][:2])
        assert frame.shape == (2, 3, 64, 64) and 0 <= frame.min() and frame.max() <= 1
        config = dataclasses.replace(run.controller, max_steps=20)
        returns = dream_returns(rnn, config, np.zeros((1, run.vae.z_size + 2 * run.rnn.hidden
                                                       + 1)), 4, starts)
    assert returns.shape == (1, 4) and np.all((returns >= 1) & (returns <= 20))
