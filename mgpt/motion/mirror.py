"""Left/right mirroring of joints, features and captions (HumanML3D's "M<id>" augmentation).

Mirroring = negate x and swap each left joint with its right partner. In feature space this is
exact for a skeleton whose raw offsets of a left/right pair are x-mirrors of each other: the root
turns the other way (angular velocity and x velocity change sign), positions and velocities get
x negated and swapped, and every joint rotation R becomes M R M with M = diag(-1, 1, 1), i.e. the
6-D columns c0 -> (c0x, -c0y, -c0z) and c1 -> (-c1x, c1y, c1z). `joints_to_features` of mirrored
joints differs from `mirror_features` only through retargeting, because the target skeleton's
left and right bone lengths are not exactly equal.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from mgpt.motion.errors import MotionShapeError
from mgpt.motion.skeleton import Skeleton, get_skeleton

_X_FLIP = np.array([-1.0, 1.0, 1.0])
_COL0_FLIP = np.array([1.0, -1.0, -1.0])


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


def _const(values: np.ndarray, like: Any) -> Any:
    if _is_torch(like):
        import torch  # only for tensor input: mgpt.motion imports without torch

        return torch.as_tensor(values, dtype=like.dtype, device=like.device)
    return values.astype(like.dtype if np.issubdtype(like.dtype, np.floating) else np.float64)


def mirror_joints(joints: Any, skeleton: str | Skeleton = "humanml3d") -> Any:
    """(..., J, 3) positions -> mirrored positions (x negated, left/right joints swapped)."""
    skel = get_skeleton(skeleton)
    if tuple(joints.shape[-2:]) != (skel.num_joints, 3):
        raise MotionShapeError(
            f"expected (..., {skel.num_joints}, 3) joints for {skel.name!r}, got {tuple(joints.shape)}"
        )
    perm = skel.mirror_permutation
    return joints[..., perm, :] * _const(_X_FLIP, joints)


def _feature_permutation_and_sign(skel: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Index and sign vectors with mirrored = features[..., index] * sign."""
    for left, right in zip(skel.left_joints, skel.right_joints):
        if not np.allclose(skel.raw_offsets[left] * _X_FLIP, skel.raw_offsets[right]):
            raise MotionShapeError(
                f"skeleton {skel.name!r}: raw offsets of joints {left} and {right} are not x-mirrors, "
                "so features cannot be mirrored exactly"
            )
    j = skel.num_joints
    perm = skel.mirror_permutation
    s = skel.feature_slices()
    index = np.arange(skel.feature_dim)
    sign = np.ones(skel.feature_dim)
    sign[0] = -1.0  # turning left becomes turning right
    sign[1] = -1.0  # x velocity in the facing frame

    ric = np.arange(s["ric"].start, s["ric"].stop).reshape(j - 1, 3)
    index[s["ric"]] = ric[perm[1:] - 1].ravel()
    sign[s["ric"]] = np.tile(_X_FLIP, j - 1)

    rot = np.arange(s["rotations"].start, s["rotations"].stop).reshape(j - 1, 6)
    index[s["rotations"]] = rot[perm[1:] - 1].ravel()
    sign[s["rotations"]] = np.tile(np.concatenate([_COL0_FLIP, _X_FLIP]), j - 1)

    vel = np.arange(s["velocities"].start, s["velocities"].stop).reshape(j, 3)
    index[s["velocities"]] = vel[perm].ravel()
    sign[s["velocities"]] = np.tile(_X_FLIP, j)

    contacts = np.arange(s["foot_contacts"].start, s["foot_contacts"].stop)
    index[s["foot_contacts"]] = contacts[[2, 3, 0, 1]]  # (left ankle, left toe) <-> (right ...)
    return index, sign


def mirror_features(features: Any, skeleton: str | Skeleton = "humanml3d") -> Any:
    """(..., D) features -> features of the mirrored motion (numpy or torch)."""
    skel = get_skeleton(skeleton)
    if features.shape[-1] != skel.feature_dim:
        raise MotionShapeError(
            f"expected (..., {skel.feature_dim}) features for {skel.name!r}, got {tuple(features.shape)}"
        )
    index, sign = _feature_permutation_and_sign(skel)
    if _is_torch(features):
        import torch  # only for tensor input: mgpt.motion imports without torch

        return features[..., torch.as_tensor(index, device=features.device)] * _const(sign, features)
    return features[..., index] * _const(sign, features)


_SIDE = re.compile(
    r"\b(left|right)(?=(?:wards?|most|hand(?:ed)?|s)?\b)",
    flags=re.IGNORECASE,
)
_SWAP = {"left": "right", "right": "left"}


def _swap_keep_case(match: re.Match[str]) -> str:
    word = match.group(1)
    other = _SWAP[word.lower()]
    if word.isupper():
        return other.upper()
    if word[0].isupper():
        return other.capitalize()
    return other


def mirror_caption(text: str | list[str]) -> str | list[str]:
    """Swap the words left and right, keeping case; also in leftward(s), rightmost, left-hand,
    left-handed, lefthand, lefts. Words like "rightly" or "righteous" are untouched. Plain text
    cannot tell the verb "left" (past of leave) from the side; a list of "word/POS" tokens is
    handed to `mirror_tokens`, which can."""
    if isinstance(text, list):
        return mirror_tokens(text)
    if not isinstance(text, str):
        raise TypeError(f"mirror_caption takes a str or a list of 'word/POS' tokens, got {type(text).__name__}")
    return _SIDE.sub(_swap_keep_case, text)


def mirror_tokens(tokens: list[str]) -> list[str]:
    """Mirror HumanML3D "word/POS" tokens: swap left/right in the word, keep the POS tag.

    Tokens tagged VERB are left alone (HumanML3D lemmatises "left" of "he left" to "leave", but a
    stray VERB "left" is still not a side).
    """
    out = []
    for token in tokens:
        word, sep, pos = token.rpartition("/")
        if not sep:
            out.append(_SIDE.sub(_swap_keep_case, token))
        elif pos.upper() == "VERB":
            out.append(token)
        else:
            out.append(f"{_SIDE.sub(_swap_keep_case, word)}/{pos}")
    return out
