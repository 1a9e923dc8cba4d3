"""Mirroring of joints, features and captions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from motion_synthetic import synthetic_clip

from mgpt.motion import (
    MotionShapeError,
    features_to_joints,
    get_skeleton,
    joints_to_features,
    mirror_caption,
    mirror_features,
    mirror_joints,
    mirror_tokens,
)
from mgpt.motion.retarget import retarget


def _symmetric(name: str):
    """The skeleton with each left/right bone pair set to its mean length, so that retargeting
    commutes with mirroring."""
    skel = get_skeleton(name)
    lengths = (skel.bone_lengths + skel.bone_lengths[skel.mirror_permutation]) / 2
    return dataclasses.replace(skel, bone_lengths=lengths)


def test_mirror_joints_negates_x_and_swaps_sides():
    skel = get_skeleton("humanml3d")
    clip = synthetic_clip(skel, frames=4)
    mirrored = mirror_joints(clip, skel)
    np.testing.assert_allclose(mirrored[:, 1, 0], -clip[:, 2, 0])  # left hip <- right hip
    np.testing.assert_allclose(mirrored[:, 1, 1:], clip[:, 2, 1:])
    np.testing.assert_allclose(mirrored[:, 0], clip[:, 0] * [-1, 1, 1])
    np.testing.assert_allclose(mirror_joints(mirrored, skel), clip)
    with pytest.raises(MotionShapeError):
        mirror_joints(clip[:, :21], skel)


@pytest.mark.parametrize("name", ["humanml3d", "kit"])
def test_mirror_features_equals_features_of_mirrored_joints(name):
    skel = _symmetric(name)
    clip = retarget(synthetic_clip(skel, frames=50, seed=5), skel)
    expected = joints_to_features(mirror_joints(clip, skel), skel)
    got = mirror_features(joints_to_features(clip, skel), skel)
    np.testing.assert_allclose(got, expected, atol=1e-8)


def test_mirror_features_on_real_clip(shared_data):
    """On the dataset's (slightly asymmetric) skeleton: recovered joints mirror exactly, and the
    features of the mirrored joints stay close to the mirrored features."""
    root = shared_data / "humanml3d_mini"
    feats = np.load(root / "new_joint_vecs" / "012314.npy", allow_pickle=False).astype(np.float64)
    skel = get_skeleton("humanml3d")
    mirrored = mirror_features(feats, skel)
    np.testing.assert_allclose(features_to_joints(mirrored), mirror_joints(features_to_joints(feats)), atol=1e-10)
    np.testing.assert_array_equal(mirror_features(mirrored), feats)
    joints = np.load(root / "new_joints" / "012314.npy", allow_pickle=False)
    sym = _symmetric("humanml3d")
    symmetric_clip = retarget(joints, sym)
    direct = joints_to_features(mirror_joints(symmetric_clip, sym), sym)
    np.testing.assert_allclose(mirror_features(joints_to_features(symmetric_clip, sym), sym), direct, atol=1e-8)


def test_mirror_features_torch_matches_numpy():
    skel = get_skeleton("kit")
    feats = joints_to_features(synthetic_clip(skel, frames=12), skel)
    out = mirror_features(torch.tensor(feats), skel)
    assert isinstance(out, torch.Tensor)
    np.testing.assert_array_equal(out.numpy(), mirror_features(feats, skel))
    with pytest.raises(MotionShapeError):
        mirror_features(feats, "humanml3d")


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("a man kicks with his left leg.", "a man kicks with his right leg."),
        ("Left hand up, RIGHT foot forward", "Right hand up, LEFT foot forward"),
        ("he steps leftward then rightwards", "he steps rightward then leftwards"),
        ("waves the left-hand flag, a right-handed throw", "waves the right-hand flag, a left-handed throw"),
        ("turn to the right, rightly and righteous", "turn to the left, rightly and righteous"),
        ("the leftmost step", "the rightmost step"),
        ("no sides here", "no sides here"),
    ],
)
def test_mirror_caption(text, expected):
    assert mirror_caption(text) == expected
    assert mirror_caption(mirror_caption(text)) == text


def test_mirror_tokens_keep_pos_and_skip_verbs():
    tokens = ["his/DET", "left/ADJ", "leg/NOUN", "Right/PROPN", "left/VERB", "leftward/ADV"]
    assert mirror_tokens(tokens) == [
        "his/DET",
        "right/ADJ",
        "leg/NOUN",
        "Left/PROPN",
        "left/VERB",
        "rightward/ADV",
    ]
    assert mirror_caption(tokens) == mirror_tokens(tokens)
    with pytest.raises(TypeError):
        mirror_caption(3)
