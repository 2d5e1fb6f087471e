"""CarRacing-v3 for the paper's simulation experiment (docs/design.md § Tasks).

* `CentrelinePenalty`: r' = r − k · min_i ‖p_car − c_i‖ with c_i the track keypoints (x, y) of
  `env.unwrapped.track`; `info` keeps the standard reward, the modified reward and the distance. Its options
  are the authors' rewards (`PENALTY_MODES`, `double_count`; params `env.penalty_mode`, `env.penalty_double_count`,
  which only the learners' environment takes: evaluations always score ours).
* `SteeringShift`: adds δ_s to the steering command once N_s environment steps have passed (counted over
  all episodes), clipped to [−1, 1].
* `PotentialShaping` (optional, params `env.tile_shaping`): potential-based shaping of the tile reward for the
  learners, in `info["reward_shaping"]`; the reward itself stays the environment's.
* `ScaleObservation`: uint8 frames → float32 in [0, 1].
* `ClipToBox` (rtrrl/envs/wrappers.py): the policy's symmetric box [−1, 1]³ onto the environment's
  [−1, 1]×[0, 1]×[0, 1]. CarRacing itself clips gas to [0, 1] and ignores brake ≤ 0, so the clip changes
  nothing it does; it makes the applied action explicit (`info["action"]`).
* `make_carracing`: the four around `rtrrl.envs.fast_carracing.FastCarRacing` (gymnasium's `CarRacing-v3` with
  byte-identical frames drawn ≈ 3× faster; `renderer="stock"` for gymnasium's own). One lap = one episode
  (lap completion, leaving the playfield, or the 1000-step limit).

Track seeds: demonstrations use `DEMO_SEEDS`, evaluation `EVAL_SEEDS`, fine-tuning `FINETUNE_SEED`,
behaviour cloning's closed-loop model selection `SELECT_SEEDS`; the four sets are disjoint.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from rtrrl.envs.wrappers import ClipToBox, SteeringShift

DEMO_SEEDS = tuple(range(0, 1000))
EVAL_SEEDS = (10_001, 10_002, 10_003)
FINETUNE_SEED = 20_000
SELECT_SEEDS = (30_001, 30_002)
ACTION_LOW = (-1.0, 0.0, 0.0)  # steer, gas, brake: the environment's box (the policy's is [−1, 1]³)
ACTION_HIGH = (1.0, 1.0, 1.0)
ACTION_NAMES = ("steer", "gas", "brake")


def track_keypoints(env: gym.Env) -> np.ndarray:
    """(N, 2) centreline keypoints (x, y) of the current track."""
    return np.asarray([(x, y) for _, _, x, y in env.unwrapped.track], np.float64)


def car_position(env: gym.Env) -> np.ndarray:
    return np.asarray(env.unwrapped.car.hull.position, np.float64)


def on_road(env: gym.Env) -> bool:
    """Whether any wheel touches a road tile."""
    return any(len(wheel.tiles) > 0 for wheel in env.unwrapped.car.wheels)


def rescored_return(standard, modified, k: float, k_other: float):
    """The modified return (scalar or array) had the penalty scale been `k_other` instead of `k`, from the same
    episodes: the penalty is k·Σ distance, so r(k') = r_standard − (k'/k)·(r_standard − r(k)). Exact for the
    same driving; a policy fitted to k' would drive differently."""
    if k <= 0:
        raise ValueError(f"a return made at k = {k} carries no distance to rescore")
    return standard - (k_other / k) * (standard - modified)


#: What the penalty p_t charges (k per unit): the hull's distance from the nearest keypoint (ours, and the paper's
#: text), the mean over the four wheels of each one's distance from its nearest keypoint, or log(1 + the hull's).
#: The last two are versions of the authors' `carracing_penalty.py` (FranzKnut/jax_rl_util), with c = 0.01 for
#: the wheels'.
PENALTY_MODES = ("hull", "wheels", "log")


def nearest_distance(keypoints: np.ndarray, point) -> float:
    return float(np.min(np.linalg.norm(keypoints - np.asarray(point, np.float64), axis=1)))


