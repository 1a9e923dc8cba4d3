"""The real side of the protocol: the test motions, one caption drawn per motion and replication.

Each replication r draws, with a generator seeded by (seed, r), one caption for every captioned
motion of the split; a timed caption crops the motion to its sub-clip. The motion is then cut to
its first `max_frames` frames and to a whole number of evaluator units (4 frames), which is what
the evaluator reads anyway. The crops are deterministic (the reference loader draws random
crops), so the only randomness of a replication is the caption draw, the R-Precision groups and
the pair draws of Diversity / MultiModality.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mgpt.data.loader import ShardSet
from mgpt.data.motion_batch import ExampleSpec
from mgpt.data.random_access import ShardIndexDataset
from mgpt.data.records import Caption
from mgpt.data.schema import decode_motion_sample
from mgpt.eval.errors import ProtocolInputError
from mgpt.evaluator.config import EvaluatorConfig
from mgpt.motion.skeleton import HUMANML3D


@dataclass
class MotionEntry:
    """A motion of the split with all its captions (un-normalised features)."""

    id: str
    features: np.ndarray
    captions: list[Caption]
    fps: float


@dataclass
class EvalSample:
    """One (motion, caption) pair of a replication; `references` are the captions of the same clip."""

    id: str
    features: np.ndarray  # (T, D) un-normalised, T a multiple of the evaluator unit
    caption: str
    tokens: list[str]
    references: list[Caption] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return int(self.features.shape[0])


def load_split(shards: str | Path | ShardSet, split: str, keep_features: bool = True) -> tuple[list[MotionEntry], int]:
    """Captioned motions of a split in shard order, and how many motions had no caption.

    keep_features=False keeps only the captions (features become empty arrays): enough to fit a
    tagger on a large train split without holding its motions in memory.
    """
    shard_set = shards if isinstance(shards, ShardSet) else ShardSet(shards)
    index = ShardIndexDataset(shard_set, split, ExampleSpec(), normalize=False)
    entries, uncaptioned = [], 0
    for i in range(len(index)):
        sample = decode_motion_sample(index.raw(i))
        if not sample.captions:
            uncaptioned += 1
            continue
        features = np.array(sample.features) if keep_features else np.zeros((0, sample.features.shape[1]), np.float32)
        entries.append(MotionEntry(sample.meta.id, features, sample.captions, sample.meta.fps))
    return entries, uncaptioned


def _clip(entry: MotionEntry, caption: Caption, max_frames: int, unit: int) -> np.ndarray | None:
    feats = entry.features
    if not caption.whole:
        first = min(int(caption.start * entry.fps), feats.shape[0] - 1)
        stop = max(first + 1, min(int(caption.end * entry.fps), feats.shape[0]))
        feats = feats[first:stop]
    feats = feats[:max_frames]
    usable = feats.shape[0] - feats.shape[0] % unit
    return feats[:usable] if usable >= unit else None


def draw_samples(
    entries: list[MotionEntry],
    seed: int,
    replication: int,
    max_frames: int = HUMANML3D.max_frames,
    unit: int = EvaluatorConfig.unit_length,
) -> list[EvalSample]:
    """One caption per motion for this replication (a caption whose clip is under one unit is skipped)."""
    rng = np.random.default_rng([seed, replication])
    samples = []
    for entry in entries:
        order = rng.permutation(len(entry.captions))
        for pick in order:
            caption = entry.captions[int(pick)]
            feats = _clip(entry, caption, max_frames, unit)
            if feats is None:
                continue
            same_clip = [c for c in entry.captions if (c.start, c.end) == (caption.start, caption.end)]
            samples.append(EvalSample(entry.id, feats, caption.text, list(caption.tokens), same_clip))
            break
    return samples


def completion_window(num_frames: int, task: str, keep: float, unit: int = 4) -> tuple[int, int]:
    """[first, stop) frames of a completion task that ADE / FDE score, with the official code's
    frame arithmetic on the clip length n (Python floats, truncated by int()):

        prediction: [int(n * keep), n)                      n = 60, keep 0.2  -> [12, 60)
        in-between: [int(n * keep), n - int(n * keep))      n = 60, keep 0.25 -> [15, 45)

    The LM works in codes (`mgpt.lm.templates.split_for_task`), so it generates whole units;
    the scored window can start or stop inside a unit, as in the official evaluation. Motions
    need 2 units (prediction) or 3 units (in-between) for the LM to have something to generate.
    """
    n = num_frames // unit
    if task == "prediction":
        if n < 2:
            raise ProtocolInputError(f"prediction needs motions of at least {2 * unit} frames, got {num_frames}")
        return int(num_frames * keep), num_frames
    if task == "inbetween":
        if n < 3:
            raise ProtocolInputError(f"in-between needs motions of at least {3 * unit} frames, got {num_frames}")
        kept = int(num_frames * keep)
        return kept, num_frames - kept
    raise ProtocolInputError(f"{task!r} is not a completion task (prediction, inbetween)")
