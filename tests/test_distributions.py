import math

import pytest
import torch
import torch.nn.functional as F
from torch.distributions import Categorical, kl_divergence

from minidreamer.blocks.categorical import (OneHotCategorical, categorical_kl, free_bits,
                                            kl_balance, sample_straight_through, unimix_logits)
from minidreamer.blocks.distributions import (symexp, symlog, twohot_bins, twohot_decode,
                                              twohot_encode, twohot_loss, twohot_mean)

# ---------------------------------------------------------------- symlog


def test_symexp_inverts_symlog_over_many_magnitudes():
    x = torch.tensor([-1e6, -1234.5, -1.0, -0.5, -1e-8, 0.0, 1e-8, 0.3, 1.0, 42.0, 1e6],
                     dtype=torch.float64)
    assert torch.allclose(symexp(symlog(x)), x, rtol=1e-12, atol=0)
    assert symlog(torch.tensor(0.0)) == 0


def test_symlog_hand_values():
    # symlog(e - 1) = ln(e - 1 + 1) = 1, and it is odd
    x = torch.tensor([math.e - 1, -(math.e - 1)], dtype=torch.float64)
    assert torch.allclose(symlog(x), torch.tensor([1.0, -1.0], dtype=torch.float64))
    assert torch.isclose(symexp(torch.tensor(1.0, dtype=torch.float64)),
                         torch.tensor(math.e - 1, dtype=torch.float64))
    # far out it is a log: symlog(1e6) = ln(1e6 + 1) ~ 13.8
    assert abs(symlog(torch.tensor(1e6)).item() - math.log(1e6 + 1)) < 1e-5


# ---------------------------------------------------------------- two-hot


def test_default_bins_are_255_from_minus_20_to_20():
    bins = twohot_bins()
    assert bins.shape == (255,)
    assert bins[0] == -20 and bins[-1] == 20
    assert abs(bins[127].item()) < 1e-6  # an odd count puts a bin exactly at 0
    assert torch.allclose(bins.diff(), torch.full((254,), 40 / 254), atol=1e-5)


@pytest.mark.parametrize("num_bins", [1, 0, -3, 2.0])
def test_bins_reject_too_few(num_bins):
    with pytest.raises(ValueError, match=rf"num_bins.*{num_bins!r}"):
        twohot_bins(num_bins)


def test_bins_reject_empty_range():
    with pytest.raises(ValueError, match=r"low=3.0, high=3.0"):
        twohot_bins(5, low=3.0, high=3.0)


def test_twohot_hand_computed():
    bins = torch.tensor([0.0, 1.0, 2.0, 3.0])
    # y = 1.25 lies between b_1 = 1 and b_2 = 2, a quarter of the way:
    #   w_1 = |2 - 1.25| / |2 - 1| = 0.75,  w_2 = |1 - 1.25| / |2 - 1| = 0.25
    y = torch.tensor([1.25, 2.0, 0.0, 3.0, -7.0, 9.0])
    expected = torch.tensor([
        [0.0, 0.75, 0.25, 0.0],
        [0.0, 0.0, 1.0, 0.0],  # on a bin: all weight there
        [1.0, 0.0, 0.0, 0.0],  # the bottom edge
        [0.0, 0.0, 0.0, 1.0],  # the top edge
        [1.0, 0.0, 0.0, 0.0],  # below the range: clipped to the first bin
        [0.0, 0.0, 0.0, 1.0],  # above the range: clipped to the last bin
    ])
    assert torch.allclose(twohot_encode(y, bins), expected)


def test_twohot_round_trip_is_exact_in_range():
    bins = twohot_bins(255).double()
    torch.manual_seed(0)
    y = (torch.rand(4, 50, dtype=torch.float64) * 2 - 1) * 20  # (B, T) in [-20, 20]
    w = twohot_encode(y, bins)
    assert w.shape == (4, 50, 255)
    assert torch.allclose(w.sum(-1), torch.ones(4, 50, dtype=torch.float64))
    assert ((w > 0).sum(-1) <= 2).all()
    assert torch.allclose(twohot_decode(w, bins), y, rtol=0, atol=1e-12)


def test_twohot_round_trip_float32_and_clipping():
    bins = twohot_bins()
    y = torch.tensor([[-25.0, -20.0, -3.3, 0.0], [0.07, 5.5, 20.0, 1e4]])  # (B, T)
    w = twohot_encode(y, bins)
    assert w.shape == (2, 4, 255)
    assert torch.allclose(w.sum(-1), torch.ones(2, 4))
    assert torch.allclose(twohot_decode(w, bins), y.clamp(-20, 20), atol=1e-5)
    assert w[0, 0, 0] == 1 and w[1, 3, -1] == 1


