import pytest
import torch
import torch.nn.functional as F

from minidreamer.dreamer.rssm import RSSM, NormGRUCell, RSSMConfig, State

CFG = RSSMConfig(deter_size=16, stoch_vars=4, stoch_classes=5, hidden=12)
B, T, E, A = 3, 6, 7, 2


def make():
    torch.manual_seed(0)
    return RSSM(CFG, embed_size=E, action_size=A)


def test_shapes_of_every_method():
    rssm = make()
    init = rssm.initial(B)
    assert init.deter.shape == (B, 16) and init.stoch.shape == (B, 4, 5)
    prior = rssm.img_step(init, torch.zeros(B, A))
    assert prior.logits.shape == (B, 4, 5) and prior.features().shape == (B, 16 + 20)
    assert torch.all(prior.stoch.sum(-1) == 1)  # one-hot per variable
    post, prior = rssm.obs_step(init, torch.zeros(B, A), torch.randn(B, E), torch.zeros(B, dtype=bool))
    assert post.deter.shape == (B, 16) and torch.equal(post.deter, prior.deter)
    is_first = torch.zeros(B, T, dtype=torch.bool)
    posts, priors = rssm.observe(torch.randn(B, T, E), torch.randn(B, T, A), is_first)
    assert posts.stoch.shape == (B, T, 4, 5) and priors.deter.shape == (B, T, 16)
    states, actions = rssm.imagine(posts.map(lambda x: x[:, -1]), lambda s: torch.zeros(B, A), 5)
    assert states.deter.shape == (B, 6, 16) and actions.shape == (B, 6, A)


def test_is_first_resets_to_the_initial_state():
    rssm = make()
    embed, action = torch.randn(B, E), torch.randn(B, A)
    other = State(torch.randn(B, 16), F.one_hot(torch.randint(0, 5, (B, 4)), 5).float(),
                  torch.randn(B, 4, 5))
    first = torch.tensor([True, False, True])
    post_a, _ = rssm.obs_step(other, action, embed, first)
    post_b, _ = rssm.obs_step(rssm.initial(B), torch.zeros(B, A), embed, torch.ones(B, dtype=bool))
    assert torch.allclose(post_a.deter[first], post_b.deter[first])
    assert not torch.allclose(post_a.deter[1], post_b.deter[1])


def test_observe_feeds_the_previous_action():
    rssm = make()
    embed, action = torch.randn(B, T, E), torch.randn(B, T, A)
    is_first = torch.zeros(B, T, dtype=torch.bool)

    def observe(action):
        torch.manual_seed(1)  # the same posterior samples in every call
        return rssm.observe(embed, action, is_first)

    base, _ = observe(action)
    later = action.clone()
    later[:, -1] += 5.0  # the action after the last frame influences nothing observed
    same, _ = observe(later)
    assert torch.allclose(base.deter, same.deter)
    earlier = action.clone()
    earlier[:, 0] += 5.0  # the first action shapes h from step 1 on, not at step 0
    moved, _ = observe(earlier)
    assert torch.allclose(base.deter[:, 0], moved.deter[:, 0])
    assert not torch.allclose(base.deter[:, 1], moved.deter[:, 1])


def test_gru_update_gate_starts_closed():
    cell = NormGRUCell(4, 8)
    h = torch.randn(32, 8)
    out = cell(torch.randn(32, 4), h)
    # u = sigmoid(LN(.) - 1) is about 0.27 on average, so h' stays nearer h than a fresh tanh
    assert (out - h).abs().mean() < (torch.tanh(torch.randn(32, 8)) - h).abs().mean()


def test_gradients_reach_everything_through_observe():
    rssm = make()
    posts, priors = rssm.observe(torch.randn(B, T, E), torch.randn(B, T, A),
                                 torch.zeros(B, T, dtype=torch.bool))
    (posts.features().sum() + priors.logits.sum()).backward()
    for name, p in rssm.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("field,value", [("deter_size", 0), ("stoch_classes", 1),
                                         ("stoch_vars", -2), ("unimix", 1.0)])
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=field if field != "stoch_classes" else "out of range"):
        RSSMConfig(**{field: value})
    with pytest.raises(ValueError, match="out of range"):
        RSSMConfig(stoch_vars=512, stoch_classes=512)


def test_observe_equals_obs_step_run_over_the_sequence(monkeypatch):
    """observe computes the prior after its loop (it reads h alone): the same posteriors, prior
    logits and h as obs_step step by step. Sampling is made deterministic (the mode) so that the
    two orders of random draws cannot differ; gradients are compared too."""
    from minidreamer.blocks.categorical import OneHotCategorical
    monkeypatch.setattr(OneHotCategorical, "sample", OneHotCategorical.mode)
    rssm = make()
    embed = torch.randn(B, T, E, requires_grad=True)
    action = torch.randn(B, T, A)
    is_first = torch.zeros(B, T, dtype=torch.bool)
    is_first[:, 0] = is_first[1, 3] = True  # a reset inside a segment
    posts, priors = rssm.observe(embed, action, is_first)
    state, prev, ref_posts, ref_priors = rssm.initial(B), torch.zeros(B, A), [], []
    for t in range(T):
        state, prior = rssm.obs_step(state, prev, embed[:, t], is_first[:, t])
        ref_posts.append(state)
        ref_priors.append(prior)
        prev = action[:, t]
    ref_post, ref_prior = State.stack(ref_posts), State.stack(ref_priors)
    for a, b in [(posts.deter, ref_post.deter), (posts.stoch, ref_post.stoch),
                 (posts.logits, ref_post.logits), (priors.logits, ref_prior.logits),
                 (priors.stoch, ref_prior.stoch)]:
        assert torch.allclose(a, b, atol=1e-6)
    grads = torch.autograd.grad((posts.logits.sum() + priors.logits.pow(2).sum()), embed)[0]
    ref = torch.autograd.grad((ref_post.logits.sum() + ref_prior.logits.pow(2).sum()), embed)[0]
    assert torch.allclose(grads, ref, atol=1e-5)
