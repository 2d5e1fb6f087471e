"""Record CarRacing demonstrations (one .npz per episode; format in rtrrl/data/carracing_demos.py).

    python experiments/demos.py --episodes 3 --frames 1000 --out data/carracing/demos
    python experiments/demos.py --driver human --episodes 3 --out data/carracing/human   # pygame window
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rtrrl.data.carracing_demos import Episode, save_episode
from rtrrl.envs.carracing import DEMO_SEEDS, make_carracing
from rtrrl.envs.drivers import AverageHumanDriver, KeyboardDriver


def record_episode(env, driver, track_seed: int, frames: int) -> Episode:
    obs, _ = env.reset(seed=track_seed)
    driver.reset(env)
    observations, actions, rewards = [], [], []
    for _ in range(frames):
        action = driver(env)
        observations.append(obs)
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        rewards.append(info["reward_standard"])
        if terminated or truncated:
            break
    settings = asdict(driver) if hasattr(driver, "__dataclass_fields__") else {"name": driver.name}
    settings.pop("rng", None)
    return Episode(np.stack(observations), np.stack(actions).astype(np.float32), np.asarray(rewards, np.float32),
                   track_seed, settings)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="folder for episode_NNN.npz files")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--frames", type=int, default=1000, help="frames per episode (at most)")
    parser.add_argument("--driver", choices=["scripted", "human"], default="scripted")
    parser.add_argument("--first-track", type=int, default=0, help="index into the demo track seeds")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scripted driver's noise")
    args = parser.parse_args(argv)
    if not 0 <= args.first_track <= len(DEMO_SEEDS) - args.episodes:
        parser.error(f"--first-track must leave {args.episodes} demo tracks (0..{len(DEMO_SEEDS) - 1})")

    human = args.driver == "human"
    env = make_carracing(scale=False, render_mode="human" if human else None)
    summary = []
    for i in tqdm(range(args.episodes), desc="demos", unit="episode"):
        driver = KeyboardDriver() if human else AverageHumanDriver(seed=args.seed + i)
        track = DEMO_SEEDS[args.first_track + i]
        episode = record_episode(env, driver, track, args.frames)
        save_episode(args.out / f"episode_{i:03d}.npz", episode)
        summary.append({"episode": i, "track_seed": track, "frames": len(episode), "return": float(episode.reward.sum())})
        tqdm.write(f"episode {i}: track {track}, {len(episode)} frames, standard return {summary[-1]['return']:.1f}")
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
