"""A dynamic vision sensor (DVS) model that turns grayscale frames into binary event frames (docs/design.md § Tasks).

Per pixel p the sensor keeps a reference log intensity ref_p. Between two frames, K sub-steps interpolate
the log intensity linearly (L_k = L_prev + (k/K)(L_cur − L_prev), k = 1…K, sub-step dt = frame_dt / K); at a
sub-step

    ON  event  if L_k − ref_p ≥  C_on  · m_p,       OFF event  if ref_p − L_k ≥ C_off · m_p,

with a per-pixel threshold mismatch m_p ~ N(1, mismatch²) drawn once, and only if the pixel's last event is
at least `refractory` seconds old; ref_p then moves by the whole number of thresholds crossed (the residual
is kept). Background noise adds independent events at `noise_rate` Hz per pixel (polarity ON with
probability `noise_on_fraction`). An event frame is (H, W, 2) uint8 ∈ {0, 1}: channel 0 = ON, 1 = OFF,
1 where the pixel had at least one event of that polarity since the last frame (no sub-frame timing).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DVSConfig:
    c_on: float = 0.25  # contrast thresholds in log intensity
    c_off: float = 0.25
    mismatch: float = 0.03  # std of the per-pixel threshold factor
    refractory: float = 1e-3  # s
    noise_rate: float = 0.2  # background events per pixel per second
    noise_on_fraction: float = 0.5
    substeps: int = 4
    eps: float = 1e-2  # L = log(I + eps), I in [0, 1]

    def __post_init__(self):
        if not (self.c_on > 0 and self.c_off > 0):
            raise ValueError(f"contrast thresholds must be > 0, got c_on={self.c_on}, c_off={self.c_off}")
        if self.substeps < 1 or self.refractory < 0 or self.noise_rate < 0 or self.mismatch < 0:
            raise ValueError("substeps ≥ 1, refractory ≥ 0, noise_rate ≥ 0 and mismatch ≥ 0 are required")


class EventCamera:
    """Stateful DVS: `reset(frame)` sets the reference, `__call__(frame)` returns the next event frame."""

    def __init__(self, shape: tuple[int, int], frame_dt: float, config: DVSConfig = DVSConfig(), *, seed: int = 0):
        self.shape, self.frame_dt, self.config = tuple(shape), float(frame_dt), config
        self.rng = np.random.default_rng(seed)
        factor = np.clip(self.rng.normal(1.0, config.mismatch, self.shape), 0.5, 1.5)
        self.c_on, self.c_off = config.c_on * factor, config.c_off * factor
        self.ref = np.zeros(self.shape)
        self.last_log = np.zeros(self.shape)
        self.last_event = np.full(self.shape, -np.inf)
        self.time = 0.0

    def log(self, frame: np.ndarray) -> np.ndarray:
        return np.log(np.asarray(frame, np.float64) + self.config.eps)

    def reset(self, frame: np.ndarray) -> np.ndarray:
        """Start from `frame` (H, W) in [0, 1] with no pending change; returns an empty event frame."""
        self.ref = self.log(frame)
        self.last_log = self.ref.copy()
        self.last_event[:] = -np.inf
        return np.zeros((*self.shape, 2), np.uint8)

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        """Advance one frame interval to `frame` (H, W) in [0, 1]; the events since the last call, (H, W, 2)."""
        cfg = self.config
        current = self.log(frame)
        step = (current - self.last_log) / cfg.substeps
        dt = self.frame_dt / cfg.substeps
        on = np.zeros(self.shape, bool)
        off = np.zeros(self.shape, bool)
        level = self.last_log
        for _ in range(cfg.substeps):
            self.time += dt
            level = level + step
            ready = self.time - self.last_event >= cfg.refractory - 1e-12
            diff = level - self.ref
            fire_on = ready & (diff >= self.c_on)
            fire_off = ready & (-diff >= self.c_off)
            if fire_on.any() or fire_off.any():
                self.ref = np.where(fire_on, self.ref + np.floor(diff / self.c_on) * self.c_on, self.ref)
                self.ref = np.where(fire_off, self.ref - np.floor(-diff / self.c_off) * self.c_off, self.ref)
                self.last_event = np.where(fire_on | fire_off, self.time, self.last_event)
                on |= fire_on
                off |= fire_off
        self.last_log = current
        if cfg.noise_rate > 0:
            p = 1.0 - np.exp(-cfg.noise_rate * self.frame_dt)  # ≥ 1 noise event in the frame interval
            noise = self.rng.random(self.shape) < p
            is_on = self.rng.random(self.shape) < cfg.noise_on_fraction
            on |= noise & is_on
            off |= noise & ~is_on
        return np.stack([on, off], axis=-1).astype(np.uint8)
