"""Drivers for CarRacing: a scripted "average human" and a real human on the keyboard make the demonstrations; a
scripted expert measures how much return the modified reward leaves to gain.

Both scripted drivers read the car's true pose (not the pixels) and steer by pure pursuit on the centreline
keypoints with a look-ahead. The average human steers through a reaction delay with Ornstein–Uhlenbeck steering
noise and holds a noisy, drifting target speed with proportional gas and brake pedals. It drives laps but
wobbles, cuts corners and drives slowly — clearly below an expert. Measured with
`python experiments/studies/scripted_drivers.py` (driver seed 0, 1000-frame episodes): standard returns 682–874
on tracks 0–3 (mean 785) and 709 / 711 / 896 on the evaluation tracks 10001–10003, speed ≈ 44, no lap inside
1000 frames; modified (k = 0.1) 443 / 464 / 652.
The expert (`--driver expert`) has no noise and no delay, a shorter look-ahead, and slows for the curve it sees
further ahead (target speed = max(v_min, v_top − c·|heading error to the far keypoint|)), with full gas: tuned
by hand on 10001–10003, where it scores 789 / 808 / 853 modified (standard 894 / 906 / 927, speed 56–61).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from rtrrl.envs.carracing import car_position, track_keypoints


def heading_error(env: gym.Env, keypoints: np.ndarray, lookahead: int) -> float:
    """The angle (rad) from the car's heading to the keypoint `lookahead` ahead of the nearest one; > 0: left."""
    pos = car_position(env)
    nearest = int(np.argmin(np.linalg.norm(keypoints - pos, axis=1)))
    target = keypoints[(nearest + lookahead) % len(keypoints)]
    angle = env.unwrapped.car.hull.angle
    forward = np.array([-np.sin(angle), np.cos(angle)])
    to_target = target - pos
    cross = forward[0] * to_target[1] - forward[1] * to_target[0]
    return float(np.arctan2(cross, forward @ to_target))


def car_speed(env: gym.Env) -> float:
    return float(np.linalg.norm(np.asarray(env.unwrapped.car.hull.linearVelocity)))


def pedals(error: float, gain: float, gas_max: float) -> tuple[float, float]:
    """Proportional (gas, brake) for a speed error (target − speed), like a foot: brake only 10 below target."""
    return float(np.clip(gain * error, 0.0, gas_max)), float(np.clip(-gain * (error + 10.0), 0.0, 0.5))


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

    def __call__(self, env: gym.Env) -> np.ndarray:
        if self.keypoints is None:
            self.keypoints = track_keypoints(env)
        decay = np.exp(-1.0 / self.noise_tau)
        kick = np.sqrt(1.0 - decay**2)
        self.noise = decay * self.noise + kick * self.steer_noise * self.rng.normal()
        self.speed_offset = decay * self.speed_offset + kick * self.speed_drift * self.rng.normal()
        steer = np.clip(-self.steer_gain * heading_error(env, self.keypoints, self.lookahead) + self.noise, -1.0, 1.0)
        gas, brake = pedals(self.speed + self.speed_offset - car_speed(env), self.pedal_gain, 0.5)
        self.queue.append(np.array([steer, gas, brake]))
        return np.asarray(self.queue[0], np.float32)  # what the driver decided `delay` steps ago


@dataclass
class ExpertDriver:
    lookahead: int = 3  # keypoints ahead of the nearest one, for steering
    steer_gain: float = 1.2
    corner_lookahead: int = 20  # keypoints ahead, for the curve to slow down for
    top_speed: float = 90.0
    corner_slowdown: float = 90.0  # target speed lost per rad of heading error to the far keypoint
    min_speed: float = 40.0
    pedal_gain: float = 0.1
    name: str = "expert"

    def __post_init__(self):
        self.reset()

    def reset(self, env: gym.Env | None = None):
        self.keypoints = track_keypoints(env) if env is not None else None

    def __call__(self, env: gym.Env) -> np.ndarray:
        if self.keypoints is None:
            self.keypoints = track_keypoints(env)
        steer = np.clip(-self.steer_gain * heading_error(env, self.keypoints, self.lookahead), -1.0, 1.0)
        curve = abs(heading_error(env, self.keypoints, self.corner_lookahead))
        target = max(self.min_speed, self.top_speed - self.corner_slowdown * curve)
        gas, brake = pedals(target - car_speed(env), self.pedal_gain, 1.0)
        return np.array([steer, gas, brake], np.float32)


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
    for frame in range(1, frames + 1):  # noqa: B007 (the count is read after the loop)
        _, reward, terminated, truncated, info = env.step(driver(env))
        ret, standard = ret + reward, standard + info["reward_standard"]
        speed += car_speed(env)
        if terminated or truncated:
            break
    return {"track": track, "return": ret, "return_standard": standard, "frames": frame,
            "lap_finished": bool(info.get("lap_finished", 0.0)), "speed": speed / frame}


DRIVERS = {"average-human": lambda seed: AverageHumanDriver(seed=seed), "expert": lambda seed: ExpertDriver()}
