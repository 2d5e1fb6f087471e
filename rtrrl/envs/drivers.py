"""Demonstration drivers for CarRacing: a scripted "average human" and a real human on the keyboard.

The scripted driver reads the car's true pose (not the pixels): pure pursuit on the centreline keypoints
with a look-ahead, steering through a reaction delay with Ornstein–Uhlenbeck steering noise, and a
speed controller that holds a noisy, drifting target speed with proportional gas and brake pedals. It drives laps
but wobbles, cuts corners and drives slowly — clearly below an expert. Measured with
`python -m rtrrl.envs.drivers` (driver seed 0, 1000-frame episodes): standard returns 682–874 on tracks 0–3
(mean 785) and 709 / 711 / 896 on the evaluation tracks 10001–10003, speed ≈ 44, no lap inside 1000 frames;
an expert scores ≈ 900+.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from rtrrl.envs.carracing import car_position, track_keypoints


@dataclass
class AverageHumanDriver:
    lookahead: int = 6  # keypoints ahead of the nearest one
    steer_gain: float = 1.2
    delay: int = 2  # reaction delay in steps (50 FPS)
    steer_noise: float = 0.12  # OU stationary std of the steering noise
    noise_tau: float = 15.0  # OU correlation time in steps
    speed: float = 45.0  # mean target speed
    speed_drift: float = 6.0  # std of the slowly drifting target speed
    pedal_gain: float = 0.05  # gas/brake per unit of speed error
    seed: int = 0
    name: str = "average-human"

    def __post_init__(self):
        self.rng = np.random.default_rng(self.seed)
        self.reset()

    def reset(self, env: gym.Env | None = None):
        self.queue = deque([np.zeros(3)] * self.delay, maxlen=self.delay + 1)
        self.noise, self.speed_offset = 0.0, 0.0
        self.keypoints = track_keypoints(env) if env is not None else None

    def _heading_error(self, env) -> float:
        pos = car_position(env)
        nearest = int(np.argmin(np.linalg.norm(self.keypoints - pos, axis=1)))
        target = self.keypoints[(nearest + self.lookahead) % len(self.keypoints)]
        angle = env.unwrapped.car.hull.angle
        forward = np.array([-np.sin(angle), np.cos(angle)])
        to_target = target - pos
        cross = forward[0] * to_target[1] - forward[1] * to_target[0]
        return float(np.arctan2(cross, forward @ to_target))  # > 0: target to the left

    def __call__(self, env: gym.Env) -> np.ndarray:
        if self.keypoints is None:
            self.keypoints = track_keypoints(env)
        decay = np.exp(-1.0 / self.noise_tau)
        kick = np.sqrt(1.0 - decay**2)
        self.noise = decay * self.noise + kick * self.steer_noise * self.rng.normal()
        self.speed_offset = decay * self.speed_offset + kick * self.speed_drift * self.rng.normal()
        steer = np.clip(-self.steer_gain * self._heading_error(env) + self.noise, -1.0, 1.0)
        velocity = np.linalg.norm(np.asarray(env.unwrapped.car.hull.linearVelocity))
        error = self.speed + self.speed_offset - velocity  # proportional pedals, like a foot
        gas = float(np.clip(self.pedal_gain * error, 0.0, 0.5))
        brake = float(np.clip(-self.pedal_gain * (error + 10.0), 0.0, 0.5))
        self.queue.append(np.array([steer, gas, brake]))
        return np.asarray(self.queue[0], np.float32)  # what the driver decided `delay` steps ago


class KeyboardDriver:
    """A real human: arrow keys steer (←/→), accelerate (↑) and brake (↓) in the pygame window.

    Use with `render_mode="human"`; not run in CI (needs a display).
    """

    name = "human"

    def reset(self, env: gym.Env | None = None):
        self.action = np.zeros(3, np.float32)

    def __call__(self, env: gym.Env) -> np.ndarray:
        import pygame

        pygame.event.pump()
        keys = pygame.key.get_pressed()
        self.action = np.array(
            [
                -1.0 * keys[pygame.K_LEFT] + 1.0 * keys[pygame.K_RIGHT],
                1.0 * keys[pygame.K_UP],
                0.8 * keys[pygame.K_DOWN],
            ],
            np.float32,
        )
        return self.action


def drive(env: gym.Env, driver, track: int, frames: int = 1000) -> dict:
    """One episode of `driver` on `track`: modified and standard return, frames, lap finished, mean speed."""
    env.reset(seed=track)
    driver.reset(env)
    ret = standard = speed = 0.0
    for frame in range(1, frames + 1):
        _, reward, terminated, truncated, info = env.step(driver(env))
        ret, standard = ret + reward, standard + info["reward_standard"]
        speed += np.linalg.norm(np.asarray(env.unwrapped.car.hull.linearVelocity))
        if terminated or truncated:
            break
    return {"track": track, "return": ret, "return_standard": standard, "frames": frame,
            "lap_finished": bool(info.get("lap_finished", 0.0)), "speed": speed / frame}


def main(argv=None):
    import argparse

    from rtrrl.config import Params
    from rtrrl.envs.carracing import RENDERERS, make_carracing

    parser = argparse.ArgumentParser(description="Drive the scripted average human on CarRacing tracks and print "
                                     "its returns (how good the demonstrations are).")
    parser.add_argument("--tracks", type=int, nargs="+", default=[0, 1, 2, 3, 4, 10001, 10002, 10003])
    parser.add_argument("--seed", type=int, default=0, help="driver seed (noise)")
    env = Params().env
    parser.add_argument("--penalty-k", type=float, default=env.penalty_k, help="centreline penalty k (env.penalty_k)")
    parser.add_argument("--renderer", choices=RENDERERS, default=env.renderer, help="env.renderer")
    args = parser.parse_args(argv)
    env = make_carracing(args.penalty_k, renderer=args.renderer)
    rows = [drive(env, AverageHumanDriver(seed=args.seed), track) for track in args.tracks]
    env.close()
    print("| track | modified | standard | frames | lap finished | speed |\n|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['track']} | {r['return']:.0f} | {r['return_standard']:.0f} | {r['frames']} | "
              f"{'yes' if r['lap_finished'] else 'no'} | {r['speed']:.1f} |")
    print(f"median modified {np.median([r['return'] for r in rows]):.0f}, standard "
          f"{np.median([r['return_standard'] for r in rows]):.0f}; {sum(r['lap_finished'] for r in rows)} of "
          f"{len(rows)} laps finished")


if __name__ == "__main__":
    main()
