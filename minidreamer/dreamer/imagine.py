"""Dreams beside reality. ``open_loop``: the world model filters a few real frames, then predicts
the rest from the actions alone (notebook 02's test of a world model). ``dream_vs_real``: the
agent imagines from a real first frame, the env replays the dreamed actions, and the two are drawn
side by side with the dream's reward, value and continue.

Works for any env of ``make_env``: frames are drawn as strips (``viz.frame_strip``), vector
observations as one line per coordinate, imagined (solid) against real (dashed).

Introduced in: notebooks/03_dreamer.ipynb
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import torch

from minidreamer import viz
from minidreamer.dreamer.world_model import WorldModel, to_observation
from minidreamer.envs.make import make_env


@torch.no_grad()
def dream_vs_real(agent, run, seed: int, horizon: int) -> dict[str, np.ndarray]:
    """Dream ``horizon`` steps under the actor from the first frame of episode ``seed``, then
    play the dreamed actions in the real env (until its episode ends).

    Shapes: ``imagined`` ``(H + 1, *obs)``, ``real`` ``(<= H + 1, *obs)``, ``reward``, ``value``,
    ``cont`` ``(H + 1,)``.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    env = make_env(run.env_id, size=run.size, **run.kwargs_of(0))
    wm, ac = agent.world_model, agent.actor_critic
    obs, _ = env.reset(seed=seed)
    saved = agent.state, agent.prev_action
    agent.reset_state()
    agent.act(obs[None], np.array([True]))  # filter the first real frame
    states, actions = wm.dynamics.imagine(agent.state, ac.policy, horizon)
    feat = states.features()[0]  # (H+1, F)
    out = {"imagined": to_observation(wm, wm.decode(feat)).cpu().numpy(),
           "reward": wm.reward(feat).cpu().numpy(), "value": ac.critic.value(feat).cpu().numpy(),
           "cont": wm.cont(feat).cpu().numpy()}
    real = [obs]
    for a in actions[0, :-1].cpu():
        obs, _, terminated, truncated, _ = env.step(int(a.argmax()) if agent.discrete
                                                    else a.numpy())
        real.append(obs)
        if terminated or truncated:
            break
    env.close()
    agent.state, agent.prev_action = saved
    return {**out, "real": np.stack(real)}


def draw_dream(dream: dict[str, np.ndarray], title: str, scale: float = 0.7):
    """``dream_vs_real``'s result as two figures: the observations, then reward, value, continue.

    Introduced in: notebooks/03_dreamer.ipynb
    """
    imagined, real = dream["imagined"], dream["real"]
    T = len(imagined)
    if imagined.ndim == 4:  # frames (T, C, H, W)
        fig = viz.frame_strip({"imagined": imagined, "real (same actions)": real}, scale=scale)
    else:  # vectors (T, n): one colour per coordinate
        fig, ax = plt.subplots(figsize=(max(4.0, 0.45 * T), 2.4))
        for i in range(imagined.shape[1]):
            line, = ax.plot(imagined[:, i], "-", label=f"x[{i}]")
            ax.plot(real[:, i], "--", color=line.get_color())
        ax.set_xlabel("step (solid: imagined, dashed: real, same actions)")
        ax.legend(fontsize=7, ncol=min(6, imagined.shape[1]))
    fig2, ax = plt.subplots(figsize=(max(4.0, scale * T), 2.2))
    for key, marker in (("reward", "o-"), ("value", "s-"), ("cont", "^-")):
        ax.plot(dream[key], marker, label="continue" if key == "cont" else key)
    ax.set_xlim(-0.5, T - 0.5)
    ax.set_xlabel("imagined step")
    ax.legend(fontsize=7, ncol=3)
    ax.set_title(title, fontsize=9)
    return fig, fig2


@torch.no_grad()
def open_loop(model: WorldModel, obs, action, is_first, context: int, sample: bool = False):
    """Filter the first ``context`` frames, then imagine the rest with the real actions only.

    This is the test of a world model: after ``context`` steps it sees no more frames, only the
    actions, and must predict the frames from its prior alone. ``sample=False`` follows the
    prior's mode (the most likely future); ``True`` draws one.

    Shapes: obs ``(B, T, *obs_shape)``, action ``(B, T, A)``, is_first ``(B, T)`` ->
    ``(frames, prior_states)`` with frames ``(B, T - context, *obs_shape)`` in the encoder's units.

    Introduced in: notebooks/02_rssm.ipynb
    """
    if not 1 <= context < obs.shape[1]:
        raise ValueError(f"context must be in 1..{obs.shape[1] - 1}, got {context}")
    embed = model.encoder(model.preprocess(obs[:, :context]))  # (B, C, E)
    post, _ = model.dynamics.observe(embed, action[:, :context], is_first[:, :context])
    state, states = post.map(lambda x: x[:, -1]), []
    for t in range(context, obs.shape[1]):
        state = model.dynamics.img_step(state, action[:, t - 1], sample=sample)
        states.append(state)
    states = type(state).stack(states)  # (B, T - context, ...)
    return model.decode(states.features()), states
