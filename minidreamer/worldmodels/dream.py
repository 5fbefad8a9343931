"""The dream: M run as an environment, and the real game seen through V and M.

Two gymnasium environments with the same observation, ``[z, c, h]`` as a flat vector, and the
same ``Discrete(3)`` actions, so one controller plays both [WM Sec. 4.3]:

* ``DreamEnv``: no game at all. Each step feeds (z_t, a_t) to M, samples z_{t+1} at temperature
  tau, pays +1 for surviving, and ends where M's done logit is positive (or at the step cap).
  ``render()`` decodes z with V, so we can watch the dream.
* ``LatentGameEnv``: the real VizDoom game, with each frame encoded by V (z sampled from
  (mu, sigma), as the paper's code does) and M's state advanced by the same (z_t, a_t).

Evolution needs thousands of dreams per generation, so ``dream_returns`` runs them all at once:
one batched LSTM step for every candidate's every dream, with finished dreams dropped from the
batch as they die.
``play_real`` is the real-game counterpart: several games stepped together through V, C and M,
for scoring a controller or recording its play (with ``explore_moves``) for the next round of M.

References:
    [WM] Ha & Schmidhuber, "World Models", 2018, arXiv:1803.10122 (Sec. 4.3-4.5).

Introduced in: notebooks/01_world_models.ipynb
"""

from __future__ import annotations

import gymnasium
import numpy as np
import torch

from minidreamer.worldmodels.controller import (ControllerConfig, controller_inputs, linear_actions,
                                                to_discrete)
from minidreamer.worldmodels.mdnrnn import MDNRNN, LSTMState, mdn_noise, sample_mdn
from minidreamer.worldmodels.vae import VAE, sample_latent

NUM_ACTIONS = 3  # Take Cover: stay, right, left


def one_hot(index: torch.Tensor) -> torch.Tensor:
    """Take Cover's action index as the one-hot vector M reads. Shapes: ``(N,) -> (N, 3)``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    return torch.nn.functional.one_hot(index, NUM_ACTIONS).float()


def start_latents(starts: tuple[torch.Tensor, torch.Tensor], n: int,
                  generator: torch.Generator) -> torch.Tensor:
    """``n`` first latents drawn from real first frames' (mu, logvar), as [WM code] does.

    Introduced in: notebooks/01_world_models.ipynb
    """
    mu, logvar = starts  # (E, Z) each: one row per recorded episode
    pick = torch.randint(len(mu), (n,), generator=generator)
    return sample_latent(mu[pick], logvar[pick], generator)


@torch.no_grad()
def dream_returns(rnn: MDNRNN, config: ControllerConfig, params: np.ndarray, dreams: int,
                  starts: tuple[torch.Tensor, torch.Tensor], seed: int = 0,
                  candidates: range | None = None) -> np.ndarray:
    """Dream survival of each controller in ``params``, all its dreams batched together.

    Each step draws the noise of every candidate's every dream, and each dream takes its own
    row of it: a dream's noise does not depend on which others are still running, or dreamt
    at all. So ``candidates`` (a range of rows of ``params``; default all) can be dreamt apart,
    by several workers, and give the returns the whole batch gives them.

    Shapes: ``params (P, I + 1) -> returns (len(candidates), dreams)``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    # NOTE(precision): float32 whatever machine.precision says: M's cell state c is carried
    # through up to 2100 steps here, and bf16 would round it at every one; nor is it faster
    # (benchmarks/dream.py measures both).
    g, N = torch.Generator().manual_seed(seed), len(params) * dreams
    mine = range(len(params)) if candidates is None else candidates
    row = torch.arange(mine.start * dreams, mine.stop * dreams)  # each dream's row of the noise
    theta = torch.as_tensor(params[mine.start:mine.stop], dtype=torch.float32)
    theta = theta.repeat_interleave(dreams, 0)  # (n, I+1)
    alive = torch.arange(len(row))  # which of these dreams are still running
    z = start_latents(starts, N, g)[row]  # (n, Z)
    state = rnn.initial(len(row))
    steps = torch.zeros(len(row))
    for _ in range(config.max_steps):
        a = to_discrete(linear_actions(theta, controller_inputs(config, z, state.h, state.c)))
        out, state = rnn(z[:, None], one_hot(a)[:, None], state)
        steps[alive] += 1  # +1 for each step survived, the death step included [WM code]
        keep = out.done[:, 0] <= 0  # [WM code] the dream ends where the done logit is > 0
        noise = None
        if config.temperature > 0:
            u, eps = mdn_noise(N, rnn.z_size, rnn.config.mixtures, g)  # every dream's
            noise = (u[row], eps[row])
        z = sample_mdn(type(out)(*(x[:, 0] for x in out)), config.temperature, noise=noise)
        alive, z, theta, row = alive[keep], z[keep], theta[keep], row[keep]
        state = LSTMState(state.h[keep], state.c[keep])
        if len(alive) == 0:
            break
    return steps.reshape(len(mine), dreams).numpy()


