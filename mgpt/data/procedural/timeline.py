"""Time-curve helpers shared by the action families: keyframes, envelopes and the action spec."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mgpt.data.procedural.kinematics import FPS


@dataclass
class ActionSpec:
    """One action segment: its family, length in joint frames and parameters.

    `attrs` are the parameters a caption talks about and the metadata records (side, speed,
    repetitions, ...); `style` holds the private numbers (amplitudes, periods, idle padding)
    that make two motions with the same attrs differ.
    """

    family: str
    frames: int
    attrs: dict[str, Any] = field(default_factory=dict)
    style: dict[str, float] = field(default_factory=dict)


def deg(x: float | np.ndarray) -> float | np.ndarray:
    return np.deg2rad(x)


def keyframes(n: int, keys: list[tuple[float, float]]) -> np.ndarray:
    """Curve of n frames through (frame, value) keys with eased (cosine) interpolation.

    Before the first key and after the last the curve holds the end values; keys must be sorted.
    """
    frames = np.array([k[0] for k in keys], dtype=np.float64)
    values = np.array([k[1] for k in keys], dtype=np.float64)
    t = np.arange(n, dtype=np.float64)
    idx = np.clip(np.searchsorted(frames, t, side="right") - 1, 0, len(keys) - 1)
    nxt = np.minimum(idx + 1, len(keys) - 1)
    span = frames[nxt] - frames[idx]
    u = np.where(span > 0, (t - frames[idx]) / np.where(span > 0, span, 1.0), 0.0)
    u = np.clip(u, 0.0, 1.0)
    ease = 0.5 - 0.5 * np.cos(np.pi * u)
    return values[idx] + (values[nxt] - values[idx]) * ease


def envelope(n: int, start: float, end: float, ramp: float) -> np.ndarray:
    """0 before `start`, eased up to 1 over `ramp` frames, 1 until `end - ramp`, down to 0 at `end`."""
    ramp = max(1.0, min(ramp, (end - start) / 2))
    return keyframes(n, [(start, 0.0), (start + ramp, 1.0), (end - ramp, 1.0), (end, 0.0)])


def bump(n: int, start: float, width: float) -> np.ndarray:
    """A single smooth bump (Hann window) from `start` to `start + width`, peak 1."""
    t = (np.arange(n) - start) / max(width, 1.0)
    return np.where((t >= 0) & (t <= 1), np.sin(np.pi * np.clip(t, 0, 1)) ** 2, 0.0)


def seconds(x: float) -> float:
    return x * FPS


def split_padding(rng: np.random.Generator, total: int, active: int) -> int:
    """Idle frames before the action when `active` frames sit inside `total` (rest goes after)."""
    spare = max(0, total - active)
    return int(rng.integers(0, spare + 1)) if spare else 0


def fit_frames(rng: np.random.Generator, active: float, lo: int, hi: int, slack_s: float = 1.5) -> int:
    """A segment length in [lo, hi] that holds `active` frames plus up to `slack_s` seconds idle."""
    need = int(np.ceil(active))
    low = max(lo, need)
    high = min(hi, need + int(seconds(slack_s)))
    if low > high:
        return hi if need > hi else lo
    return int(rng.integers(low, high + 1))
