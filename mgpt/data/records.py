"""The record every raw-source reader yields, and the rejection it yields instead of dropping input.

Readers never raise on a bad item and never skip it silently: they yield a `Rejected` with a
reason from `REJECT_REASONS`, which the shard builder writes to the quarantine report and counts
in the manifest.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Every reason a motion can be quarantined for; the manifest counts them by these names.
REJECT_REASONS = (
    "unreadable",  # file cannot be opened/parsed (corrupt or truncated .npy, broken BVH)
    "non_finite",  # NaN or Inf in the motion
    "bad_shape",  # wrong number of dims / joints / feature size
    "too_short",  # fewer frames than the configured minimum
    "too_long",  # more frames than the configured maximum
    "missing_motion",  # a split or annotation lists an id the folder lacks
    "missing_text",  # no caption file for a motion that needs one
    "empty_caption",  # caption file present but without a usable caption
    "bad_encoding",  # caption file is not UTF-8
    "no_pose_data",  # AMASS file without poses (shape-only files)
    "duplicate_id",  # a second input with an id (or shard key) already written
    "split_conflict",  # an id listed in a second split file (it stays in the first one listed)
    "out_of_range",  # a feature value beyond mgpt.data.shard_checks.MAX_ABS_FEATURE (finite but absurd)
)


@dataclass
class Caption:
    """One caption of a motion. start == end == 0 means it covers the whole motion.

    `tokens` are HumanML3D-style "word/POS" strings (empty when the source has none).
    """

    text: str
    tokens: list[str] = field(default_factory=list)
    start: float = 0.0
    end: float = 0.0

    @property
    def whole(self) -> bool:
        return not (self.end > self.start)

    def to_dict(self) -> dict[str, Any]:
        return {"text": self.text, "tokens": list(self.tokens), "start": float(self.start), "end": float(self.end)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Caption:
        return cls(
            text=d["text"],
            tokens=list(d.get("tokens", [])),
            start=float(d.get("start", 0.0)),
            end=float(d.get("end", 0.0)),
        )


@dataclass
class MotionRecord:
    """One motion from any source.

    features: (T, D) float32 un-normalised features (263 for humanml3d, 251 for kit), or None.
    joints:   (T, J, 3) float32 joint positions (Y up, metres for humanml3d, mm for kit), or None.
    At least one of the two is set. fps is the frame rate of what is stored.
    """

    id: str
    source: str
    fps: float
    skeleton: str = "humanml3d"
    features: np.ndarray | None = None
    joints: np.ndarray | None = None
    captions: list[Caption] = field(default_factory=list)
    split: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        arr = self.features if self.features is not None else self.joints
        return 0 if arr is None else int(arr.shape[0])


@dataclass
class Rejected:
    """An input that could not become a MotionRecord, with the reason (one of REJECT_REASONS)."""

    id: str
    reason: str
    source: str
    detail: str = ""
    split: str | None = None  # the split the input was listed in, when the reader knows it
    origin: str | None = None  # the source's name in a build from several sources

    def __post_init__(self) -> None:
        if self.reason not in REJECT_REASONS:
            raise ValueError(f"unknown rejection reason {self.reason!r}; add it to REJECT_REASONS")

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "reason": self.reason, "source": self.source, "detail": self.detail}