def test_twohot_mean_inverts_symlog_encoding():
    bins = twohot_bins()
    y = torch.tensor([-250.0, -1.0, 0.0, 0.5, 3.7, 1000.0])
    logits = twohot_encode(symlog(y), bins).log()  # a head that predicts exactly the two-hot
    assert torch.allclose(twohot_mean(logits, bins), y, rtol=1e-4, atol=1e-5)


def test_twohot_mean_averages_in_symlog_space():
    # bins [0, 1, 2, 3] in symlog space, half the mass on bin 0 and half on bin 2:
    # the mean is symexp(0.5 * 0 + 0.5 * 2) = symexp(1) = e - 1 ~ 1.718,
    # not the raw-space average 0.5 * symexp(0) + 0.5 * symexp(2) = (e^2 - 1) / 2 ~ 3.19
    bins = torch.tensor([0.0, 1.0, 2.0, 3.0])
    logits = torch.tensor([0.5, 0.0, 0.5, 0.0]).log()
    assert torch.isclose(twohot_mean(logits, bins), torch.tensor(math.e - 1))


def test_twohot_loss_is_soft_target_cross_entropy():
    bins = twohot_bins(41, low=-5.0, high=5.0)
    torch.manual_seed(1)
    logits = torch.randn(6, 41)  # (B, N)
    y = torch.randn(6) * 3
    target_probs = twohot_encode(y, bins)
    expected = F.cross_entropy(logits, target_probs, reduction="none")
    loss = twohot_loss(logits, y, bins)
    assert loss.shape == (6,)
    assert torch.allclose(loss, expected, atol=1e-6)


def test_twohot_loss_shapes_and_detached_target():
    bins = twohot_bins()
    logits = torch.zeros(2, 3, 255, requires_grad=True)  # (B, T, N)
    y = torch.ones(2, 3, requires_grad=True)
    loss = twohot_loss(logits, y, bins)
    assert loss.shape == (2, 3)
    assert twohot_mean(logits, bins).shape == (2, 3)
    loss.sum().backward()
    assert y.grad is None and logits.grad.abs().sum() > 0


def test_twohot_loss_gradient_small_at_perfect_prediction():
    bins = twohot_bins()
    y = symlog(torch.tensor([2.0]))
    perfect = (twohot_encode(y, bins) + 1e-8).log().requires_grad_()
    wrong = (twohot_encode(symlog(torch.tensor([-5.0])), bins) + 1e-8).log().requires_grad_()
    twohot_loss(perfect, y, bins).sum().backward()
    twohot_loss(wrong, y, bins).sum().backward()
    # d loss / d logits = softmax(logits) - twohot(y): ~0 when they agree, ~sqrt(2) apart
    assert perfect.grad.norm() < 1e-5
    assert wrong.grad.norm() > 1.0


def fit_logits(targets_symlog, bins, steps=150):
    """Adam on one shared logits vector against a batch of two-hot targets."""
    torch.manual_seed(0)
    logits = torch.zeros(len(bins), requires_grad=True)
    opt = torch.optim.Adam([logits], lr=0.2)
    for _ in range(steps):
        loss = twohot_loss(logits.expand(len(targets_symlog), -1), targets_symlog, bins).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return logits.detach()


def test_fit_reaches_target_mean():
    bins = twohot_bins()
    logits = fit_logits(symlog(torch.tensor([3.7])), bins)
    assert abs(twohot_mean(logits, bins).item() - 3.7) < 0.05


def test_fit_bimodal_target_keeps_both_modes():
    # y in {-1, +1} with equal probability: the best head puts half its mass near each mode,
    # and its mean is 0 although 0 itself is never observed
    bins = twohot_bins()
    y = symlog(torch.tensor([-1.0, 1.0]))
    probs = fit_logits(y, bins).softmax(-1)
    for mode in y:
        near = (bins - mode).abs() < 0.5
        assert probs[near].sum() > 0.4
    assert probs[bins.abs() < 0.3].sum() < 0.05
    assert abs(symexp(twohot_decode(probs, bins)).item()) < 0.05


# ---------------------------------------------------------------- categoricals


