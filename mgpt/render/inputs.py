"""Checking and preparing what the renderers are handed: motions, captions, given-frame masks."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mgpt.motion.errors import UnknownSkeletonError
from mgpt.motion.skeleton import METRES_PER_UNIT, Skeleton, get_skeleton

# A given-frame specification: a (T,) boolean mask, or frame ranges [(start, end), ...] (end
# exclusive), or None (every frame generated).
GivenSpec = np.ndarray | Sequence[tuple[int, int]] | None


class RenderError(ValueError):
    """Input the renderers cannot draw, or an output they cannot write; the message says why."""


@dataclass
class PreparedMotion:
    """One motion ready to draw: joints in metres (T, J, 3), Y up, and its labels."""

    joints: np.ndarray
    given: np.ndarray  # (T,) bool, True where the frame was given (conditioning), not generated
    caption: str | None

    @property
    def num_frames(self) -> int:
        return int(self.joints.shape[0])


def resolve_skeleton(skeleton: str | Skeleton) -> Skeleton:
    try:
        return get_skeleton(skeleton)
    except UnknownSkeletonError as err:
        raise RenderError(str(err)) from None


def _check_joints(index: int, motion: object, skel: Skeleton) -> np.ndarray:
    arr = np.asarray(motion)
    J = skel.num_joints
    if arr.ndim == 2 and arr.shape[1] == skel.feature_dim:
        raise RenderError(
            f"motion {index} has shape {arr.shape}: that is a feature sequence; convert it with "
            f"mgpt.motion.features_to_joints(features, {skel.name!r}) first"
        )
    if arr.ndim != 3 or arr.shape[1:] != (J, 3):
        raise RenderError(
            f"motion {index}: expected joints of shape (T, {J}, 3) for skeleton {skel.name!r}, got {arr.shape}"
        )
    if arr.shape[0] < 1:
        raise RenderError(f"motion {index} has no frames")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise RenderError(f"motion {index}: joints must be real numbers, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        frame = int(np.argwhere(bad)[0][0])
        raise RenderError(f"motion {index} contains NaN or Inf (first in frame {frame})")
    return arr * METRES_PER_UNIT[skel.units]


def _given_mask(index: int, spec: GivenSpec, num_frames: int) -> np.ndarray:
    if spec is None:
        return np.zeros(num_frames, dtype=bool)
    arr = np.asarray(spec)
    if arr.size == 0 and arr.dtype != bool:  # an empty list of ranges: nothing given
        return np.zeros(num_frames, dtype=bool)
    if arr.dtype == bool:
        if arr.shape != (num_frames,):
            raise RenderError(f"given mask {index} has shape {arr.shape}; motion {index} needs ({num_frames},)")
        return arr.copy()
    if arr.ndim != 2 or arr.shape[1] != 2 or not np.issubdtype(arr.dtype, np.integer):
        raise RenderError(
            f"given mask {index}: expected a boolean array of shape ({num_frames},) or integer "
            f"frame ranges [(start, end), ...], got an array of shape {arr.shape} and dtype {arr.dtype}"
        )
    mask = np.zeros(num_frames, dtype=bool)
    for start, end in arr.tolist():
        if not 0 <= start < end <= num_frames:
            raise RenderError(
                f"given range ({start}, {end}) of motion {index} is outside its {num_frames} frames "
                "(need 0 <= start < end <= T, end exclusive)"
            )
        mask[start:end] = True
    return mask


def _per_motion(name: str, values: Sequence | None, count: int) -> list:
    if values is None:
        return [None] * count
    if isinstance(values, str) or len(values) != count:
        given = "a string" if isinstance(values, str) else f"{len(values)} entries"
        raise RenderError(f"{name} must be a list with one entry per motion ({count}), got {given}")
    return list(values)


def prepare_motions(
    motions: np.ndarray | Sequence[np.ndarray],
    skeleton: str | Skeleton,
    captions: Sequence[str | None] | None = None,
    given_masks: Sequence[GivenSpec] | None = None,
) -> tuple[Skeleton, list[PreparedMotion]]:
    """Validate the renderers' inputs. A single array (numpy or torch) counts as one motion,
    except a 4-D one, which is a batch (N, T, J, 3)."""
    skel = resolve_skeleton(skeleton)
    if getattr(motions, "ndim", 4) != 4:
        motions = [motions]
    motions = list(motions)
    if not motions:
        raise RenderError("no motions to render")
    caption_list = _per_motion("captions", captions, len(motions))
    given_list = _per_motion("given_masks", given_masks, len(motions))
    prepared = []
    for i, (motion, caption, given) in enumerate(zip(motions, caption_list, given_list)):
        joints = _check_joints(i, motion, skel)
        if caption is not None and not isinstance(caption, str):
            raise RenderError(f"caption {i} must be a string or None, got {type(caption).__name__}")
        prepared.append(PreparedMotion(joints, _given_mask(i, given, joints.shape[0]), caption))
    return skel, prepared