class CentrelinePenalty(gym.Wrapper):
    """r'_t = r_t − k·p_t, p_t the distance of `mode` (`PENALTY_MODES`); info["centre_distance"] is always the hull's.

    `double_count` is the authors' mechanism: after the step it also subtracts k·p_t from the environment's own
    cumulative `reward`, which gymnasium's next step turns into step_reward = r_{t+1} − k·p_t, so every penalty is
    counted twice, r'_t = r_t − k·p_t − k·p_{t−1} (k_eff ≈ 2k; p_{−1} = 0, and the last step's penalty only once).
    The frames' score display shows the penalised sum, as theirs did. Gymnasium's step that leaves the playfield
    pays −100 whatever its sum, so there r'_t = −100 − k·p_t. info["reward_standard"] stays the tile reward."""

    def __init__(self, env: gym.Env, k: float = 0.1, mode: str = "hull", double_count: bool = False):
        super().__init__(env)
        if k < 0:
            raise ValueError(f"centreline penalty k must be ≥ 0, got {k}")
        if mode not in PENALTY_MODES:
            raise ValueError(f"penalty mode must be one of {PENALTY_MODES}, got {mode!r}")
        self.k, self.mode, self.double_count = k, mode, double_count
        self._keypoints, self._pending = None, 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._keypoints, self._pending = track_keypoints(self.env), 0.0
        return obs, info

    def penalty(self, hull_distance: float) -> float:
        """p_t of the mode, from the hull's distance (the wheels' are read off the car)."""
        if self.mode == "hull":
            return hull_distance
        if self.mode == "log":
            return float(np.log1p(hull_distance))
        wheels = self.env.unwrapped.car.wheels
        return float(np.mean([nearest_distance(self._keypoints, w.position) for w in wheels]))

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        distance = nearest_distance(self._keypoints, car_position(self.env))
        p = self.penalty(distance)
        standard = float(reward)
        if self.double_count:
            left_playfield = terminated and info.get("lap_finished") is False  # step_reward = −100, no difference taken
            standard = standard if left_playfield else standard + self._pending
            self.env.unwrapped.reward -= self.k * p  # counted again in the next step's difference
            self._pending = self.k * p
        modified = float(reward) - self.k * p
        info = {**info, "reward_standard": standard, "reward_modified": modified, "centre_distance": distance,
                "penalty": p}
        return obs, modified, terminated, truncated, info


class PotentialShaping(gym.Wrapper):
    """Potential-based shaping of the tile reward, for learners only (Ng, Harada & Russell 1999):
    F = γΦ(s') − Φ(s), Φ = 0 at termination, in info["reward_shaping"], which the learners add
    (rtrrl.train.online.run_episodes). The reward this wrapper returns is the environment's, unchanged (returns,
    logs and evaluation stay comparable); the learner's reward r + F has the same optimal policies. `potential`
    is Φ of the current state.

    Φ(s) = c·(a(s) − n(s)): CarRacing pays c = 1000/N for each new tile, a spike every ≈ 3 steps that dominates
    the per-step reward's variance (std ≈ 1.7 per step for the scripted driver on track 20000, against ≈ 0.45
    for the rest); a is the car's progress along the centreline in keypoint segments (unwrapped, at most 2
    segments per step), n the tiles visited. F turns each spike into c·Δa per step.
    """

    def __init__(self, env: gym.Env, gamma: float):
        super().__init__(env)
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"shaping γ must be in [0, 1], got {gamma}")
        self.gamma = gamma

    def _progress(self) -> float:
        """The car's progress now, in keypoint segments along the centreline (unwrapped)."""
        pos, kp = car_position(self.env), self._keypoints
        n = len(kp)
        i = int(np.argmin(np.linalg.norm(kp - pos, axis=1)))
        p, q = kp[i], kp[(i + 1) % n]
        start, end, offset = p, q, 0.0  # the segment the car is on, and where it starts (in segments from i)
        if np.dot(pos - p, q - p) < 0.0:  # behind keypoint i: on the segment that ends there
            start, end, offset = kp[(i - 1) % n], p, -1.0
        t = float(np.dot(pos - start, end - start) / np.dot(end - start, end - start))
        a = i + float(np.clip(offset + t, -1.0, 1.0))
        if self._progress_now is not None:
            step = a - self._progress_now
            a = self._progress_now + float(np.clip(step - n * np.round(step / n), -2.0, 2.0))
        return a

    def _potential(self) -> float:
        self._progress_now = self._progress()
        return self._tile_reward * (self._progress_now - self.env.unwrapped.tile_visited_count)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._keypoints = track_keypoints(self.env)
        self._tile_reward, self._progress_now = 1000.0 / len(self._keypoints), None  # c = 1000/N
        self.potential = self._potential()
        return obs, {**info, "reward_shaping": 0.0}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        phi = 0.0 if terminated else self._potential()
        shaping, self.potential = self.gamma * phi - self.potential, phi
        return obs, reward, terminated, truncated, {**info, "reward_shaping": shaping}


