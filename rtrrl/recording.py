"""Recording demonstrations: CarRacing episodes of a scripted (or keyboard) driver, and LineTracking sessions of
scripted non-experts in the MMDVS-LF layout, each logged to its own MCAP file.

CarRacing: one .npz per episode (rtrrl/data/carracing_demos.py). LineTracking: one MMDVS-LF session folder per
episode (one .npz per event frame, rtrrl/data/mmdvs.py) whose driver style and line layout cycle through the
given lists; each session's run is also logged to session_NNN/log.mcap.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rtrrl.data.carracing_demos import Episode, save_episode
from rtrrl.data.mmdvs import write_frame, write_session_info
from rtrrl.envs.carracing import DEMO_SEEDS, make_carracing
from rtrrl.envs.drivers import AverageHumanDriver, KeyboardDriver
from rtrrl.envs.line_drivers import make_driver
from rtrrl.envs.line_tracking import LineTrackingConfig, make_linetracking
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


def record_carracing(out: Path, episodes: int, frames: int, seed: int, renderer: str, *, human: bool = False,
                     first_track: int = 0) -> list[dict]:
    """`episodes` episodes on the demo tracks from `DEMO_SEEDS[first_track]` on; the scripted driver of episode
    i has noise seed `seed` + i. Returns one summary row per episode."""
    env = make_carracing(scale=False, render_mode="human" if human else None, renderer=renderer)
    summary = []
    for i in tqdm(range(episodes), desc="demos", unit="episode"):
        driver = KeyboardDriver() if human else AverageHumanDriver(seed=seed + i)
        track = DEMO_SEEDS[first_track + i]
        episode = record_episode(env, driver, track, frames)
        save_episode(Path(out) / f"episode_{i:03d}.npz", episode)
        summary.append({"episode": i, "track_seed": track, "frames": len(episode),
                        "return": float(episode.reward.sum())})
        tqdm.write(f"episode {i}: track {track}, {len(episode)} frames, standard return {summary[-1]['return']:.1f}")
    env.close()
    return summary


def record_session(folder: Path, style: str, layout: str, seed: int, frames: int, event_frame_every: int) -> dict:
    """Drive `frames` steps of LineTracking with a scripted driver into an MMDVS-LF session folder; each frame's
    `action` is what the car did: the driver's steering, the cruise throttle, no brake."""
    folder.mkdir(parents=True, exist_ok=True)
    info = {"driver": style, "layout": layout, "seed": seed, "frames": frames}
    steering = make_linetracking(LineTrackingConfig(layout=layout))
    env = McapRecorder(steering, folder / "log.mcap", {"stage": "demos", **info}, event_frame_every=event_frame_every)
    driver = make_driver(style, seed)
    obs, _ = env.reset(seed=seed)
    ret, laps, interventions = 0.0, 0, 0
    for t in range(frames):
        steer = driver(env)
        write_frame(folder, t, obs, steering.action(steer).astype(np.float32))
        obs, reward, _, truncated, step_info = env.step(steer)
        ret, interventions = ret + reward, interventions + step_info["intervention"]
        if truncated:
            laps += step_info["lap_finished"]
            obs, _ = env.reset()
    env.close()
    info |= {"return": ret, "laps": laps, "interventions": int(interventions)}
    write_session_info(folder, info)
    return info


def record_linetracking(out: Path, sessions: int, frames: int, seed: int, styles, layouts,
                        event_frame_every: int) -> list[dict]:
    """`sessions` sessions; session i is driven in style styles[i mod len] on layouts[i mod len], seed `seed` + i."""
    summary = []
    for i in tqdm(range(sessions), desc="sessions", unit="session"):
        style, layout = styles[i % len(styles)], layouts[i % len(layouts)]
        info = record_session(Path(out) / f"session_{i:03d}", style, layout, seed + i, frames, event_frame_every)
        summary.append({"episode": i, **info})
        tqdm.write(f"session {i}: {style} on {layout}, {frames} frames, {info['laps']} laps, "
                   f"return {info['return']:.1f}, {info['interventions']} interventions")
    return summary