class DreamEnv(gymnasium.Env):
    """M as a gymnasium env: observation ``[z, c, h]``, reward +1 a step, done from M's head.

    Introduced in: notebooks/01_world_models.ipynb
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, vae: VAE, rnn: MDNRNN, starts: tuple[torch.Tensor, torch.Tensor],
                 temperature: float = 1.0, max_steps: int = 2100):
        self.vae, self.rnn, self.starts = vae, rnn, starts
        self.temperature, self.max_steps = temperature, max_steps
        size = rnn.z_size + 2 * rnn.config.hidden
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.action_space = gymnasium.spaces.Discrete(NUM_ACTIONS)
        self.render_mode = "rgb_array"
        self._g = torch.Generator()

    def _obs(self) -> np.ndarray:
        return torch.cat([self.z, self.state.c, self.state.h], -1)[0].numpy()

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._g.manual_seed(seed)
        self.z = start_latents(self.starts, 1, self._g)  # (1, Z)
        self.state, self.t = self.rnn.initial(1), 0
        return self._obs(), {}

    @torch.no_grad()
    def step(self, action):
        a = one_hot(torch.as_tensor([int(action)]))
        out, self.state = self.rnn(self.z[:, None], a[:, None], self.state)
        self.t += 1
        terminated = bool(out.done[0, 0] > 0)
        self.z = sample_mdn(type(out)(*(x[:, 0] for x in out)), self.temperature, self._g)
        return self._obs(), 1.0, terminated, self.t >= self.max_steps, {}

    @torch.no_grad()
    def render(self) -> np.ndarray:
        """V's picture of the current dream latent, ``(64, 64, C)`` uint8."""
        return (self.vae.decode(self.z)[0].permute(1, 2, 0) * 255).round().byte().numpy()


class LatentGameEnv(gymnasium.Wrapper):
    """The real game seen as C sees it: each frame through V, M's state advanced each step.

    Introduced in: notebooks/01_world_models.ipynb
    """

    def __init__(self, env: gymnasium.Env, vae: VAE, rnn: MDNRNN):
        super().__init__(env)
        self.vae, self.rnn = vae, rnn
        size = rnn.z_size + 2 * rnn.config.hidden
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self._g = torch.Generator()

    @torch.no_grad()
    def _encode(self, frame: np.ndarray) -> torch.Tensor:
        self.frame = frame
        mu, logvar = self.vae.encode(torch.as_tensor(frame)[None])
        return sample_latent(mu, logvar, self._g)  # (1, Z)

    def _obs(self) -> np.ndarray:
        return torch.cat([self.z, self.state.c, self.state.h], -1)[0].numpy()

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._g.manual_seed(seed)
        frame, info = self.env.reset(seed=seed, options=options)
        self.z, self.state = self._encode(frame), self.rnn.initial(1)
        return self._obs(), info

    @torch.no_grad()
    def step(self, action):
        a = one_hot(torch.as_tensor([int(action)]))
        _, self.state = self.rnn(self.z[:, None], a[:, None], self.state)
        frame, reward, terminated, truncated, info = self.env.step(int(action))
        self.z = self._encode(frame)
        return self._obs(), reward, terminated, truncated, info

    def render(self) -> np.ndarray:
        """The real frame C is looking at, ``(64, 64, C)`` uint8."""
        return np.moveaxis(self.frame, 0, -1)


def controller_action(config: ControllerConfig, params: np.ndarray, obs: np.ndarray,
                      z_size: int) -> int:
    """C's action from one ``[z, c, h]`` observation of either env.

    Introduced in: notebooks/01_world_models.ipynb
    """
    x = torch.as_tensor(obs, dtype=torch.float32)[None]
    D = (x.shape[-1] - z_size) // 2
    z, c, h = x.split([z_size, D, D], -1)  # (1, Z), (1, D), (1, D)
    theta = torch.as_tensor(params, dtype=torch.float32)[None]
    return int(to_discrete(linear_actions(theta, controller_inputs(config, z, h, c)))[0])


def play(env: gymnasium.Env, config: ControllerConfig, params: np.ndarray, episodes: int,
         z_size: int, seed: int = 0, progress: bool = True) -> np.ndarray:
    """Returns of ``episodes`` episodes of controller ``params`` in a dream or the real game.

    Introduced in: notebooks/01_world_models.ipynb
    """
    from tqdm.auto import trange

    returns = np.zeros(episodes)
    for i in trange(episodes, desc="episodes", disable=not progress, leave=False):
        obs, _ = env.reset(seed=seed + i)
        done = False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(
                controller_action(config, params, obs, z_size))
            returns[i] += reward
            done = terminated or truncated
    return returns


