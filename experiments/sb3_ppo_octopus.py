"""Stable-Baselines3 PPO on the octopus arm through ``acerjax.gym`` (a short run).

    python experiments/sb3_ppo_octopus.py --timesteps 4096 \
        --out docs/results/gym_cpu/sb3_ppo_octopus.json

An off-the-shelf agent of another library on ``acerjax/OctopusArm-v0``: SB3's
own environment check, then PPO (its defaults but ``n_steps=512``) for
``--timesteps`` steps, every finished episode recorded by SB3's ``Monitor``.
A few thousand steps show that the environment plugs in, not what PPO can
learn. Needs ``torch`` and ``stable-baselines3`` besides the ``[gymnasium]``
extra (neither is an acerjax dependency).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import time

import gymnasium
import stable_baselines3
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.monitor import Monitor

import acerjax.gym  # noqa: F401  (registers the ids)
from acerjax.gym import OCTOPUS_ID


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--timesteps", type=int, default=4096)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device-label", default=None, help="e.g. '2-core CPU'")
    p.add_argument("--out", type=pathlib.Path, default=None)
    args = p.parse_args(argv)

    check_env(gymnasium.make(OCTOPUS_ID).unwrapped)  # raises on a mismatch
    env = Monitor(gymnasium.make(OCTOPUS_ID))
    model = PPO("MlpPolicy", env, n_steps=512, seed=args.seed, device="cpu", verbose=1)
    start = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    wall = time.perf_counter() - start
    result = {
        "env": OCTOPUS_ID,
        "agent": "stable_baselines3.PPO('MlpPolicy', n_steps=512)",
        "timesteps": args.timesteps,
        "seed": args.seed,
        "episodes": [
            {"return": round(float(r), 4), "length": int(n)}
            for r, n in zip(
                env.get_episode_rewards(), env.get_episode_lengths(), strict=True
            )
        ],
        "wall_seconds": round(wall, 1),
        "device": args.device_label or "cpu",
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "python": platform.python_version(),
        "date": time.strftime("%Y-%m-%d", time.gmtime()),
    }
    print(json.dumps(result, indent=1))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
    return result


if __name__ == "__main__":
    main()
