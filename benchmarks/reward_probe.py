"""Does the world model learn to see the objects and predict the reward? Offline, on random play.

    python benchmarks/reward_probe.py --env minidreamer.studies.suite_envs:GoalGrid-v0 \
        --steps 10000 --updates 2000 --every 500 --seeds 0 1 2 --set run.size=32 --csv PROBE.csv

The default agent's world model (the ``small`` preset's, with ``--set`` changes) is fitted to a
fixed replay of random play, with no actor in the loop, so a change to the model or to the frame
size is judged on the same data at every seed. Every ``--every`` updates it runs ``diagnose``'s
two checks of the world model on that replay: the reward head's sign on the rewarded steps (with
the frame in view and one step ahead) and the decoder's error on the pixels that differ from the
usual frame (``object_error`` beside ``object_contrast``, the error of a model that draws only
the usual frame). One CSV row per seed and check, ending with its command, machine and date.

The checks sample latents from torch's random stream, as training does, so a run repeats its
rows exactly for the same ``--every``; another ``--every`` trains on other samples.
"""

import argparse
import os
import sys

import numpy as np
import torch

from minidreamer.envs.make import make_env
from minidreamer.run_folder import setup_run
from minidreamer.studies import diagnose as D
from minidreamer.studies.tables import command_line, read_csv, write_csv
from minidreamer.training.collect import collect
from minidreamer.training.replay import Replay, ReplayConfig

FIELDS = ["env", "seed", "settings", "size", "env_steps", "updates", "image_loss", "reward_loss",
          "sign_posterior", "sign_one_step_ahead", "rewarded_windows", "object_error",
          "object_contrast", "background_error", "minutes"]


def probe(env_id: str, seed: int, settings: list[str], steps: int, updates: int,
          every: int) -> list[dict]:
    """Fit the model at ``seed`` and check it every ``every`` updates: one row per check."""
    import time

    _, agent, run = setup_run(env_id, "small", seed=seed, settings=settings)
    env = make_env(env_id, size=run.size, **run.kwargs_of(0))
    replay = Replay(ReplayConfig(capacity=steps + 1000))
    collect(env, replay, steps, seed=seed, progress=False)
    streams, rng, rows = D.chronological(replay), np.random.default_rng(seed), []
    window, losses, t0 = min(D.WINDOW, run.seq_len), [], time.time()
    for update in range(1, updates + 1):
        terms = agent.world_model_step(replay.sample(run.batch_size, run.seq_len, rng))[0]
        losses.append((float(terms["loss_image"].detach()), float(terms["loss_reward"].detach())))
        if update % every == 0:
            agent.world_model.eval()
            head = D.reward_sign_check(agent, streams, window, 256)
            drawn = D.decoder_check(agent, streams, window)
            agent.world_model.train()
            image, reward = np.mean(losses[-every:], 0)
            rows.append({"env": env_id, "seed": seed, "settings": " ".join(settings) or "default",
                         "size": env.observation_space.shape[-1], "env_steps": steps,
                         "updates": update, "image_loss": image, "reward_loss": reward,
                         **{k: head.get(k, "") for k in FIELDS if k in head},
                         **{k: drawn.get(k, "") for k in FIELDS if k in drawn},
                         "minutes": (time.time() - t0) / 60})
            print({k: (f"{v:.3g}" if isinstance(v, float) else v) for k, v in rows[-1].items()},
                  flush=True)
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="minidreamer.studies.suite_envs:GoalGrid-v0")
    parser.add_argument("--steps", type=int, default=10_000, help="random-play env steps")
    parser.add_argument("--updates", type=int, default=2000)
    parser.add_argument("--every", type=int, default=500)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--set", nargs="*", default=[], metavar="PART.FIELD=VALUE")
    parser.add_argument("--csv", default="reward_probe.csv")
    args = parser.parse_args()
    if min(args.steps, args.updates, args.every) < 1:
        raise SystemExit("--steps, --updates and --every must be >= 1")
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", torch.get_num_threads())))
    command = command_line(sys.argv[1:], "python benchmarks/reward_probe.py")
    for seed in args.seeds:
        rows = probe(args.env, seed, args.set, args.steps, args.updates, args.every)
        old = read_csv(args.csv) if os.path.exists(args.csv) else []
        write_csv(args.csv, old + rows, command, FIELDS)


if __name__ == "__main__":
    main()