class ScaleObservation(gym.ObservationWrapper):
    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = gym.spaces.Box(0.0, 1.0, env.observation_space.shape, np.float32)

    def observation(self, obs):
        return np.asarray(obs, np.float32) / 255.0


RENDERERS = ("fast", "stock")  # rtrrl.envs.fast_carracing (the same frames, ≈ 3× faster steps) or gymnasium's own


def make_carracing(
    penalty_k: float = 0.1,
    *,
    shift_delta: float = 0.0,
    shift_after_steps: int = 0,
    scale: bool = True,
    render_mode: str | None = None,
    max_episode_steps: int = 1000,
    renderer: str = "fast",
    shaping_gamma: float | None = None,
    penalty_mode: str = "hull",
    penalty_double_count: bool = False,
) -> gym.Env:
    """`shaping_gamma`: wrap in `PotentialShaping` (of the tile reward) with this γ; None: no shaping.
    `penalty_mode`, `penalty_double_count`: `CentrelinePenalty`'s (the authors' rewards)."""
    if renderer not in RENDERERS:
        raise ValueError(f"renderer must be 'fast' (rtrrl.envs.fast_carracing) or 'stock', got {renderer!r}")
    if renderer == "fast":  # the same frames, ≈ 3× faster steps; importing registers the id
        from rtrrl.envs.fast_carracing import FAST_CARRACING_ID as env_id
    else:
        env_id = "CarRacing-v3"
    env = gym.make(env_id, render_mode=render_mode, max_episode_steps=max_episode_steps)
    env = CentrelinePenalty(ClipToBox(env), penalty_k, penalty_mode, penalty_double_count)
    if shaping_gamma is not None:
        env = PotentialShaping(env, shaping_gamma)
    if shift_delta != 0.0:
        env = SteeringShift(env, shift_delta, shift_after_steps)
    return ScaleObservation(env) if scale else env


def trajectory_point(env: gym.Env, info: dict) -> tuple[float, ...]:
    """(x, y, on_road, speed, steer, gas, brake) per step: the car, and the action it was given (after the clip)."""
    x, y = car_position(env)
    speed = float(np.linalg.norm(env.unwrapped.car.hull.linearVelocity))
    return (float(x), float(y), float(on_road(env)), speed, *(float(a) for a in info["action"]))


def trace_summary(trace: np.ndarray) -> dict:
    """Per lap, from the `trajectory_point` rows: mean speed, the fraction of steps off the road, and the mean
    |steer|, gas and brake the car received (after the clip: a sampled pedal below 0 reaches it as 0, so the
    samples' mean gas exceeds the mode's where μ sits near 0)."""
    trace = np.asarray(trace, np.float64)
    return {"mean_speed": float(np.mean(trace[:, 3])), "off_road_fraction": 1.0 - float(np.mean(trace[:, 2])),
            "mean_abs_steer": float(np.mean(np.abs(trace[:, 4]))), "mean_gas": float(np.mean(trace[:, 5])),
            "mean_brake": float(np.mean(trace[:, 6]))}
