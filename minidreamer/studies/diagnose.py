"""Why a run has not learned: what its replay, its world model and its actor say.

    python -m minidreamer diagnose runs/my_env

An agent that stays at random play fails in one of a few places, and each can be read off the
run folder without training anything more:

1. **The replay**: did the agent ever meet a reward? The rewarded steps it holds (positive and
   negative), the best episode return, how many episodes ended by termination (reaching a goal,
   or failing) rather than by the time limit. An agent whose replay holds no success has
   nothing to learn from; the cure is exploration or budget, not the model.
2. **The reward head**: on the replay's rewarded steps, does the world model predict a reward of
   the right sign and at least half its size, (a) with the frame in view (the posterior), and
   (b) one step ahead, from the frames before and the action taken (the prior: what the actor's
   dreams use)? Right with the frame but wrong ahead means the model cannot tell from the past
   which action pays: a memory or a credit problem. Each sign's accuracy is averaged over
   positive and negative steps separately, so a head that always says "+" scores 0.5, not the
   share of the commoner sign, and one that says "0" (or a tiny reward everywhere) scores 0.
3. **The actor**: its entropy at the first and last evaluations, beside the entropy of the
   uniform policy (discrete actions). An entropy near zero before the first success is a policy
   that stopped exploring.
4. **The return normaliser**: the scale S = max(1, P95 - P5) the advantages are divided by
   [DV3 Sec. 3], beside the imagined return. While S sits at its floor of 1, a return range far
   below 1 gives advantages far below the entropy bonus's weight.
5. **The decoder** (frames only): does the world model draw what moves? The pixels of replayed
   frames that differ from the replay's usual frame (its per-pixel median) are the objects; the
   decoder's error on them is set beside how much they differ from the usual frame (its
   ``object_contrast``: what a model that draws only the usual frame errs by). An
   ``object_error`` near the contrast is a model blind to the objects, whose latent can hold
   no reward that depends on them.

References:
    [DV3] Hafner et al., "Mastering Diverse Domains through World Models", arXiv:2301.04104.

Introduced in: notebooks/06_your_env.ipynb
"""

from __future__ import annotations

import json
import math
import os

import numpy as np
import torch

from minidreamer.dreamer.world_model import batch_to_torch

WINDOW = 16  # frames filtered before a rewarded step: the run's seq_len at most


def chronological(replay) -> list[dict[str, np.ndarray]]:
    """Per stream (the training streams only), every field in the order it was written.

    Introduced in: notebooks/06_your_env.ipynb
    """
    out = []
    for s in range(replay.streams):
        n, cap = int(replay.filled[s]), replay.stream_capacity
        order = np.arange(n) if n < cap else (int(replay.head[s]) + np.arange(cap)) % cap
        out.append({k: v[s][order] for k, v in replay.data.items()})
    return out


def replay_summary(streams: list[dict[str, np.ndarray]]) -> dict:
    """What rewards and episode ends the replay holds (check 1); episodes are the whole ones.

    Introduced in: notebooks/06_your_env.ipynb
    """
    returns, terminated, episodes = [], 0, 0
    for d in streams:
        starts = np.flatnonzero(d["is_first"])
        for a, b in zip(starts, list(starts[1:]) + [len(d["reward"])]):
            last = b == len(d["reward"])  # the episode still running when training stopped
            if b - a < 2 or (last and not d["is_terminal"][a:b].any()):
                continue
            returns.append(float(d["reward"][a + 1:b].sum()))  # a reset frame carries no reward
            terminated += int(d["is_terminal"][a:b].any())
            episodes += 1
    rewards = np.concatenate([d["reward"] for d in streams])
    return {"steps": int(len(rewards)), "positive_steps": int((rewards > 0).sum()),
            "negative_steps": int((rewards < 0).sum()), "episodes": episodes,
            "terminated": terminated,
            "best_return": max(returns) if returns else float("nan"),
            "mean_return": float(np.mean(returns)) if returns else float("nan")}


