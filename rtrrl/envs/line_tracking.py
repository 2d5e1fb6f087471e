"""LineTracking: a simulated 1:10 RoboRacer following a taped line, seen through an event camera (docs/design.md
§ Tasks).

World: a floor (1 cm/px texture: speckle noise, a smooth lighting gradient) with a closed line of dark tape
(`LAYOUTS`, arc length ≈ 14 m, curvature radius ≥ 1.4 m, above the car's 1.24 m turning radius). Car: kinematic
bicycle at the rear axle, 100 Hz,

    x += v cos ψ dt,   y += v sin ψ dt,   ψ += (v / L) tan δ dt,   L = 0.33 m,
    δ → δ_cmd = a_steer · δ_max with a first-order lag (δ_max = 0.26 rad: 0.1 rad ≈ 19 % of the range),
    v += (a_max · throttle − b_max · brake − drag · v) dt,  v ≥ 0.

The car takes (steer ∈ [−1, 1], throttle ∈ [0, 1], brake ∈ [0, 1]); the paper's policy steers and the car's
speed control holds the throttle (`SteeringOnly`, which `make_linetracking` applies: the cruise throttle holds
`CRUISE_SPEED` against drag). Camera: a forward pinhole camera pitched down
at the floor; its grayscale image is the floor texture warped by the floor-to-image homography
(`cv2.warpPerspective`), then "sun" (a bright drifting patch and a global brightness flicker) if enabled.
Observation: the `EventCamera`'s event frame (64, 128, 2) uint8 (ON, OFF channels).

Reward r = Σ_m Q_m (slack_m − |ref_m − actual_m|) over m ∈ {distance to the line (m), heading difference
(rad), steering rate (rad/s)}, the paper's three. An event camera sees nothing while the car stands still, so a
policy that also worked the pedals could stop for good (the clones of 2026-12-24 did), and with this reward a car
standing on the line collects the slack every step: the speed is the platform's, not the policy's. A lap is a
crossing of the start/finish segment in the driving direction (`LapCounter`); a lap is an episode, and the next episode
continues driving from where the car is (reset with a seed starts again at the start line). An operator
intervention puts the car back on the nearest line point, aligned with the line and at rest, whenever it is more
than `d_max` off the line; it is counted and flagged in `info`. `get_state`/`set_state` save and restore what
changes as the car drives (a resumed fine-tuning run goes on where its last lap ended).
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field

import cv2
import gymnasium as gym
import numpy as np

from rtrrl.envs.event_camera import DVSConfig, EventCamera
from rtrrl.envs.wrappers import SteeringShift
from rtrrl.geometry import ClosedPolyline, LapCounter, wrap_angle

ACTION_LOW = (-1.0, 0.0, 0.0)  # the car's: steer, throttle, brake (the dataset's three actions)
ACTION_HIGH = (1.0, 1.0, 1.0)
ACTION_NAMES = ("steer", "throttle", "brake")
POLICY_ACTION_NAMES = ("steer",)  # the policy's (`SteeringOnly`)
CRUISE_SPEED = 1.0  # m/s, held by the car's speed control
FRAME_SHAPE = (64, 128)  # event frame height, width


def _ellipse(theta):
    return np.stack([2.5 * np.cos(theta), 1.9 * np.sin(theta)], axis=1)


def _bean(theta):
    r = 2.4 * (1.0 + 0.05 * np.cos(2 * theta) + 0.04 * np.cos(3 * theta))
    return np.stack([r * np.cos(theta), 0.9 * r * np.sin(theta)], axis=1)


def _squircle(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([2.4 * np.sign(c) * np.abs(c) ** 0.8, 2.0 * np.sign(s) * np.abs(s) ** 0.8], axis=1)


LAYOUTS = {"oval": _ellipse, "bean": _bean, "squircle": _squircle}


def layout_line(name: str, points: int = 1200) -> ClosedPolyline:
    """The closed line of a layout, counter-clockwise (the driving direction)."""
    if name not in LAYOUTS:
        raise ValueError(f"unknown layout {name!r}; choose from {sorted(LAYOUTS)}")
    return ClosedPolyline(LAYOUTS[name](np.linspace(0.0, 2.0 * np.pi, points, endpoint=False)))


@dataclass(frozen=True)
class RewardConfig:
    """r = Σ_m Q_m (slack_m − |actual_m|), per step (every reference is 0)."""

    q_distance: float = 20.0
    slack_distance: float = 0.1  # m
    q_heading: float = 1.0
    slack_heading: float = 0.3  # rad
    q_steer_rate: float = 0.2
    slack_steer_rate: float = 1.0  # rad/s

    def __call__(self, distance: float, heading: float, steer_rate: float) -> tuple[float, dict]:
        parts = {
            "r_distance": self.q_distance * (self.slack_distance - abs(distance)),
            "r_heading": self.q_heading * (self.slack_heading - abs(heading)),
            "r_steer_rate": self.q_steer_rate * (self.slack_steer_rate - abs(steer_rate)),
        }
        return float(sum(parts.values())), parts


@dataclass(frozen=True)
class CarConfig:
    wheelbase: float = 0.33
    max_steer: float = 0.26  # rad
    steer_lag: float = 0.05  # s, first-order steering servo
    max_accel: float = 3.0  # m/s² at full throttle
    max_brake: float = 4.0
    drag: float = 1.5  # 1/s: top speed max_accel / drag = 2 m/s

    @property
    def cruise_throttle(self) -> float:
        """The throttle that holds `CRUISE_SPEED` against drag (0.5)."""
        return self.drag * CRUISE_SPEED / self.max_accel


@dataclass(frozen=True)
class CameraConfig:
    height: float = 0.20  # m above the floor
    forward: float = 0.25  # m ahead of the rear axle
    pitch: float = 0.70  # rad below the horizon
    vertical_fov: float = 0.80  # rad


@dataclass(frozen=True)
class SunConfig:
    enabled: bool = False
    patch_gain: float = 0.8  # added intensity at the patch centre
    patch_radius: float = 18.0  # px
    patch_speed: float = 0.8  # patch drift, cycles across the image per second
    flicker_amplitude: float = 0.35  # relative brightness
    flicker_hz: float = 7.0


@dataclass(frozen=True)
class LineTrackingConfig:
    layout: str = "oval"
    dt: float = 0.01  # 100 Hz
    start_arc: float = 0.1  # m past the start/finish segment
    start_finish_arc: float = 0.0
    start_finish_half_width: float = 0.5
    d_max: float = 0.35  # operator intervention distance
    max_lap_steps: int = 4000
    floor_seed: int = 0
    reward: RewardConfig = field(default_factory=RewardConfig)
    car: CarConfig = field(default_factory=CarConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    dvs: DVSConfig = field(default_factory=DVSConfig)
    sun: SunConfig = field(default_factory=SunConfig)

    def __post_init__(self):
        if self.layout not in LAYOUTS:
            raise ValueError(f"unknown layout {self.layout!r}; choose from {sorted(LAYOUTS)}")
        if not (self.dt > 0 and self.d_max > 0 and self.max_lap_steps >= 1):
            raise ValueError("dt and d_max must be > 0, max_lap_steps ≥ 1")


RESOLUTION = 0.01  # m per texture pixel


def floor_texture(line: ClosedPolyline, seed: int, margin: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """(texture (h, w) float32 in [0, 1], T (3, 3): texture pixel (u, v, 1) → world (x, y, 1))."""
    rng = np.random.default_rng(seed)
    lo, hi = line.points.min(0) - margin, line.points.max(0) + margin
    w, h = (np.ceil((hi - lo) / RESOLUTION)).astype(int)
    speckle = cv2.GaussianBlur(rng.normal(0.0, 1.0, (h, w)).astype(np.float32), (0, 0), 1.5)
    speckle *= 0.07 / max(float(speckle.std()), 1e-6)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    phase = rng.uniform(0, 2 * np.pi, 2)
    light = 1.0 + 0.12 * np.sin(xx / w * 2.2 * np.pi + phase[0]) * np.cos(yy / h * 1.7 * np.pi + phase[1])
    texture = np.clip((0.55 + speckle) * light, 0.0, 1.0)
    to_px = lambda p: np.round([(p[0] - lo[0]) / RESOLUTION, (hi[1] - p[1]) / RESOLUTION]).astype(np.int32)
    pts = np.stack([to_px(p) for p in line.points])[:, None, :]
    tape = np.zeros((h, w), np.uint8)
    cv2.polylines(tape, [pts], True, 255, thickness=5, lineType=cv2.LINE_AA)  # 5 cm tape
    alpha = tape.astype(np.float32) / 255.0
    tape_shade = 0.12 + 0.5 * speckle
    texture = (1 - alpha) * texture + alpha * np.clip(tape_shade, 0.0, 1.0)
    T = np.array([[RESOLUTION, 0.0, lo[0]], [0.0, -RESOLUTION, hi[1]], [0.0, 0.0, 1.0]])
    return texture.astype(np.float32), T


class ForwardCamera:
    """Pinhole camera on the car; `render(texture, x, y, ψ)` warps the floor into its (H, W) view."""

    def __init__(self, config: CameraConfig, shape: tuple[int, int], texture_to_world: np.ndarray):
        h, w = shape
        self.shape = shape
        f = (h / 2.0) / np.tan(config.vertical_fov / 2.0)
        self.K = np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
        c, s = np.cos(config.pitch), np.sin(config.pitch)
        # rows: camera x (right), y (down), z (optical axis), in car coordinates (x forward, y left, z up)
        self.R = np.array([[0.0, -1.0, 0.0], [-s, 0.0, -c], [c, 0.0, -s]])
        self.offset = np.array([config.forward, 0.0, config.height])
        self.T = texture_to_world

    def homography(self, x: float, y: float, yaw: float) -> np.ndarray:
        """Texture pixel → image pixel, for the car at (x, y, ψ)."""
        c, s = np.cos(yaw), np.sin(yaw)
        world_to_car = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # Rz(−ψ)
        M = np.empty((3, 3))
        M[:, :2] = self.R @ world_to_car[:, :2]
        M[:, 2] = self.R @ (-world_to_car @ np.array([x, y, 0.0]) - self.offset)
        return self.K @ M @ self.T

    def render(self, texture: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
        h, w = self.shape
        return cv2.warpPerspective(texture, self.homography(x, y, yaw), (w, h), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0.55)


class LineTracking(gym.Env):
    """See the module docstring. `info` per step: reward parts, distance, heading_error, steer_rate, pose,
    speed, intervention, interventions (this lap), lap_finished, laps (since the last seeded reset).
    `near_index` is the line segment nearest to the car (a warm start for the next nearest-point search)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, config: LineTrackingConfig = LineTrackingConfig(), render_mode: str | None = None):
        self.config = config
        self.render_mode = render_mode
        self.line = layout_line(config.layout)
        self.start_finish = self.line.start_finish(config.start_finish_arc, config.start_finish_half_width)
        self.texture, texture_to_world = floor_texture(self.line, config.floor_seed)
        self.camera = ForwardCamera(config.camera, FRAME_SHAPE, texture_to_world)
        self.action_space = gym.spaces.Box(np.array(ACTION_LOW, np.float32), np.array(ACTION_HIGH, np.float32))
        self.observation_space = gym.spaces.Box(0, 1, (*FRAME_SHAPE, 2), np.uint8)
        self.dvs = EventCamera(FRAME_SHAPE, config.dt, config.dvs)
        self._started = False
        self.image = None
        self.time = 0.0  # s since construction: a clock that, like a real one, does not restart

    # --- state ---------------------------------------------------------------------------------------
    def _place_on_line(self, s: float | None = None, near_xy=None):
        if near_xy is not None:
            nearest = self.line.nearest(near_xy, self.near_index)
            point, heading, self.near_index = nearest.point, nearest.heading, nearest.index
        else:
            point, heading = self.line.at(s)
            self.near_index = self.line.nearest(point).index
        self.x, self.y = float(point[0]), float(point[1])
        self.yaw, self.v, self.steer = heading, 0.0, 0.0
        # the reference sits at the car's mid-point, so shift the rear axle back along the heading
        half = self.config.car.wheelbase / 2.0
        self.x -= half * np.cos(heading)
        self.y -= half * np.sin(heading)

    def centre(self) -> np.ndarray:
        half = self.config.car.wheelbase / 2.0
        return np.array([self.x + half * np.cos(self.yaw), self.y + half * np.sin(self.yaw)])

    def pose(self) -> tuple[float, float, float]:
        """(x, y, ψ) of the car's mid-point (what a localiser reports as /pose)."""
        cx, cy = self.centre()
        return float(cx), float(cy), float(self.yaw)

    def _camera_image(self) -> np.ndarray:
        image = self.camera.render(self.texture, self.x, self.y, self.yaw)
        sun = self.config.sun
        if sun.enabled:
            t = self.time
            h, w = FRAME_SHAPE
            cx = (0.5 + 0.45 * np.sin(2 * np.pi * sun.patch_speed * t)) * w
            cy = (0.4 + 0.3 * np.cos(2 * np.pi * sun.patch_speed * 0.7 * t)) * h
            yy, xx = np.ogrid[0:h, 0:w]
            patch = sun.patch_gain * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * sun.patch_radius**2))
            flicker = 1.0 + sun.flicker_amplitude * np.sin(2 * np.pi * sun.flicker_hz * t) \
                * (0.5 + 0.5 * self.np_random.random())
            image = np.clip(image * flicker + patch, 0.0, 1.0).astype(np.float32)
        return image

    # --- gym API -------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        fresh = seed is not None or not self._started or (options or {}).get("restart", False)
        if fresh:
            if seed is not None:
                self.dvs.rng = np.random.default_rng(seed + 1)
            self._place_on_line(self.config.start_finish_arc + self.config.start_arc)
            self.laps = LapCounter(self.start_finish)
            self._started = True
            self.image = self._camera_image()
            self.dvs.reset(self.image)
            self._frame = self.dvs.reset(self.image)
        self.lap_steps, self.lap_interventions = 0, 0
        return self._frame, {"laps": self.laps.laps, "pose": self.pose()}

    #: What changes as the car drives (the rest is made from the config): pose, speed and steering, the clock, the
    #: lap counter, the event camera (its reference, noise generator and clock), the last image and event frame,
    #: and the sun's random generator.
    _STATE = ("x", "y", "yaw", "v", "steer", "near_index", "time", "laps", "lap_steps", "lap_interventions",
              "_started", "image", "_frame", "dvs", "_np_random", "_np_random_seed")

    def get_state(self) -> bytes:
        """Everything the next steps depend on, so that `set_state` continues exactly here (a resumed run)."""
        return pickle.dumps({name: getattr(self, name, None) for name in self._STATE})

    def set_state(self, state: bytes):
        """Go on from `get_state`'s bytes; returns the current observation."""
        for name, value in pickle.loads(state).items():
            setattr(self, name, value)
        return self._frame

    def step(self, action):
        cfg, car = self.config, self.config.car
        a = np.clip(np.asarray(action, np.float64), ACTION_LOW, ACTION_HIGH)
        dt = cfg.dt
        previous_centre, previous_steer = self.centre(), self.steer
        target = a[0] * car.max_steer
        self.steer += (target - self.steer) * min(dt / car.steer_lag, 1.0)
        self.v = max(0.0, self.v + (car.max_accel * a[1] - car.max_brake * a[2] - car.drag * self.v) * dt)
        self.x += self.v * np.cos(self.yaw) * dt
        self.y += self.v * np.sin(self.yaw) * dt
        self.yaw = float(wrap_angle(self.yaw + self.v / car.wheelbase * np.tan(self.steer) * dt))
        self.time += dt
        self.lap_steps += 1

        centre = self.centre()
        nearest = self.line.nearest(centre, self.near_index)
        self.near_index = nearest.index
        heading_error = float(wrap_angle(self.yaw - nearest.heading))
        steer_rate = (self.steer - previous_steer) / dt
        reward, parts = cfg.reward(nearest.distance, heading_error, steer_rate)
        intervention = nearest.distance > cfg.d_max
        lap_finished = self.laps.update(previous_centre, centre, skip=intervention)
        if intervention:
            self._place_on_line(near_xy=centre)
            self.lap_interventions += 1
        self.image = self._camera_image()
        if intervention:
            self.dvs.reset(self.image)  # the operator lifted the car: no events from the carrying
        frame = self._frame = self.dvs(self.image)
        truncated = lap_finished or self.lap_steps >= cfg.max_lap_steps
        x, y, yaw = self.pose()
        info = {
            **parts, "distance": nearest.distance, "heading_error": heading_error, "steer_rate": steer_rate,
            "x": x, "y": y, "yaw": yaw, "speed": self.v, "steer": self.steer, "time": self.time,
            "intervention": intervention, "interventions": self.lap_interventions, "lap_finished": lap_finished,
            "laps": self.laps.laps, "action": a,
        }
        return frame, reward, False, truncated, info

    def render(self):
        return None if self.image is None else (np.clip(self.image, 0, 1) * 255).astype(np.uint8)


