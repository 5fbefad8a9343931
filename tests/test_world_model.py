import dataclasses

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from gymnasium import spaces

from minidreamer.dreamer.planner import CEMPlanner, PlannerConfig
from minidreamer.dreamer.rssm import RSSMConfig
from minidreamer.dreamer.imagine import open_loop
from minidreamer.dreamer.world_model import (WorldModel, WorldModelConfig, to_observation,
                                             world_model_loss)

TINY_WM = WorldModelConfig(cnn_depth=4, mlp_units=32, mlp_layers=1, num_bins=31, lr=1e-3)
TINY_RSSM = RSSMConfig(deter_size=32, stoch_vars=4, stoch_classes=4, hidden=32)


def image_batch(B=2, T=5, size=16):
    obs = torch.randint(0, 256, (B, T, 1, size, size), dtype=torch.uint8)
    action = F.one_hot(torch.randint(0, 3, (B, T)), 3).float()
    is_first = torch.zeros(B, T, dtype=torch.bool)
    is_first[:, 0] = True
    return dict(obs=obs, action=action, reward=torch.randn(B, T), is_first=is_first,
                is_terminal=torch.zeros(B, T, dtype=torch.bool))


def test_loss_terms_and_gradients():
    torch.manual_seed(0)
    wm = WorldModel(TINY_WM, (1, 16, 16), 3, TINY_RSSM)
    loss, metrics, post = world_model_loss(wm, **image_batch())
    assert set(metrics) == {"loss", "loss_image", "loss_reward", "loss_cont", "loss_dyn",
                            "loss_rep"}
    assert metrics["loss_dyn"] >= 1.0 and metrics["loss_rep"] >= 1.0  # free bits
    loss.backward()
    for name, p in wm.named_parameters():
        assert p.grad is not None, name


@pytest.mark.parametrize("decoder", [True, False])
def test_decoder_switch_decides_whether_pixels_shape_the_latent(decoder):
    torch.manual_seed(0)
    # a decoder drawn at random (not flat), so that its every layer gets a gradient at once
    config = dataclasses.replace(TINY_WM, decoder=decoder, decoder_zero_init=False)
    wm = WorldModel(config, (1, 16, 16), 3, TINY_RSSM)
    _, terms, _ = world_model_loss(wm, **image_batch())
    upstream = list(wm.encoder.parameters()) + list(wm.dynamics.parameters())
    grads = torch.autograd.grad(terms["loss_image"], upstream + list(wm.decoder.parameters()),
                                allow_unused=True)
    reached = [g is not None and g.abs().sum() > 0 for g in grads]
    assert all(reached[len(upstream):])  # the decoder (or probe) always learns
    assert any(reached[:len(upstream)]) == decoder  # pixels reach the latent only with decoder


def test_bad_observation_and_action_shapes():
    wm = WorldModel(TINY_WM, (1, 16, 16), 3, TINY_RSSM)
    batch = image_batch(size=32)
    with pytest.raises(ValueError, match=r"\(2, 5, 1, 32, 32\).*\(1, 16, 16\)"):
        world_model_loss(wm, **batch)
    batch = image_batch()
    batch["action"] = torch.zeros(2, 5, 4)
    with pytest.raises(ValueError, match="size 3"):
        world_model_loss(wm, **batch)


def ring_data(episodes=64, T=16, n=8, seed=0):
    """A deterministic toy env: a dot on a ring of n cells, moved by left / stay / right."""
    rng = np.random.default_rng(seed)
    acts = rng.integers(0, 3, (episodes, T))
    moves = np.cumsum(acts - 1, 1)[:, :-1]  # displacement after a_0 .. a_{t-1}
    pos = (rng.integers(0, n, (episodes, 1)) + np.pad(moves, ((0, 0), (1, 0)))) % n
    obs = np.eye(n, dtype=np.float32)[pos]  # obs_t is the position *before* action a_t
    first = np.zeros((episodes, T), bool)
    first[:, 0] = True
    return dict(obs=torch.tensor(obs), action=F.one_hot(torch.tensor(acts), 3).float(),
                reward=torch.zeros(episodes, T), is_first=torch.tensor(first),
                is_terminal=torch.zeros(episodes, T, dtype=torch.bool))


