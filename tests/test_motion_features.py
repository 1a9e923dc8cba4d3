"""joints <-> features: golden tests on the real HumanML3D clips, round trips, torch twins, KIT."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from motion_synthetic import synthetic_clip

from mgpt.motion import (
    MotionShapeError,
    MotionValueError,
    UnknownSkeletonError,
    canonicalize_joints,
    features_to_joints,
    features_to_joints_torch,
    get_skeleton,
    joints_to_features,
    ric_positions,
)
from mgpt.motion.retarget import forward_kinematics, inverse_kinematics, retarget

CLIPS = ("000000", "012314")
HML = get_skeleton("humanml3d")


def _clip(shared_data, clip_id):
    root = shared_data / "humanml3d_mini"
    feats = np.load(root / "new_joint_vecs" / f"{clip_id}.npy", allow_pickle=False)
    joints = np.load(root / "new_joints" / f"{clip_id}.npy", allow_pickle=False)
    return feats, joints


@pytest.mark.parametrize("clip_id", CLIPS)
def test_features_to_joints_reproduces_dataset_joints(shared_data, clip_id):
    feats, joints = _clip(shared_data, clip_id)
    recovered = features_to_joints(feats)
    assert recovered.shape == joints.shape and recovered.dtype == feats.dtype
    error = np.abs(recovered - joints).max()
    print(f"{clip_id}: features_to_joints max abs error {error:.2e}")
    assert error < 1e-4


@pytest.mark.parametrize("clip_id", CLIPS)
def test_joints_to_features_reproduces_dataset_features(shared_data, clip_id):
    feats, joints = _clip(shared_data, clip_id)
    ours = joints_to_features(joints)
    assert ours.shape == (len(joints) - 1, 263)
    error = np.abs(ours - feats[:-1]).max()
    print(f"{clip_id}: joints_to_features max abs error {error:.2e}")
    assert error < 2e-2
    # Contacts and root height are exact; the smoothed root rotation drives the small rest.
    s = HML.feature_slices()
    np.testing.assert_array_equal(ours[:, s["foot_contacts"]], feats[:-1, s["foot_contacts"]])
    assert np.abs(ours[:, s["root_height"]] - feats[:-1, s["root_height"]]).max() < 1e-5


@pytest.mark.parametrize("clip_id", CLIPS)
def test_round_trip_equals_canonical_joints(shared_data, clip_id):
    _, joints = _clip(shared_data, clip_id)
    canonical = canonicalize_joints(joints, HML)
    recovered = features_to_joints(joints_to_features(joints.astype(np.float64)))
    # Features of T frames describe frames 0..T-1 of the canonical clip of T+1 frames.
    assert np.abs(recovered - canonical[:-1]).max() < 1e-4


def test_canonical_clip_is_on_floor_at_origin_facing_z(shared_data):
    _, joints = _clip(shared_data, "012314")
    moved = joints + np.array([3.0, 0.7, -2.0])
    turned = moved @ np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]).T
    canon = canonicalize_joints(turned, HML)
    assert abs(canon[..., 1].min()) < 1e-9
    np.testing.assert_allclose(canon[0, 0, [0, 2]], 0.0, atol=1e-9)
    across = (canon[0, 2] - canon[0, 1]) + (canon[0, 17] - canon[0, 16])
    forward = np.cross([0.0, 1.0, 0.0], across)
    np.testing.assert_allclose(forward / np.linalg.norm(forward), [0.0, 0.0, 1.0], atol=1e-9)
    # A rigidly moved clip gives the same features.
    np.testing.assert_allclose(joints_to_features(turned), joints_to_features(joints.astype(np.float64)), atol=1e-6)


@pytest.mark.parametrize("clip_id", CLIPS)
def test_recovered_bone_lengths_are_the_target_lengths(shared_data, clip_id):
    _, joints = _clip(shared_data, clip_id)
    # Scale the source clip: retargeting must restore the target bone lengths.
    recovered = features_to_joints(joints_to_features(joints.astype(np.float64) * 1.3))
    lengths = HML.bone_lengths_of(recovered)
    np.testing.assert_allclose(lengths, np.broadcast_to(HML.bone_lengths, lengths.shape), atol=1e-6)


def test_embedded_target_lengths_match_dataset(shared_data):
    _, joints = _clip(shared_data, "000000")
    np.testing.assert_allclose(HML.with_target_from(joints).bone_lengths, HML.bone_lengths, atol=1e-8)
    np.testing.assert_allclose(HML.target_offsets, HML.raw_offsets * HML.bone_lengths[:, None])


@pytest.mark.parametrize("clip_id", CLIPS)
def test_torch_matches_numpy_and_is_differentiable(shared_data, clip_id):
    feats, _ = _clip(shared_data, clip_id)
    reference = features_to_joints(feats.astype(np.float64))
    tensor = torch.tensor(feats, dtype=torch.float64, requires_grad=True)
    out = features_to_joints(tensor)
    assert isinstance(out, torch.Tensor)
    np.testing.assert_allclose(out.detach().numpy(), reference, atol=1e-10)
    out[..., 1:, :].pow(2).sum().backward()
    assert torch.isfinite(tensor.grad).all() and tensor.grad[:, 4:67].abs().sum() > 0
    j2f = joints_to_features(torch.tensor(reference))
    assert isinstance(j2f, torch.Tensor) and j2f.shape == (len(feats) - 1, 263)


def test_batched_torch_matches_per_clip(shared_data):
    a, _ = _clip(shared_data, "000000")
    b, _ = _clip(shared_data, "012314")
    frames = min(len(a), len(b))
    batch = torch.tensor(np.stack([a[:frames], b[:frames]]), dtype=torch.float32)
    out = features_to_joints_torch(batch)
    assert out.shape == (2, frames, 22, 3)
    for i, clip in enumerate((a, b)):
        np.testing.assert_allclose(out[i].numpy(), features_to_joints(clip[:frames]), atol=1e-5)
    ric = ric_positions(batch)
    assert ric.shape == (2, frames, 21, 3)
    # ric = root-relative joints in the root frame: norms equal those of the world offsets.
    world = out[..., 1:, :] - out[..., :1, :] * torch.tensor([1.0, 0.0, 1.0])
    torch.testing.assert_close(ric.norm(dim=-1), world.norm(dim=-1), atol=1e-4, rtol=0)
    np.testing.assert_allclose(features_to_joints(batch.numpy()), out.numpy(), atol=1e-5)


def test_retarget_equals_ik_then_fk():
    clip = synthetic_clip(HML, frames=30, seed=3, bone_scale=1.2)
    quats = inverse_kinematics(clip, HML, smooth_forward=False)
    source_leg = 1.2 * (HML.bone_lengths[5] + HML.bone_lengths[8])
    scale = (HML.bone_lengths[5] + HML.bone_lengths[8]) / source_leg
    fk = forward_kinematics(quats, clip[:, 0] * scale, HML.target_offsets, HML)
    np.testing.assert_allclose(retarget(clip, HML), fk, atol=1e-9)


def test_kit_synthetic_round_trip():
    kit = get_skeleton("kit")
    assert kit.feature_dim == 251 and kit.units == "mm" and kit.fps == 12.5
    clip = synthetic_clip(kit, frames=40, seed=1, bone_scale=0.9)
    feats = joints_to_features(clip, "kit")
    assert feats.shape == (39, 251)
    recovered = features_to_joints(feats, "kit")
    np.testing.assert_allclose(recovered, canonicalize_joints(clip, kit)[:-1], atol=1e-6)
    lengths = kit.bone_lengths_of(recovered)
    np.testing.assert_allclose(lengths, np.broadcast_to(kit.bone_lengths, lengths.shape), atol=1e-6)
    with pytest.raises(MotionShapeError):
        features_to_joints(feats, "humanml3d")


@pytest.mark.parametrize(("speed_m_per_s", "touching"), [(0.5, 1.0), (1.5, 0.0)])
def test_kit_contacts_use_mm_threshold(speed_m_per_s, touching):
    # The threshold is ~0.89 m/s for both skeletons; KIT works in mm at 12.5 fps.
    kit = get_skeleton("kit")
    pose = synthetic_clip(kit, frames=1, seed=2)
    step_mm = speed_m_per_s * 1000.0 / kit.fps
    clip = pose + np.arange(12)[:, None, None] * np.array([0.0, 0.0, step_mm])
    contacts = joints_to_features(clip, "kit")[:, kit.feature_slices()["foot_contacts"]]
    np.testing.assert_array_equal(contacts, touching)


def test_with_target_from_measures_a_reference_clip():
    kit = get_skeleton("kit")
    reference = synthetic_clip(kit, frames=5, seed=4, bone_scale=1.1)
    measured = kit.with_target_from(reference)
    np.testing.assert_allclose(measured.bone_lengths, kit.bone_lengths * 1.1, rtol=1e-9)
    assert get_skeleton("kit").bone_lengths[2] == kit.bone_lengths[2]  # original untouched


def test_bad_input_raises_clear_errors():
    clip = synthetic_clip(HML, frames=10)
    with pytest.raises(MotionShapeError, match="22, 3"):
        joints_to_features(clip[:, :21])
    with pytest.raises(MotionShapeError, match="at least 2 frames"):
        joints_to_features(clip[:1])
    bad = clip.copy()
    bad[3, 4, 0] = np.nan
    with pytest.raises(MotionValueError, match="NaN"):
        joints_to_features(bad)
    collapsed = clip.copy()
    collapsed[:, 4] = collapsed[:, 1]
    with pytest.raises(MotionValueError, match="zero-length bone"):
        joints_to_features(collapsed)
    with pytest.raises(MotionShapeError, match="263"):
        features_to_joints(np.zeros((5, 262)))
    with pytest.raises(UnknownSkeletonError, match="known: humanml3d, kit"):
        get_skeleton("mixamo")


def test_degenerate_facing_is_refused():
    # Every joint on one vertical line: the across vectors are vertical, so no facing direction.
    heights = np.arange(22, dtype=np.float64) * 0.05
    clip = np.zeros((6, 22, 3))
    clip[..., 1] = heights + np.arange(6)[:, None] * 0.01
    with pytest.raises(MotionValueError, match="facing direction undefined"):
        joints_to_features(clip)
