"""Record demonstrations.

    python experiments/demos.py --episodes 3 --frames 1000 --out data/carracing/demos
    python experiments/demos.py --driver human --episodes 3 --out data/carracing/human   # pygame window
    python experiments/demos.py --task linetracking --episodes 4 --frames 3000 --out data/linetracking/demos

CarRacing: one .npz per episode (rtrrl/data/carracing_demos.py). LineTracking: one MMDVS-LF session folder per
episode (one .npz per event frame, rtrrl/data/mmdvs.py) driven by scripted non-experts whose style and line
layout cycle through `--styles` and `--layouts`; each session's run is also logged to session_NNN/log.mcap.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rtrrl.data.carracing_demos import Episode, save_episode
from rtrrl.data.mmdvs import write_frame, write_session_info
from rtrrl.envs.carracing import DEMO_SEEDS, add_renderer_argument, make_carracing
from rtrrl.envs.drivers import AverageHumanDriver, KeyboardDriver
from rtrrl.envs.line_drivers import STYLES, make_driver
from rtrrl.envs.line_tracking import LAYOUTS, LineTracking, LineTrackingConfig
from rtrrl.logs.writer import McapRecorder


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


def record_session(folder: Path, style: str, layout: str, seed: int, frames: int, event_frame_every: int) -> dict:
    """Drive `frames` steps of LineTracking with a scripted driver into an MMDVS-LF session folder."""
    folder.mkdir(parents=True, exist_ok=True)
    info = {"driver": style, "layout": layout, "seed": seed, "frames": frames}
    env = McapRecorder(LineTracking(LineTrackingConfig(layout=layout)), folder / "log.mcap",
                       {"stage": "demos", **info}, event_frame_every=event_frame_every)
    driver = make_driver(style, seed)
    obs, _ = env.reset(seed=seed)
    ret, laps, interventions = 0.0, 0, 0
    for t in range(frames):
        action = driver(env)
        write_frame(folder, t, obs, action)
        obs, reward, _, truncated, step_info = env.step(action)
        ret, interventions = ret + reward, interventions + step_info["intervention"]
        if truncated:
            laps += step_info["lap_finished"]
            obs, _ = env.reset()
    env.close()
    info |= {"return": ret, "laps": laps, "interventions": int(interventions)}
    write_session_info(folder, info)
    return info


def main_linetracking(args):
    styles, layouts = args.styles, args.layouts
    summary = []
    for i in tqdm(range(args.episodes), desc="sessions", unit="session"):
        style, layout = styles[i % len(styles)], layouts[i % len(layouts)]
        info = record_session(args.out / f"session_{i:03d}", style, layout, args.seed + i, args.frames,
                              args.event_frame_every)
        summary.append({"episode": i, **info})
        tqdm.write(f"session {i}: {style} on {layout}, {args.frames} frames, {info['laps']} laps, "
                   f"return {info['return']:.1f}, {info['interventions']} interventions")
    return summary


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=["carracing", "linetracking"], default="carracing")
    parser.add_argument("--out", type=Path, required=True, help="folder for the episodes / sessions")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--frames", type=int, default=1000, help="frames per episode (at most)")
    parser.add_argument("--driver", choices=["scripted", "human"], default="scripted")
    parser.add_argument("--first-track", type=int, default=0, help="index into the demo track seeds")
    parser.add_argument("--seed", type=int, default=0, help="seed of the scripted driver's noise")
    add_renderer_argument(parser)
    lt = parser.add_argument_group("LineTracking")
    lt.add_argument("--styles", nargs="+", choices=sorted(STYLES), default=sorted(STYLES), help="driver styles, cycled")
    lt.add_argument("--layouts", nargs="+", choices=sorted(LAYOUTS), default=sorted(LAYOUTS), help="layouts, cycled")
    lt.add_argument("--event-frame-every", type=int, default=10, help="log every N-th event frame (0: none)")
    args = parser.parse_args(argv)
    if args.task == "linetracking":
        summary = main_linetracking(args)
        (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
        return
    if not 0 <= args.first_track <= len(DEMO_SEEDS) - args.episodes:
        parser.error(f"--first-track must leave {args.episodes} demo tracks (0..{len(DEMO_SEEDS) - 1})")

    human = args.driver == "human"
    env = make_carracing(scale=False, render_mode="human" if human else None, renderer=args.renderer)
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