def test_unimix_floor_and_normalisation():
    logits = torch.tensor([[100.0, -100.0, -100.0, -100.0], [0.0, 0.0, 0.0, 0.0]])
    log_p = unimix_logits(logits, unimix=0.01)
    probs = log_p.exp()
    assert torch.allclose(probs.sum(-1), torch.ones(2))
    assert (probs >= 0.01 / 4 * (1 - 1e-5)).all()
    # (1 - 0.01) * 1 + 0.01 / 4 on the winner, 0.01 / 4 elsewhere
    assert torch.allclose(probs[0], torch.tensor([0.9925, 0.0025, 0.0025, 0.0025]))
    assert torch.allclose(unimix_logits(logits, 0.0), logits.log_softmax(-1))


@pytest.mark.parametrize("bad", [-0.1, 1.5])
def test_unimix_rejects_bad_weight(bad):
    with pytest.raises(ValueError, match=rf"unimix.*{bad!r}"):
        unimix_logits(torch.zeros(3), bad)


def test_straight_through_sample_is_one_hot_with_gradients():
    torch.manual_seed(0)
    logits = torch.randn(5, 3, 4, requires_grad=True)  # (B, S, V)
    sample = OneHotCategorical(logits).sample()
    assert sample.shape == (5, 3, 4)
    assert ((sample == 0) | (sample == 1)).all()
    assert (sample.sum(-1) == 1).all()
    (sample * torch.randn(5, 3, 4)).sum().backward()
    assert logits.grad.abs().sum() > 0


def test_straight_through_gradient_is_that_of_the_probabilities():
    logits = torch.randn(2, 6, requires_grad=True)
    w = torch.randn(2, 6)
    (sample_straight_through(logits) * w).sum().backward()
    grad_st = logits.grad.clone()
    logits.grad = None
    (logits.softmax(-1) * w).sum().backward()
    assert torch.allclose(grad_st, logits.grad)


def test_sample_frequencies_match_probabilities():
    torch.manual_seed(0)
    logits = torch.tensor([2.0, 0.0, -1.0]).expand(20000, 3)
    dist = OneHotCategorical(logits, unimix=0.0)
    freq = dist.sample().mean(0)
    assert torch.allclose(freq, dist.probs[0], atol=0.015)


def test_sample_never_draws_a_zero_probability_class_and_keeps_each_variable_apart():
    torch.manual_seed(0)
    probs = torch.tensor([[0.5, 0.0, 0.5, 0.0], [0.0, 0.0, 0.0, 1.0]])  # (S=2, V=4)
    logits = probs.clamp(min=1e-30).log().expand(5000, 2, 4)
    sample = sample_straight_through(logits)  # (5000, 2, 4)
    freq = sample.mean(0)
    assert sample.sum(-1).eq(1).all()
    assert freq[0, 1] == 0 and freq[0, 3] == 0 and freq[1, 3] == 1
    assert abs(freq[0, 0].item() - 0.5) < 0.03


def test_twohot_loss_clips_targets_beyond_the_bins_like_the_encoding():
    bins = twohot_bins(11, low=-2.0, high=2.0)
    logits = torch.randn(4, 11)
    y = torch.tensor([-7.0, -2.0, 2.0, 9.0])
    expected = -(twohot_encode(y, bins) * logits.log_softmax(-1)).sum(-1)
    assert torch.allclose(twohot_loss(logits, y, bins), expected, atol=1e-6)


def test_mode_log_prob_entropy():
    torch.manual_seed(0)
    raw = torch.randn(7, 5)  # (B, A): a discrete actor
    dist = OneHotCategorical(raw, unimix=0.01)
    mode = dist.mode()
    assert (mode.argmax(-1) == raw.argmax(-1)).all() and (mode.sum(-1) == 1).all()
    all_classes = torch.eye(5)[:, None, :]  # (A, 1, A): each class as a one-hot
    log_probs = dist.log_prob(all_classes)  # (A, B)
    assert torch.allclose(dist.log_prob(mode), log_probs.max(0).values)
    assert torch.allclose(dist.log_prob(mode), dist.logits.max(-1).values)
    assert torch.allclose(dist.entropy(), Categorical(probs=dist.probs).entropy(), atol=1e-6)
    plain = OneHotCategorical(raw, unimix=0.0)
    assert torch.allclose(plain.entropy(), Categorical(logits=raw).entropy(), atol=1e-6)
    assert torch.allclose(plain.log_prob(mode), Categorical(logits=raw).log_prob(raw.argmax(-1)))


def test_latent_shapes_s_by_v():
    dist = OneHotCategorical(torch.randn(2, 3, 8, 16))  # (B, T, S, V)
    assert dist.sample().shape == (2, 3, 8, 16)
    assert dist.entropy().shape == (2, 3, 8)
    assert dist.log_prob(dist.mode()).shape == (2, 3, 8)