def fit_ring(wm, lr, updates=300):
    """Train ``wm`` on the ring env; open-loop accuracy 12 steps out, and copy-last's."""
    opt = torch.optim.Adam(wm.parameters(), lr)
    data = ring_data()
    for _ in range(updates):
        idx = torch.randint(0, 64, (16,))
        loss, _, _ = world_model_loss(wm, **{k: v[idx] for k, v in data.items()})
        opt.zero_grad()
        loss.backward()
        opt.step()
    test = ring_data(episodes=32, seed=1)
    pred, _ = open_loop(wm, test["obs"], test["action"], test["is_first"], context=4)
    truth = test["obs"][:, 4:].argmax(-1)
    model_acc = (pred.argmax(-1) == truth).float().mean()
    copy_acc = (test["obs"][:, 3:4].argmax(-1) == truth).float().mean()  # copy the last frame
    return model_acc, copy_acc


def test_rssm_learns_a_deterministic_toy_env():
    torch.manual_seed(0)
    cfg = WorldModelConfig(mlp_units=64, mlp_layers=1, num_bins=31, lr=3e-3)
    wm = WorldModel(cfg, (8,), 3, RSSMConfig(deter_size=64, stoch_vars=4, stoch_classes=8,
                                             hidden=64))
    model_acc, copy_acc = fit_ring(wm, cfg.lr)
    assert model_acc > 0.9 and copy_acc < 0.4, (model_acc, copy_acc)


def test_planner_acts_in_both_action_spaces():
    torch.manual_seed(0)
    for space, size in [(spaces.Discrete(3), 3), (spaces.Box(-1, 1, (2,), np.float32), 2)]:
        wm = WorldModel(TINY_WM, (1, 16, 16), size, TINY_RSSM)
        planner = CEMPlanner(wm, PlannerConfig(horizon=3, candidates=8, elites=2, iterations=2),
                             space)
        obs = np.zeros((1, 16, 16), np.uint8)
        action = planner.act(obs, is_first=True)
        assert space.contains(action)
        assert space.contains(planner.act(obs, is_first=False))


