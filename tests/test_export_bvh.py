"""BVH export of joint motions (rigid hierarchy + IK rotations) and the .npy exports."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mgpt.export import BvhExportConfig, ExportError, export_bvh, export_motion, read_bvh_joints, save_joints
from mgpt.motion.bvh import forward_kinematics, read_bvh
from mgpt.motion.errors import MotionShapeError, MotionValueError
from mgpt.motion.features import features_to_joints
from mgpt.motion.skeleton import get_skeleton

SMPL = get_skeleton("humanml3d")
LEAVES = ["left_foot", "right_foot", "head", "left_wrist", "right_wrist"]


def rigid_clip(skel=SMPL, frames: int = 40, seed: int = 0) -> np.ndarray:
    """(T, J, 3) clip of a rigid skeleton in the skeleton's units: tree FK of smooth random local
    rotations. The children of branch joints get non-axis-aligned offsets, as real bodies have."""
    rng = np.random.default_rng(seed)
    offsets = skel.target_offsets.copy()
    for j, p in enumerate(skel.parents):
        if p >= 0 and sum(q == p for q in skel.parents) > 1:
            offsets[j] += rng.normal(scale=0.3, size=3) * skel.bone_lengths[j]
    t = np.linspace(0.0, 1.0, frames)[:, None, None]
    phase = rng.uniform(0, 6, (1, skel.num_joints, 1))
    rotvec = rng.normal(scale=0.5, size=(1, skel.num_joints, 3)) * np.sin(2 * np.pi * t + phase)
    rotvec[:, 0] += np.array([0.0, 4.0, 0.0]) * t[:, 0]  # the root turns more than half a circle
    local = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(frames, -1, 3, 3)
    translations = np.broadcast_to(offsets, (frames, skel.num_joints, 3)).copy()
    height = 2.5 * skel.bone_lengths.max()
    translations[:, 0] = np.concatenate([np.sin(3 * t[:, 0]), np.ones((frames, 1)), 2 * t[:, 0]], -1) * height
    return forward_kinematics(skel.parents, local, translations)


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b, axis=-1).max())


def test_real_clip_round_trip_and_hierarchy(shared_data, tmp_path):
    joints = np.load(shared_data / "humanml3d_mini" / "new_joints" / "000000.npy", allow_pickle=False)
    result = export_bvh(tmp_path / "000000.bvh", joints)
    back = read_bvh_joints(result.path)
    assert back.shape == joints.shape
    assert _distance(back, joints) < 1e-3  # metres: under 1 mm
    assert result.max_error_m < 1e-3
    clip = read_bvh(result.path)
    sk = clip.skeleton
    assert clip.num_frames == joints.shape[0] and clip.frame_time == pytest.approx(0.05)
    real = [n for n, end in zip(sk.names, sk.end_site) if not end]
    assert sorted(real) == sorted(SMPL.joint_names) and len(real) == 22
    for name, parent in zip(SMPL.joint_names, SMPL.parents):  # the file's tree is SMPL's
        file_parent = sk.parents[sk.index(name)]
        assert (file_parent < 0) if parent < 0 else sk.names[file_parent] == SMPL.joint_names[parent]
    ends = [sk.names[sk.parents[j]] for j, end in enumerate(sk.end_site) if end]
    assert sorted(ends) == sorted(LEAVES)
    assert all(np.linalg.norm(sk.offsets[j]) > 0 for j, end in enumerate(sk.end_site) if end)


def test_synthetic_round_trip_metres_and_centimetres(tmp_path):
    joints = rigid_clip()
    metres = export_bvh(tmp_path / "m.bvh", joints)
    assert _distance(read_bvh_joints(metres.path), joints) < 1e-3
    cm = export_bvh(tmp_path / "cm.bvh", joints, config=BvhExportConfig(units="cm"))
    assert _distance(read_bvh_joints(cm.path, units="cm"), joints) < 1e-3
    # The same skeleton, 100 times larger numbers in the file (offsets are written to 1e-6 m).
    leg = read_bvh(cm.path).skeleton
    assert np.allclose(leg.offsets, read_bvh(metres.path).skeleton.offsets * 100, atol=2e-4)


def test_branch_offsets_follow_the_clip_not_the_axis_template(tmp_path):
    joints = rigid_clip(seed=3)
    result = export_bvh(tmp_path / "a.bvh", joints)
    hips = [SMPL.joint_names.index(n) for n in ("left_hip", "right_hip", "spine1")]
    measured = joints[0, hips] - joints[0, :1]
    fitted = result.skeleton.offsets[hips]
    # Same pairwise geometry as the clip (a rigid shape), not the template's right angles.
    assert np.allclose(fitted @ fitted.T, measured @ measured.T, atol=1e-6)
    assert not np.allclose(fitted, SMPL.target_offsets[hips], atol=1e-3)


def test_leaves_have_no_rotation_and_positions_are_the_roots(tmp_path):
    joints = rigid_clip(seed=1)
    clip = read_bvh(export_bvh(tmp_path / "a.bvh", joints).path)
    rotations, translations = clip.local_transforms()
    for name in LEAVES:
        assert np.allclose(rotations[:, clip.skeleton.index(name)], np.eye(3), atol=1e-6)
    assert np.allclose(translations[:, clip.skeleton.index("pelvis")], joints[:, 0], atol=1e-5)


def test_non_rigid_clip_reports_its_error(tmp_path):
    rng = np.random.default_rng(0)
    joints = rigid_clip(seed=2) + rng.normal(scale=0.01, size=(40, 22, 3))  # 1 cm jitter
    result = export_bvh(tmp_path / "a.bvh", joints)
    measured = _distance(read_bvh_joints(result.path), joints)
    assert result.max_error_m > 1e-3
    assert result.max_error_m == pytest.approx(measured, abs=1e-5)


def test_kit_clip_in_millimetres(tmp_path):
    kit = get_skeleton("kit")
    joints = rigid_clip(kit, frames=20)
    result = export_bvh(tmp_path / "kit.bvh", joints, "kit", BvhExportConfig(fps=12.5))
    assert result.frame_time == pytest.approx(0.08)
    assert _distance(read_bvh_joints(result.path, "kit"), joints) < 1.0  # mm


def test_bad_input_is_rejected(tmp_path):
    joints = rigid_clip(frames=5)
    with pytest.raises(MotionShapeError, match=r"\(T, 22, 3\)"):
        export_bvh(tmp_path / "a.bvh", joints[:, :21])
    broken = joints.copy()
    broken[2, 4, 1] = np.nan
    with pytest.raises(MotionValueError, match="NaN"):
        export_bvh(tmp_path / "a.bvh", broken)
    with pytest.raises(ExportError, match=".bvh"):
        export_bvh(tmp_path / "a.txt", joints)
    with pytest.raises(ExportError, match="units"):
        BvhExportConfig(units="inch")
    with pytest.raises(ExportError, match="rotation order"):
        BvhExportConfig(rotation_order="XXY")
    collapsed = joints.copy()
    collapsed[:, 4] = collapsed[:, 1]  # left knee on the left hip: a zero-length thigh
    with pytest.raises(ExportError, match="zero length"):
        export_bvh(tmp_path / "a.bvh", collapsed)


def test_export_motion_writes_all_files(shared_data, tmp_path):
    base = shared_data / "humanml3d_mini"
    features = np.load(base / "new_joint_vecs" / "000000.npy", allow_pickle=False)
    exported = export_motion(tmp_path / "out", "kick", features=features, caption="a man kicks")
    assert sorted(exported.files) == ["bvh", "features", "joints"]
    saved = np.load(exported.files["features"], allow_pickle=False)
    assert saved.dtype == np.float32 and np.array_equal(saved, features)
    joints = np.load(exported.files["joints"], allow_pickle=False)
    assert np.allclose(joints, features_to_joints(features), atol=1e-6)
    assert _distance(read_bvh_joints(exported.files["bvh"]), joints) < 1e-3
    info = json.loads(exported.sidecar.read_text())
    assert info["caption"] == "a man kicks" and info["num_frames"] == len(joints) and info["bvh"]["units"] == "m"


def test_export_motion_from_joints_and_its_errors(tmp_path):
    joints = rigid_clip(frames=8)
    exported = export_motion(tmp_path, "walk_01", joints=joints, formats=("joints",))
    assert list(exported.files) == ["joints"] and not (tmp_path / "walk_01.bvh").exists()
    assert np.allclose(np.load(exported.files["joints"]), joints, atol=1e-6)
    with pytest.raises(ExportError, match="needs features"):
        export_motion(tmp_path, "x", joints=joints)  # the default formats include features
    with pytest.raises(ExportError, match="no folders"):
        export_motion(tmp_path, "../x", joints=joints, formats=("bvh",))
    with pytest.raises(ExportError, match="unknown export formats"):
        export_motion(tmp_path, "x", joints=joints, formats=("fbx",))
    with pytest.raises(ExportError, match=r"\(T, 263\)"):
        export_motion(tmp_path, "x", features=np.zeros((5, 251)))
    with pytest.raises(ExportError, match=".joints.npy"):
        save_joints(tmp_path / "x.npy", joints)