def rewarded_windows(streams, window: int, limit: int, rng) -> dict[str, np.ndarray]:
    """Up to ``limit`` windows of ``window`` steps, each ending at a step whose reward is not 0
    and differs from the stream's most common reward (MountainCar's -1 at every step is not a
    reward event); positive and negative ends drawn in equal numbers where both exist.

    Introduced in: notebooks/06_your_env.ipynb
    """
    ends = []
    for s, d in enumerate(streams):
        r = d["reward"]
        values, counts = np.unique(r, return_counts=True)
        usual = values[counts.argmax()]
        idx = np.flatnonzero((r != 0) & (r != usual))
        ends += [(s, int(i)) for i in idx if i >= window - 1]
    if not ends:
        return {}
    sign = np.array([np.sign(streams[s]["reward"][i]) for s, i in ends])
    picks = []
    for value in (1.0, -1.0):
        of_sign = np.flatnonzero(sign == value)
        take = min(len(of_sign), limit // 2 if (sign == -value).any() else limit)
        picks += list(rng.choice(of_sign, take, replace=False))
    keys = ("obs", "action", "reward", "is_first", "is_terminal")
    batch = {k: np.stack([streams[ends[p][0]][k][ends[p][1] - window + 1:ends[p][1] + 1]
                          for p in picks]) for k in keys}
    return batch


def balanced_sign_accuracy(predicted: np.ndarray, target: np.ndarray) -> float:
    """Mean over the signs present in ``target`` of the share of its steps predicted with that
    sign and at least half the size (a head that predicts a little of every reward, everywhere,
    is not right: a goal's reward of 0.6 predicted as 0.003 counts as missed).

    Introduced in: notebooks/06_your_env.ipynb
    """
    hit = predicted * np.sign(target) >= 0.5 * np.abs(target)
    right = [hit[target > 0].mean() if (target > 0).any() else None,
             hit[target < 0].mean() if (target < 0).any() else None]
    right = [r for r in right if r is not None]
    return float(np.mean(right)) if right else float("nan")


@torch.no_grad()
def reward_sign_check(agent, streams, window: int = WINDOW, limit: int = 256,
                      seed: int = 0) -> dict:
    """Check 2: the reward head's sign on rewarded steps, posterior and one step ahead.

    Introduced in: notebooks/06_your_env.ipynb
    """
    from minidreamer.dreamer.imagine import open_loop

    batch = rewarded_windows(streams, window, limit, np.random.default_rng(seed))
    if not batch:
        return {"rewarded_windows": 0}
    wm = agent.world_model
    data = batch_to_torch(batch, agent.device)
    embed = wm.encoder(wm.preprocess(data["obs"]))
    post, _ = wm.dynamics.observe(embed, data["action"], data["is_first"])
    target = batch["reward"][:, -1]
    posterior = wm.reward(post.features()[:, -1]).float().cpu().numpy()
    _, prior = open_loop(wm, data["obs"], data["action"], data["is_first"], window - 1)
    ahead = wm.reward(prior.features()[:, -1]).float().cpu().numpy()
    return {"rewarded_windows": int(len(target)), "positive": int((target > 0).sum()),
            "negative": int((target < 0).sum()),
            "sign_posterior": balanced_sign_accuracy(posterior, target),
            "sign_one_step_ahead": balanced_sign_accuracy(ahead, target)}


@torch.no_grad()
def decoder_check(agent, streams, window: int = WINDOW, windows: int = 32, seed: int = 0,
                  threshold: int = 48) -> dict:
    """Check 5: the decoder's mean error (0-255 units) on the pixels that differ from the
    replay's per-pixel median frame by more than ``threshold`` (summed over channels), beside
    their difference from it, and on the other pixels; ``{}`` for vector observations.

    Introduced in: notebooks/06_your_env.ipynb
    """
    from minidreamer.dreamer.world_model import to_observation

    wm, rng = agent.world_model, np.random.default_rng(seed)
    if not wm.image:
        return {}
    long = [d for d in streams if len(d["obs"]) >= window]
    picks = [(s, int(rng.integers(len(long[s]["obs"]) - window + 1)))
             for s in rng.integers(len(long), size=windows)]
    keys = ("obs", "action", "reward", "is_first", "is_terminal")
    batch = {k: np.stack([long[s][k][i:i + window] for s, i in picks]) for k in keys}
    data = batch_to_torch(batch, agent.device)
    post, _ = wm.dynamics.observe(wm.encoder(wm.preprocess(data["obs"])), data["action"],
                                  data["is_first"])
    drawn = to_observation(wm, wm.decode(post.features())).float().cpu().numpy()
    frames = batch["obs"].astype(np.float32)  # (B, T, C, H, W)
    usual = np.median(frames.reshape(-1, *frames.shape[2:]), 0)
    contrast = np.abs(frames - usual).sum(2)  # (B, T, H, W)
    objects = contrast > threshold
    error = np.abs(drawn - frames).mean(2)
    return {"object_share": float(objects.mean()),
            "object_contrast": float(np.abs(frames - usual).mean(2)[objects].mean())
            if objects.any() else float("nan"),
            "object_error": float(error[objects].mean()) if objects.any() else float("nan"),
            "background_error": float(error[~objects].mean())}


def actor_summary(metrics: dict[str, np.ndarray], action_space) -> dict:
    """Checks 3 and 4 from ``metrics.csv``: entropy and return scale, first and last rows.

    Introduced in: notebooks/06_your_env.ipynb
    """
    out = {}
    for key in ("entropy", "return_scale", "return", "eval_sampled"):
        if key in metrics:
            values = metrics[key][np.isfinite(metrics[key])]
            if len(values):
                out[f"{key}_first"], out[f"{key}_last"] = float(values[0]), float(values[-1])
    n = getattr(action_space, "n", None)
    if n is not None:
        out["entropy_uniform"] = math.log(int(n))
    return out


def diagnose(folder: str, limit: int = 256) -> dict:
    """All five checks on a run folder of ``python -m minidreamer train`` (or of the suite).

    Introduced in: notebooks/06_your_env.ipynb
    """
    from minidreamer.run_folder import load_run
    from minidreamer.training.loop import read_metrics
    from minidreamer.training.run_config import make_replay

    checkpoint = os.path.join(folder, "checkpoint.pt")
    if not os.path.exists(checkpoint):
        raise FileNotFoundError(f"no checkpoint.pt in {folder!r}: diagnose reads the folder of "
                                f"a run of `python -m minidreamer train --out FOLDER`")
    agent, run, extra = load_run(checkpoint)
    replay = make_replay(run)
    replay.load(os.path.join(folder, "replay.npz"))
    streams = chronological(replay)
    window = min(WINDOW, run.seq_len)
    with open(os.path.join(folder, "config.json")) as f:
        settings = " ".join(json.load(f).get("settings") or []) or "default"
    return {"env": run.env_id, "seed": run.seed, "settings": settings,
            "trained_steps": int(extra.get("step", 0)),
            "replay": replay_summary(streams),
            "reward_head": reward_sign_check(agent, streams, window, limit),
            "decoder": decoder_check(agent, streams, window),
            "actor": actor_summary(read_metrics(folder), agent.action_space)}


def flat_row(result: dict) -> dict:
    """``diagnose``'s result as one row of a table: env, seed, steps, then ``part_key`` columns.

    Introduced in: notebooks/06_your_env.ipynb
    """
    row = {k: result[k] for k in ("env", "seed", "settings", "trained_steps")}
    for part in ("replay", "reward_head", "actor", "decoder"):
        for key, value in result[part].items():
            row[f"{part}_{key}"] = value
    return row


def report(result: dict) -> str:
    """``diagnose``'s result as lines a user reads.

    Introduced in: notebooks/06_your_env.ipynb
    """
    r, h, a = result["replay"], result["reward_head"], result["actor"]
    lines = [f"{result['env']}, seed {result['seed']}, {result['trained_steps']} env steps"
             + ("" if result["settings"] == "default" else f", {result['settings']}"),
             f"replay: {r['episodes']} episodes ({r['terminated']} ended by termination), "
             f"best return {r['best_return']:.3g}, mean {r['mean_return']:.3g}; "
             f"{r['positive_steps']} steps rewarded > 0 and {r['negative_steps']} < 0 "
             f"of {r['steps']}"]
    if h.get("rewarded_windows"):
        lines.append(f"reward head, right on {h['rewarded_windows']} rewarded steps "
                     f"({h['positive']} +, {h['negative']} -): {h['sign_posterior']:.2f} with "
                     f"the frame, {h['sign_one_step_ahead']:.2f} one step ahead (at least half the "
                     f"reward, right sign; one sign for all scores 0.5 at most)")
    else:
        lines.append("reward head: the replay holds no reward event to check it on")
    if "entropy_first" in a:
        uniform = (f" (uniform policy {a['entropy_uniform']:.2f})" if "entropy_uniform" in a
                   else "")
        lines.append(f"actor entropy: {a['entropy_first']:.2f} at the first evaluation, "
                     f"{a['entropy_last']:.2f} at the last{uniform}")
    if "return_scale_last" in a:
        lines.append(f"return scale S: {a['return_scale_first']:.3g} -> "
                     f"{a['return_scale_last']:.3g} (floor 1); imagined return "
                     f"{a.get('return_first', float('nan')):.3g} -> "
                     f"{a.get('return_last', float('nan')):.3g}")
    d = result.get("decoder") or {}
    if d.get("object_share", 0) > 0:
        lines.append(f"decoder: error {d['object_error']:.0f} on the {100 * d['object_share']:.1f}"
                     f"% of pixels that differ from the usual frame (a decoder that draws only "
                     f"the usual frame errs by {d['object_contrast']:.0f} there), "
                     f"{d['background_error']:.1f} elsewhere (0-255 units)")
    return "\n".join(lines)