class SteeringOnly(gym.ActionWrapper):
    """The paper's policy steers: its action (steer,) drives the car as (steer, cruise throttle, no brake)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.throttle = env.unwrapped.config.car.cruise_throttle

    def action(self, action):
        return np.array([np.asarray(action, np.float64).reshape(-1)[0], self.throttle, 0.0])


def make_linetracking(config: LineTrackingConfig = LineTrackingConfig(), *, shift_rad: float = 0.0,
                      shift_after_steps: int = 0) -> gym.Env:
    """The task's environment: the simulator driven by a steering policy (`SteeringOnly`), with the steering
    offset δ_s (rad) added after N_s steps when `shift_rad` ≠ 0."""
    env = SteeringOnly(LineTracking(config))
    if shift_rad != 0.0:
        env = SteeringShift(env, shift_rad / config.car.max_steer, shift_after_steps)
    return env


def trajectory_point(env: gym.Env, info: dict) -> tuple[float, ...]:
    """(x, y, on_line, intervention, steer, throttle, brake) per step, for the report's lap plots (on_line: within
    the distance slack; the action after the simulator's clip to its box)."""
    slack = env.unwrapped.config.reward.slack_distance
    return (info["x"], info["y"], float(info["distance"] <= slack), float(info["intervention"]),
            *(float(v) for v in info["action"]))


def trace_summary(trace: np.ndarray) -> dict:
    """Per lap, from the `trajectory_point` rows: the fraction of steps farther from the line than its slack."""
    return {"off_line_fraction": 1.0 - float(np.mean(np.asarray(trace, np.float64)[:, 2]))}
