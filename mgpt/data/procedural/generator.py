"""Seeded sampling of procedural motions: plan (families, parameters, captions), then joints.

Every motion has its own random stream, derived from (seed, index), so motion 17 is the same
whether 200 or 20,000 motions are made and motions can be generated in any order or in parallel.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mgpt.data.procedural.actions import FAMILIES, FAMILY_NAMES, compose, sample_body_style
from mgpt.data.procedural.captions import caption_set, describe
from mgpt.data.procedural.kinematics import FPS, curves_to_joints
from mgpt.data.procedural.timeline import ActionSpec
from mgpt.data.records import Caption
from mgpt.motion.skeleton import HUMANML3D

MIN_FRAMES, MAX_FRAMES = HUMANML3D.min_frames, HUMANML3D.max_frames  # feature frames, as the benchmark splits
_STREAM_MOTION, _STREAM_SPLIT = 0, 1
# A segment of a two-action motion never gets fewer joint frames than this.
_MIN_SEGMENT = 30


class ProceduralConfigError(ValueError):
    """The procedural dataset settings are out of range."""


@dataclass
class ProceduralConfig:
    num_motions: int = 1000
    seed: int = 0
    # Share of motions made of two actions in sequence ("walks forward and then jumps").
    composite_fraction: float = 0.3
    # Share of long-enough segments of a two-action motion that get their own timed caption.
    subclip_caption_fraction: float = 0.5
    min_captions: int = 3
    max_captions: int = 5
    # train / val / test shares of the ids (all ids are split; train_val = train + val).
    split_fractions: tuple[float, float, float] = (0.8, 0.05, 0.15)
    # Restrict to these families (None = all of FAMILY_NAMES).
    families: list[str] | None = None
    min_frames: int = MIN_FRAMES
    max_frames: int = MAX_FRAMES
    # Worker processes for building the files (1 = in this process); output is identical.
    workers: int = 1

    def validate(self) -> None:
        if not 1 <= self.num_motions <= 1_000_000:
            raise ProceduralConfigError(f"num_motions must be in 1..1000000, got {self.num_motions}")
        if self.seed < 0:
            raise ProceduralConfigError(f"seed must be >= 0, got {self.seed}")
        for name in ("composite_fraction", "subclip_caption_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ProceduralConfigError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if not 1 <= self.min_captions <= self.max_captions:
            raise ProceduralConfigError(
                f"need 1 <= min_captions <= max_captions, got {self.min_captions}, {self.max_captions}"
            )
        fr = self.split_fractions
        if len(fr) != 3 or min(fr) < 0 or abs(sum(fr) - 1.0) > 1e-6:
            raise ProceduralConfigError(f"split_fractions must be 3 non-negative shares summing to 1, got {fr}")
        if not MIN_FRAMES <= self.min_frames <= self.max_frames <= MAX_FRAMES:
            raise ProceduralConfigError(
                f"need {MIN_FRAMES} <= min_frames <= max_frames <= {MAX_FRAMES}, got {self.min_frames}, {self.max_frames}"
            )
        unknown = sorted(set(self.families or ()) - set(FAMILY_NAMES))
        if unknown:
            raise ProceduralConfigError(f"unknown families {unknown}; known: {list(FAMILY_NAMES)}")
        if self.families is not None and not self.families:
            raise ProceduralConfigError("families is empty; use None for all families")
        if self.workers < 1:
            raise ProceduralConfigError(f"workers must be >= 1, got {self.workers}")


@dataclass
class MotionPlan:
    """Everything about one motion except its joints: segments, captions, metadata."""

    id: str
    index: int
    segments: list[ActionSpec]
    body: dict[str, float]
    captions: list[Caption] = field(default_factory=list)

    @property
    def joint_frames(self) -> int:
        return sum(s.frames for s in self.segments)

    @property
    def family(self) -> str:
        return "+".join(s.family for s in self.segments)

    def meta(self) -> dict[str, Any]:
        """The metadata line of procedural_meta.jsonl (feature frames; times in seconds)."""
        frames = self.joint_frames - 1
        out: dict[str, Any] = {
            "id": self.id,
            "family": self.family,
            "families": [s.family for s in self.segments],
            "composite": len(self.segments) > 1,
            "frames": frames,
            "seconds": round(frames / FPS, 2),
        }
        if len(self.segments) == 1:
            spec = self.segments[0]
            out["side"] = spec.attrs.get("side")
            out.update({k: v for k, v in spec.attrs.items() if k != "side"})
        cursor, parts = 0, []
        for spec in self.segments:
            end = min(cursor + spec.frames, frames)
            parts.append({"family": spec.family, "start": cursor, "end": end, **spec.attrs})
            cursor += spec.frames
        out["segments"] = parts
        return out


def motion_id(index: int, total: int) -> str:
    """Zero-padded like HumanML3D ("000000"); wider only past a million motions."""
    return f"{index:0{max(6, len(str(total - 1)))}d}"


def _segments(rng: np.random.Generator, cfg: ProceduralConfig) -> list[ActionSpec]:
    names = list(cfg.families or FAMILY_NAMES)
    lo, hi = cfg.min_frames + 1, cfg.max_frames + 1  # one joint frame more than feature frames
    if len(names) > 1 and rng.random() < cfg.composite_fraction:
        first, second = rng.choice(names, size=2, replace=False)
        a = FAMILIES[str(first)].sample(rng, _MIN_SEGMENT, hi - 3 * _MIN_SEGMENT)
        b = FAMILIES[str(second)].sample(rng, max(_MIN_SEGMENT, lo - a.frames), hi - a.frames)
        return [a, b]
    return [FAMILIES[str(rng.choice(names))].sample(rng, lo, hi)]


def plan_motion(index: int, cfg: ProceduralConfig) -> MotionPlan:
    """The plan of motion `index`: depends only on (cfg.seed, index) and the sampling settings."""
    rng = np.random.default_rng([cfg.seed, _STREAM_MOTION, index])
    segments = _segments(rng, cfg)
    plan = MotionPlan(motion_id(index, cfg.num_motions), index, segments, sample_body_style(rng))
    count = int(rng.integers(cfg.min_captions, cfg.max_captions + 1))
    plan.captions = [Caption(text, tags) for text, tags in caption_set(segments, rng, count)]
    if len(segments) > 1:
        feature_frames, cursor = plan.joint_frames - 1, 0
        for spec in segments:
            end = min(cursor + spec.frames, feature_frames)
            # Timed captions only for sub-clips a HumanML3D loader keeps (>= MIN_FRAMES).
            if end - cursor >= MIN_FRAMES and rng.random() < cfg.subclip_caption_fraction:
                text, tags = describe([spec], rng)
                plan.captions.append(Caption(text, tags, start=round(cursor / FPS, 2), end=round(end / FPS, 2)))
            cursor += spec.frames
    return plan


def plan_joints(plan: MotionPlan, offsets: np.ndarray) -> np.ndarray:
    """Joint positions (joint_frames, 22, 3) float64 of a plan, on the target skeleton."""
    return curves_to_joints(compose(plan.segments, plan.body), offsets)


def split_ids(ids: list[str], cfg: ProceduralConfig) -> dict[str, list[str]]:
    """Deterministic train/val/test lists (each sorted) from the seed; train_val and all too."""
    rng = np.random.default_rng([cfg.seed, _STREAM_SPLIT])
    order = rng.permutation(len(ids))
    n_val = int(round(cfg.split_fractions[1] * len(ids)))
    n_test = int(round(cfg.split_fractions[2] * len(ids)))
    if len(ids) - n_val - n_test < 1:
        raise ProceduralConfigError(f"{len(ids)} motions leave no training motion with splits {cfg.split_fractions}")
    parts = {
        "val": order[:n_val],
        "test": order[n_val : n_val + n_test],
        "train": order[n_val + n_test :],
    }
    out = {name: sorted(ids[i] for i in idx) for name, idx in parts.items()}
    out["train_val"] = sorted(out["train"] + out["val"])
    out["all"] = sorted(ids)
    return out