# ---------------------------------------------------------------- KL


def test_categorical_kl_matches_torch_and_sums_variables():
    torch.manual_seed(0)
    a, b = torch.randn(2, 3, 4, 6), torch.randn(2, 3, 4, 6)  # (B, T, S, V)
    expected = kl_divergence(Categorical(logits=a), Categorical(logits=b)).sum(-1)
    kl = categorical_kl(a, b)
    assert kl.shape == (2, 3)
    assert torch.allclose(kl, expected, atol=1e-6)
    assert torch.allclose(categorical_kl(a, a), torch.zeros(2, 3), atol=1e-6)
    assert (kl > 0).all()


def test_categorical_kl_rejects_missing_variable_dim():
    with pytest.raises(ValueError, match=r"\(\.\.\., S, V\).*\(6,\)"):
        categorical_kl(torch.zeros(6), torch.zeros(6))


def kl_per_variable(kl_each, variables=4):
    """Logits whose KL is ``kl_each`` nats in each variable: q = one class surely, p(that) = e^-k.

    KL[q || p] = 1 * (log 1 - log e^-k) = k.
    """
    q = torch.tensor([0.0, -1e4], dtype=torch.float64)
    p = torch.tensor([math.exp(-kl_each), 1 - math.exp(-kl_each)], dtype=torch.float64).log()
    return q.expand(variables, 2), p.expand(variables, 2)  # (S, V)


def test_free_bits_clip_after_summing_variables():
    q, p = kl_per_variable(0.3)  # 4 x 0.3 = 1.2 > 1: unchanged (per variable it would be 4.0)
    assert torch.isclose(categorical_kl(q, p), torch.tensor(1.2, dtype=torch.float64))
    assert torch.isclose(free_bits(categorical_kl(q, p)), torch.tensor(1.2, dtype=torch.float64))
    q, p = kl_per_variable(0.2)  # 4 x 0.2 = 0.8 < 1: clipped to exactly 1
    assert free_bits(categorical_kl(q, p)) == 1.0
    losses = kl_balance(q, p)
    assert losses.loss_dyn == 1.0 and losses.loss_rep == 1.0


def test_kl_balance_stop_gradients():
    torch.manual_seed(0)
    post = (3 * torch.randn(2, 4, 8)).requires_grad_()  # (B, S, V)
    prior = (3 * torch.randn(2, 4, 8)).requires_grad_()
    loss_dyn, loss_rep = kl_balance(post, prior)
    assert loss_dyn.shape == (2,) and (loss_dyn > 1).all()  # above free bits: gradients flow
    assert torch.allclose(loss_dyn, loss_rep)  # same value, different gradients
    g_post, g_prior = torch.autograd.grad(loss_dyn.sum(), [post, prior], allow_unused=True)
    assert g_post is None and g_prior.abs().sum() > 0
    g_post, g_prior = torch.autograd.grad(loss_rep.sum(), [post, prior], allow_unused=True)
    assert g_prior is None and g_post.abs().sum() > 0


def test_free_bits_silence_gradients_below_one_nat():
    post = torch.zeros(3, 4, 8, requires_grad=True)
    prior = (0.01 * torch.randn(3, 4, 8)).requires_grad_()  # nearly equal: KL << 1
    loss_dyn, loss_rep = kl_balance(post, prior)
    assert (loss_dyn == 1).all() and (loss_rep == 1).all()
    (loss_dyn + loss_rep).sum().backward()
    assert (prior.grad == 0).all() and (post.grad == 0).all()


def test_sampling_with_given_probs_and_without_autograd_draws_the_same_one_hots():
    from minidreamer.blocks.categorical import sample_straight_through
    logits = torch.randn(64, 8, 5, requires_grad=True)
    torch.manual_seed(3)
    plain = sample_straight_through(logits)
    torch.manual_seed(3)
    given = sample_straight_through(logits, logits.softmax(-1))
    with torch.no_grad():
        torch.manual_seed(3)
        free = sample_straight_through(logits)
    assert torch.equal(plain, given) and torch.equal(plain.detach(), free)
    assert not free.requires_grad and plain.requires_grad
    ref = torch.nn.functional.one_hot(plain.detach().argmax(-1), 5).float()
    assert torch.equal(free, ref)  # the scatter-built one-hot is F.one_hot's
    dist = OneHotCategorical(logits.detach())
    mode = dist.mode()
    assert torch.equal(mode, torch.nn.functional.one_hot(dist.logits.argmax(-1), 5).float())