def explore_moves(a: torch.Tensor, hold: np.ndarray, held: np.ndarray, eps: np.ndarray,
                  rng: np.random.Generator) -> torch.Tensor:
    """Replace C's moves by the paper's random data policy, a move held 1-10 steps, now and then.

    Where game i holds no random move, one starts with probability ``eps[i]``; while it lasts it
    replaces C's move. ``hold`` (steps left) and ``held`` (the move) are updated in place. An
    exploration rule of ours: [WM Sec. 5] leaves it open. Shapes: ``a, hold, held, eps (N,)``.

    Introduced in: notebooks/01_world_models.ipynb
    """
    start = (hold == 0) & (rng.uniform(size=len(a)) < eps)
    n = int(start.sum())
    held[start] = to_discrete(torch.from_numpy(rng.uniform(-1, 1, n))).numpy()
    hold[start] = rng.integers(1, 11, n)
    use = hold > 0
    hold[use] -= 1
    a = a.clone()
    a[torch.from_numpy(use)] = torch.from_numpy(held[use])
    return a


@torch.no_grad()
def play_real(make_game, vae: VAE, rnn: MDNRNN, config: ControllerConfig, params: np.ndarray,
              episodes: int, seed: int = 0, envs: int = 8, explore: float = 0.0,
              record: bool = False, progress: bool = True) -> tuple[np.ndarray, list[dict]]:
    """C in ``envs`` real games at once; returns each episode's return and, if ``record``, frames.

    Each game steps on its own, but V's encoding, C and M's step run once for all games, which
    is most of the cost of a step (``benchmarks/dream.py``). Episode i is seeded ``seed + i``,
    and so is V's sampling noise in it: an episode plays the same whichever games run beside
    it, so episodes can be split among workers (``workers.score_real``).
    With ``explore > 0`` each episode draws ``eps ~ U(0, explore)`` and ``explore_moves`` mixes
    random held moves into C's. Recorded episodes are dicts like ``random_episode``'s:
    ``obs (T, 3, 64, 64)`` uint8, ``action (T,)`` the move played, ``done (T,)`` the death step.

    Introduced in: notebooks/01_world_models.ipynb
    """
    from tqdm.auto import tqdm

    rng = np.random.default_rng(seed)
    noise = [torch.Generator().manual_seed(seed + i) for i in range(episodes)]  # V's, per episode
    games = [make_game() for _ in range(min(envs, episodes))]
    N = len(games)
    frames = np.stack([game.reset(seed=seed + i)[0] for i, game in enumerate(games)])
    episode_of = list(range(N))  # which episode each game is playing
    next_episode, returns = N, np.zeros(episodes)
    hold, held, eps = np.zeros(N, int), np.zeros(N, int), rng.uniform(0, explore, N)
    tape = [{"obs": [], "action": [], "done": []} for _ in range(N)]
    recorded = {}
    state, theta = rnn.initial(N), torch.as_tensor(params, dtype=torch.float32)[None]
    bar = tqdm(total=episodes, desc="real game", disable=not progress, leave=False)
    while any(e is not None for e in episode_of):
        mu, logvar = vae.encode(torch.from_numpy(frames))
        draw = torch.stack([torch.randn(mu.shape[1:], generator=noise[e]) if e is not None else
                            torch.zeros(mu.shape[1:]) for e in episode_of])
        z = mu + torch.exp(0.5 * logvar) * draw  # (N, Z): sample_latent, each game's own noise
        x = controller_inputs(config, z, state.h, state.c)
        a = to_discrete(linear_actions(theta.expand(N, -1), x))  # (N,)
        if explore > 0:
            a = explore_moves(a, hold, held, eps, rng)
        _, state = rnn(z[:, None], one_hot(a)[:, None], state)
        for i, game in enumerate(games):
            if episode_of[i] is None:
                continue
            if record:
                tape[i]["obs"].append(frames[i].copy())
                tape[i]["action"].append(int(a[i]))
            frames[i], reward, terminated, truncated, _ = game.step(int(a[i]))
            if record:
                tape[i]["done"].append(terminated)
            returns[episode_of[i]] += reward
            if terminated or truncated:
                bar.update()
                if record:
                    recorded[episode_of[i]] = {
                        "obs": np.stack(tape[i]["obs"]),
                        "action": np.array(tape[i]["action"], np.int8),
                        "done": np.array(tape[i]["done"])}
                tape[i] = {"obs": [], "action": [], "done": []}
                episode_of[i] = next_episode if next_episode < episodes else None
                if episode_of[i] is not None:
                    frames[i] = game.reset(seed=seed + next_episode)[0]
                    next_episode += 1
                hold[i], eps[i] = 0, rng.uniform(0, explore)
                state.h[i], state.c[i] = 0.0, 0.0  # a new episode starts from M's zero state
    for game in games:
        game.close()
    bar.close()
    return returns, [recorded[k] for k in sorted(recorded)]
