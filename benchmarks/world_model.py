"""Time one world-model update at the `small` sizes, against a plain loop written the obvious way.

    python benchmarks/world_model.py [--updates 20]

Both compute the same loss on the same batch (the reference is checked against the library to a
tolerance first). The library batches every per-frame network over B*T frames (encoder, decoder,
heads) and runs only the GRU step in a Python loop; the reference calls the encoder, the
posterior, the heads and the decoder inside the time loop, one step at a time, and builds its
distributions with torch.distributions, as a first implementation usually does. The ratio is
measured in one run, on this machine; no timing is asserted anywhere.
"""

import argparse
import os
import time

import torch
import torch.nn.functional as F
from torch.distributions import Categorical, kl_divergence

from minidreamer import machine
from minidreamer.blocks.distributions import symlog, twohot_loss
from minidreamer.dreamer.rssm import RSSMConfig, State
from minidreamer.dreamer.world_model import WorldModel, WorldModelConfig, world_model_loss

# The sizes notebook 02 trains with under the `small` preset.
WM = WorldModelConfig(cnn_depth=16, mlp_units=128, lr=1e-3)
RSSM = RSSMConfig(deter_size=128, stoch_vars=8, stoch_classes=8, hidden=128)
B, T, SIZE, A = 16, 16, 32, 3


def reference_loss(model: WorldModel, obs, action, reward, is_first, is_terminal):
    """The same loss, one time step at a time, with torch.distributions."""
    dyn, c = model.dynamics, model.config
    S, V = dyn.config.stoch_vars, dyn.config.stoch_classes
    state = dyn.initial(obs.shape[0])
    prev = torch.zeros_like(action[:, 0])
    image = rew = cont = kl_dyn = kl_rep = 0.0
    for t in range(obs.shape[1]):
        first = is_first[:, t]
        init = dyn.initial(obs.shape[0])
        state = State(*(torch.where(first.view(-1, *[1] * (x.dim() - 1)), i, x)
                        for i, x in zip((init.deter, init.stoch, init.logits),
                                        (state.deter, state.stoch, state.logits))))
        prev = torch.where(first[:, None], torch.zeros_like(prev), prev)
        # the prior of this step: its logits are all the loss needs (no sample is drawn, so the
        # random draws of the posterior below are the library's, in the same order)
        deter = dyn.recur(state, prev)
        prior_probs = 0.99 * dyn.prior_net(deter).view(-1, S, V).softmax(-1) + 0.01 / V
        prior = State(deter, None, prior_probs.log())
        x = model.preprocess(obs[:, t:t + 1])[:, 0]
        embed = model.encoder(x)
        logits = dyn.post_net(torch.cat([prior.deter, embed], -1)).view(-1, S, V)
        probs = 0.99 * logits.softmax(-1) + 0.01 / V
        # inverse-CDF draw, written out: the number of cumulative sums at or below a uniform
        cdf = probs.detach().cumsum(-1)
        u = torch.rand(*cdf.shape[:-1], 1) * cdf[..., -1:]
        sample = F.one_hot((cdf <= u).sum(-1).clamp(max=V - 1), V).float()
        stoch = sample + probs - probs.detach()
        state = State(prior.deter, stoch, probs.log())
        feat = state.features()
        image = image + 0.5 * (model.decoder(feat) - x).pow(2).sum((1, 2, 3)).mean()
        rew = rew + twohot_loss(model.reward_head(feat), symlog(reward[:, t]), model.bins).mean()
        cont = cont + F.binary_cross_entropy_with_logits(
            model.cont_head(feat).squeeze(-1), 1.0 - is_terminal[:, t].float())
        post_d, prior_d = Categorical(logits=state.logits), Categorical(logits=prior.logits)
        sg_post, sg_prior = (Categorical(logits=state.logits.detach()),
                             Categorical(logits=prior.logits.detach()))
        kl_dyn = kl_dyn + kl_divergence(sg_post, prior_d).sum(-1).clamp(min=c.free_nats).mean()
        kl_rep = kl_rep + kl_divergence(post_d, sg_prior).sum(-1).clamp(min=c.free_nats).mean()
        prev = action[:, t]
    T = obs.shape[1]
    return (image + rew + cont) / T + (c.beta_dyn * kl_dyn + c.beta_rep * kl_rep) / T


def make_batch():
    obs = torch.randint(0, 256, (B, T, 1, SIZE, SIZE), dtype=torch.uint8)
    action = F.one_hot(torch.randint(0, A, (B, T)), A).float()
    is_first = torch.zeros(B, T, dtype=torch.bool)
    is_first[:, 0] = True
    return dict(obs=obs, action=action, reward=torch.randn(B, T), is_first=is_first,
                is_terminal=torch.zeros(B, T, dtype=torch.bool))


def time_update(model, opt, loss_fn, batch, updates):
    def step():
        loss = loss_fn(model, **batch)
        loss = loss[0] if isinstance(loss, tuple) else loss
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step()  # warm-up
    start = time.perf_counter()
    for _ in range(updates):
        step()
    return (time.perf_counter() - start) / updates


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=20, help="timed updates per variant")
    args = parser.parse_args()
    torch.manual_seed(0)
    model = WorldModel(WM, (1, SIZE, SIZE), A, RSSM)
    batch = make_batch()
    torch.manual_seed(1)
    lib = world_model_loss(model, **batch)[0].item()
    torch.manual_seed(1)
    ref = reference_loss(model, **batch).item()
    agree = "agree" if abs(lib - ref) < 1e-3 * abs(ref) else "DIFFER: the comparison is not fair"
    print(f"loss on one batch, same seed: library {lib:.3f}, reference {ref:.3f} ({agree})")
    opt = torch.optim.Adam(model.parameters(), WM.lr)
    lib_s = time_update(model, opt, world_model_loss, batch, args.updates)
    ref_s = time_update(model, opt, reference_loss, batch, args.updates)

    def bf16_loss(model, **batch):  # the library's loss as the loops run it in bf16
        with machine.autocast(torch.bfloat16, "cpu"):
            return world_model_loss(model, **batch)

    bf16_s = time_update(model, opt, bf16_loss, batch, args.updates)
    steps = B * T
    print(f"machine: {os.cpu_count()} CPU cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads; batch {B}x{T} frames of {SIZE}x{SIZE}")
    print(f"{'':24s}{'s / update':>12s}{'replayed steps / s':>20s}")
    print(f"{'minidreamer':24s}{lib_s:12.3f}{steps / lib_s:20.0f}")
    print(f"{'plain reference loop':24s}{ref_s:12.3f}{steps / ref_s:20.0f}")
    print(f"{'minidreamer in bf16':24s}{bf16_s:12.3f}{steps / bf16_s:20.0f}")
    print(f"speed-up: {ref_s / lib_s:.2f}x; bf16 / float32: {lib_s / bf16_s:.2f}x faster "
          f"(machine.precision('auto') takes bf16 here only for larger models)")


if __name__ == "__main__":
    main()
