"""Plane geometry shared by the LineTracking simulator and the lap segmentation of run logs.

A closed line is a `ClosedPolyline` of N points (N, 2) in metres, ordered in the driving direction. A lap is
a crossing of the start/finish segment A→B from its right to its left side (the driving direction is the
segment's left normal); `crossing_sign` is the one test both the simulator and the log reader use, `side`
the side of the segment a point lies on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def wrap_angle(a):
    """Angle(s) wrapped to (−π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(a, np.float64), 2.0 * np.pi)


@dataclass(frozen=True)
class Nearest:
    distance: float  # ‖p − q‖ to the nearest point q on the line
    index: int  # segment index i (q lies on points[i] → points[i + 1])
    heading: float  # direction of that segment, rad
    point: np.ndarray  # q, (2,)


class ClosedPolyline:
    """A closed polyline (the last point connects back to the first)."""

    def __init__(self, points: np.ndarray):
        points = np.asarray(points, np.float64)
        if points.ndim != 2 or points.shape[1] != 2 or len(points) < 3:
            raise ValueError(f"a closed line needs (N ≥ 3, 2) points, got shape {points.shape}")
        self.points = points
        self.deltas = np.roll(points, -1, axis=0) - points  # segment i: points[i] → points[i + 1]
        self.lengths = np.linalg.norm(self.deltas, axis=1)
        self.headings = np.arctan2(self.deltas[:, 1], self.deltas[:, 0])
        self.arc = np.concatenate([[0.0], np.cumsum(self.lengths)])  # arc length at each point, (N + 1,)

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def nearest(self, p, near: int | None = None, window: int = 40) -> Nearest:
        """Nearest point to p; with `near`, only segments within ±window of that index are searched."""
        p = np.asarray(p, np.float64)
        n = len(self.points)
        idx = np.arange(n) if near is None or 2 * window + 1 >= n else (np.arange(-window, window + 1) + near) % n
        start, d = self.points[idx], self.deltas[idx]
        t = np.clip(np.einsum("ij,ij->i", p - start, d) / np.maximum(self.lengths[idx] ** 2, 1e-18), 0.0, 1.0)
        q = start + t[:, None] * d
        dist = np.linalg.norm(q - p, axis=1)
        k = int(np.argmin(dist))
        i = int(idx[k])
        return Nearest(float(dist[k]), i, float(self.headings[i]), q[k])

    def distances(self, points: np.ndarray, block: int = 256) -> np.ndarray:
        """Distance of each of M points (M, 2) to the line, (M,); computed `block` points at a time."""
        points = np.asarray(points, np.float64)
        out = np.empty(len(points))
        for k in range(0, len(points), block):
            rel = points[k : k + block, None, :] - self.points[None, :, :]  # (B, N, 2)
            t = np.clip(np.einsum("mnj,nj->mn", rel, self.deltas) / np.maximum(self.lengths**2, 1e-18), 0.0, 1.0)
            out[k : k + block] = np.min(np.linalg.norm(rel - t[..., None] * self.deltas[None], axis=2), axis=1)
        return out

    def at(self, s: float) -> tuple[np.ndarray, float]:
        """(point, heading) at arc length s (taken modulo the length)."""
        s = float(s) % self.length
        i = int(np.searchsorted(self.arc, s, side="right") - 1)
        i = min(i, len(self.points) - 1)
        frac = (s - self.arc[i]) / max(self.lengths[i], 1e-18)
        return self.points[i] + frac * self.deltas[i], float(self.headings[i])

    def start_finish(self, s: float, half_width: float) -> np.ndarray:
        """The start/finish segment [A, B] (2, 2) across the line at arc length s, oriented so that driving
        along the line crosses it from right to left."""
        q, heading = self.at(s)
        normal = np.array([-np.sin(heading), np.cos(heading)])  # left of the driving direction
        # driving direction = left normal of A→B  ⇔  A→B points to the right of the driving direction
        return np.stack([q + half_width * normal, q - half_width * normal])


def side(p, segment: np.ndarray) -> float:
    """(B − A) × (p − A) for segment A→B: > 0 where p lies left of the line through A→B, < 0 right of it."""
    (ax, ay), (bx, by) = np.asarray(segment, np.float64)
    return float((bx - ax) * (p[1] - ay) - (by - ay) * (p[0] - ax))


def crossing_sign(p0, p1, segment: np.ndarray) -> int:
    """+1 if the move p0 → p1 crosses segment A→B from its right to its left, −1 the other way, else 0."""
    a, b = np.asarray(segment[0], np.float64), np.asarray(segment[1], np.float64)
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    move = p1 - p0
    s0, s1 = side(p0, segment), side(p1, segment)
    if not (s0 <= 0.0 < s1 or s1 <= 0.0 < s0):
        return 0
    # p0→p1 straddles the infinite line AB; does AB's segment straddle the move's line?
    c_a = move[0] * (a[1] - p0[1]) - move[1] * (a[0] - p0[0])
    c_b = move[0] * (b[1] - p0[1]) - move[1] * (b[0] - p0[0])
    if c_a * c_b > 0.0:
        return 0
    return 1 if s1 > 0.0 else -1


class LapCounter:
    """Counts laps as forward crossings of a start/finish segment; a backward crossing must be undone first.

    `update(p0, p1, skip)` returns True when the move completes a lap. Moves flagged `skip` (an operator
    intervention teleports the car) are not tested.
    """

    def __init__(self, segment: np.ndarray):
        self.segment = np.asarray(segment, np.float64)
        self.net = 0  # forward minus backward crossings
        self.laps = 0

    def update(self, p0, p1, skip: bool = False) -> bool:
        if skip:
            return False
        self.net += crossing_sign(p0, p1, self.segment)
        if self.net > self.laps:
            self.laps = self.net
            return True
        return False
