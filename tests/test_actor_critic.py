import pytest
import torch

from minidreamer.blocks.distributions import BoundedNormal
from minidreamer.dreamer.actor_critic import (Actor, ActorCriticConfig, Critic, MAX_STD, MIN_STD,
                                              UNIMIX)
from minidreamer.dreamer.returns import ReturnNorm, lambda_return


def test_lambda_return_by_hand():
    # H = 3, gamma = 0.5, lambda = 0.5, rewards r1..r3 = 1, 2, 3, continues 1, 1, 0,
    # values v0..v3 = 10, 20, 30, 40.
    # R_3 = v_3 = 40 (never used: c_3 = 0 cuts it)
    # R_2 = r_3 + 0.5 * 0 * (...)                      = 3
    # R_1 = r_2 + 0.5 * 1 * (0.5 * v_2 + 0.5 * R_2)    = 2 + 0.5 * (15 + 1.5)  = 10.25
    # R_0 = r_1 + 0.5 * 1 * (0.5 * v_1 + 0.5 * R_1)    = 1 + 0.5 * (10 + 5.125) = 8.5625
    ret = lambda_return(torch.tensor([[1.0, 2.0, 3.0]]), torch.tensor([[1.0, 1.0, 0.0]]),
                        torch.tensor([[10.0, 20.0, 30.0, 40.0]]), discount=0.5, lambda_=0.5)
    assert torch.allclose(ret, torch.tensor([[8.5625, 10.25, 3.0]]))


def test_lambda_limits():
    r, c = torch.rand(4, 5), torch.ones(4, 5)
    v = torch.rand(4, 6)
    td = lambda_return(r, c, v, 0.9, 0.0)  # lambda = 0: one-step TD targets
    assert torch.allclose(td, r + 0.9 * v[:, 1:])
    mc = lambda_return(r, c, v, 0.9, 1.0)  # lambda = 1: discounted rewards + bootstrap at H
    disc = 0.9 ** torch.arange(5.0)
    assert torch.allclose(mc[:, 0], (r * disc).sum(1) + 0.9**5 * v[:, -1])
    with pytest.raises(ValueError, match="H\\+1 = 6"):
        lambda_return(r, c, v[:, :5], 0.9, 0.9)


def test_return_norm_percentiles_and_floor():
    norm = ReturnNorm(decay=0.0)  # no memory: the scale of this batch alone
    small = torch.linspace(0, 0.5, 101)
    assert norm.update(small) == 1.0  # a range of 0.45 is floored at 1
    big = torch.linspace(0, 100, 101)
    assert torch.isclose(norm.update(big), torch.tensor(90.0))  # Per95 - Per5 = 95 - 5
    outlier = torch.cat([torch.linspace(0, 10, 1000), torch.tensor([1e6])])
    assert norm.update(outlier) < 10  # a single jackpot barely moves the percentiles
    ema = ReturnNorm(decay=0.99)
    ema.update(big)
    assert torch.isclose(ema.range, torch.tensor(0.9))  # 0.01 * 90


def test_actor_distributions():
    cfg = ActorCriticConfig(units=16, layers=1)
    actor = Actor(cfg, 8, 3, discrete=True)
    dist = actor(torch.randn(5, 8))
    a = dist.sample()
    assert a.shape == (5, 3) and torch.all(a.sum(-1) == 1)
    assert torch.all(dist.probs >= UNIMIX / 3 - 1e-6)
    cont = Actor(cfg, 8, 2, discrete=False)(torch.randn(5, 8))
    x = cont.sample()
    assert x.shape == (5, 2) and x.abs().max() <= 1
    assert cont.log_prob(x).shape == (5,) and cont.entropy().shape == (5,)
    std = cont.dist.stddev
    assert torch.all((std >= MIN_STD) & (std <= MAX_STD))


def test_entropy_bonus_sign():
    # Gradient descent on -eta * H must raise the entropy of a peaked policy.
    logits = torch.tensor([[4.0, 0.0, 0.0]], requires_grad=True)
    from minidreamer.blocks.categorical import OneHotCategorical
    (-3e-4 * OneHotCategorical(logits).entropy().sum()).backward()
    assert logits.grad[0, 0] > 0  # descending lowers the dominant logit: flatter, more entropy


def test_bounded_normal_clips_forward_passes_gradient():
    mean = torch.tensor([0.99], requires_grad=True)
    dist = BoundedNormal(mean, torch.tensor([1.0]))
    torch.manual_seed(0)
    x = dist.sample()
    assert x.abs().max() <= 1
    x.sum().backward()
    assert mean.grad.item() == 1.0


def test_critic_targets_and_slow_copy():
    cfg = ActorCriticConfig(units=16, layers=1, num_bins=41)
    critic = Critic(cfg, 4)
    feats = torch.randn(2, 3, 4)
    assert torch.allclose(critic.value(feats), torch.zeros(2, 3), atol=1e-5)  # zero init
    opt = torch.optim.Adam(critic.net.parameters(), 1e-2)
    target = torch.full((2, 3), 5.0)
    for _ in range(200):
        loss = critic.loss(critic.net(feats), target, critic.value(feats, slow=True)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        critic.update_slow(decay=0.5)
    assert torch.allclose(critic.value(feats), target, atol=0.3)
    assert torch.allclose(critic.value(feats, slow=True), target, atol=0.6)
    assert all(p.grad is None for p in critic.slow.parameters())


def test_return_norm_percentiles_from_one_sort_equal_two_quantile_calls():
    torch.manual_seed(0)
    returns = torch.randn(64, 15) * 7
    norm = ReturnNorm(decay=0.0)  # the range is then this batch's alone
    norm.update(returns)
    flat = returns.flatten()
    expected = torch.quantile(flat, 0.95) - torch.quantile(flat, 0.05)
    assert torch.allclose(norm.range, expected)