def test_planner_prefers_the_rewarding_action():
    # A hand-built model whose reward head pays for action 2 (through the GRU input): give the
    # reward head a bias towards states reached by action 2 by training it briefly.
    torch.manual_seed(0)
    wm = WorldModel(TINY_WM, (1, 16, 16), 3, TINY_RSSM)
    opt = torch.optim.Adam(wm.parameters(), 3e-3)
    for _ in range(150):
        batch = image_batch(B=16, T=4)
        batch["obs"].zero_()
        batch["reward"] = torch.cat([torch.zeros(16, 1), batch["action"][:, :-1, 2]], 1)
        loss, _, _ = world_model_loss(wm, **batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    planner = CEMPlanner(wm, PlannerConfig(horizon=3, candidates=64, elites=8, iterations=3),
                         spaces.Discrete(3))
    picks = [planner.act(np.zeros((1, 16, 16), np.uint8), is_first=True) for _ in range(10)]
    assert picks.count(2) >= 8, picks


def test_planner_config_errors():
    with pytest.raises(ValueError, match="elites=40, candidates=32"):
        PlannerConfig(candidates=32, elites=40)


@pytest.mark.parametrize("offset", [0.5, 0.0])
def test_pixel_offset_sets_black_and_to_observation_undoes_it(offset):
    wm = WorldModel(WorldModelConfig(**{**TINY_WM.__dict__, "pixel_offset": offset}), (1, 16, 16),
                    3, TINY_RSSM)
    obs = torch.randint(0, 256, (2, 3, 1, 16, 16), dtype=torch.uint8)
    obs[0, 0, 0, 0, 0], obs[0, 0, 0, 0, 1] = 0, 255
    x = wm.preprocess(obs)
    assert x[0, 0, 0, 0, 0] == -offset and x[0, 0, 0, 0, 1] == 1.0 - offset
    assert torch.equal(to_observation(wm, x), obs)


def test_decoder_zero_init_starts_from_a_flat_image():
    torch.manual_seed(0)
    config = WorldModelConfig(**{**TINY_WM.__dict__, "decoder_zero_init": True})
    wm = WorldModel(config, (1, 16, 16), 3, TINY_RSSM)
    frames = wm.decode(torch.randn(4, wm.dynamics.config.feature_size))
    assert torch.allclose(frames, wm.decoder.net[-1].bias.view(1, -1, 1, 1).expand_as(frames))
    default = WorldModel(TINY_WM, (1, 16, 16), 3, TINY_RSSM)
    assert default.decode(torch.randn(4, default.dynamics.config.feature_size)).std() > 0


def test_pixel_offset_outside_0_1_is_refused():
    with pytest.raises(ValueError, match="pixel_offset must be in"):
        WorldModelConfig(pixel_offset=-0.5)


def test_vector_scale_divides_each_coordinates_error_by_its_batch_variance():
    from minidreamer.dreamer.world_model import reconstruction_error

    torch.manual_seed(0)
    rssm = RSSMConfig(deter_size=16, stoch_vars=2, stoch_classes=4, hidden=16)
    x = torch.randn(4, 6, 3) * torch.tensor([0.05, 1.0, 0.0])  # a small, a unit, a constant one
    recon = x + 0.1
    plain, scaled = (WorldModel(WorldModelConfig(mlp_units=16, mlp_layers=1, num_bins=31,
                                                 vector_scale=v), (3,), 2, rssm)
                     for v in (False, True))
    assert torch.allclose(reconstruction_error(plain, recon, x), torch.full((4, 6), 0.015))
    var = x.flatten(0, 1).var(0, correction=0).clamp(min=0.01)  # the constant's floor: 0.01
    expected = 0.5 * (0.01 / var).sum()
    assert var[0] == pytest.approx(0.01) and var[1] > 0.5  # 0.05^2 is under the floor
    assert torch.allclose(reconstruction_error(scaled, recon, x), expected.expand(4, 6))
    # frames are never scaled
    image = WorldModel(WorldModelConfig(cnn_depth=4, mlp_units=16, mlp_layers=1, num_bins=31,
                                        vector_scale=True), (1, 16, 16), 2, rssm)
    frames = torch.rand(2, 3, 1, 16, 16)
    assert torch.allclose(reconstruction_error(image, frames + 0.1, frames),
                          torch.full((2, 3), 0.5 * 0.01 * 256))


def test_the_continue_loss_is_the_plain_mean_over_steps():
    # With the head's output layer at zero every logit is 0 and every step's BCE is ln 2,
    # terminal or not, so the mean over B * T steps is ln 2 ([DV3]: terminal steps weigh the same).
    batch = image_batch()
    batch["is_terminal"][0, 2] = batch["is_terminal"][1, 4] = True
    torch.manual_seed(0)
    config = dataclasses.replace(TINY_WM, prior_heads=0.0)
    wm = WorldModel(config, (1, 16, 16), 3, TINY_RSSM)
    torch.nn.init.zeros_(wm.cont_head.net[-1].weight)
    torch.nn.init.zeros_(wm.cont_head.net[-1].bias)
    assert world_model_loss(wm, **batch)[1]["loss_cont"].item() == pytest.approx(np.log(2))


@pytest.mark.parametrize("dynamics", ["gru", "transformer"])
def test_prior_heads_adds_the_heads_losses_on_the_prior_features(dynamics):
    # Zero output layers: the reward head is uniform over its bins (two-hot CE = ln N for any
    # target) and p(cont) = 1/2 (BCE = ln 2), on posterior and prior features alike; so with
    # prior_heads w both terms are (1 + w) times their [DV3] value.
    batch = image_batch()
    for w in (0.0, 0.5):
        torch.manual_seed(0)
        config = WorldModelConfig(**{**TINY_WM.__dict__, "prior_heads": w, "dynamics": dynamics})
        wm = WorldModel(config, (1, 16, 16), 3, TINY_RSSM)
        for head in (wm.reward_head, wm.cont_head):
            torch.nn.init.zeros_(head.net[-1].weight)
            torch.nn.init.zeros_(head.net[-1].bias)
        terms = world_model_loss(wm, **batch)[1]
        assert terms["loss_reward"].item() == pytest.approx((1 + w) * np.log(TINY_WM.num_bins))
        assert terms["loss_cont"].item() == pytest.approx((1 + w) * np.log(2))
    with pytest.raises(ValueError, match="prior_heads must be in"):
        WorldModelConfig(prior_heads=-1.0)
