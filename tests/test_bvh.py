"""BVH parsing, forward kinematics, writing, and the Bandai Namco reader (retarget + captions)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mgpt.data.records import MotionRecord, Rejected
from mgpt.data.sources import open_source
from mgpt.data.sources.bandai_captions import label_captions
from mgpt.data.sources.bvh import retarget_clip
from mgpt.data.sources.retarget import JointMap, point_along, to_metres_y_up
from mgpt.motion.bvh import BvhError, forward_kinematics, parse_bvh, read_bvh, skeleton_from_offsets, write_bvh
from mgpt.motion.skeleton import get_skeleton

WALK = "dataset-1_walk_tired_001"


@pytest.fixture(scope="module")
def bandai1(shared_data):
    return shared_data / "bvh" / "bandai_dataset1"


def _rot(axis: str, deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return {
        "X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def _two_joint_bvh(order: str, angles: tuple[float, float, float]) -> str:
    chans = " ".join(f"{a}rotation" for a in order)
    return f"""HIERARCHY
ROOT hips
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition {chans}
  JOINT arm
  {{
    OFFSET 0 0 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {{
      OFFSET 1 2 3
    }}
  }}
}}
MOTION
Frames: 2
Frame Time: 0.05
1 2 3 {angles[0]} {angles[1]} {angles[2]} 0 0 0
0 0 0 0 0 0 0 0 0
"""


def test_fk_respects_channel_order():
    angles = (30.0, -50.0, 70.0)
    for order in ("ZXY", "XYZ", "YZX"):
        pos = parse_bvh(_two_joint_bvh(order, angles)).joint_positions()
        expected_rot = _rot(order[0], angles[0]) @ _rot(order[1], angles[1]) @ _rot(order[2], angles[2])
        np.testing.assert_allclose(pos[0, 2], np.array([1, 2, 3]) + expected_rot @ np.array([1, 2, 3]), atol=1e-9)
        np.testing.assert_allclose(pos[1, 2], [1, 2, 3], atol=1e-12)  # zero angles: offset only
    a = parse_bvh(_two_joint_bvh("ZXY", angles)).joint_positions()
    b = parse_bvh(_two_joint_bvh("XYZ", angles)).joint_positions()
    assert np.abs(a - b).max() > 0.1


_GOOD = _two_joint_bvh("ZXY", (1, 2, 3))


@pytest.mark.parametrize(
    "text, message",
    [
        (_GOOD.rsplit("\n", 2)[0], "truncated"),
        (_GOOD.replace("  }\n}", "  }\n"), "unclosed"),
        (_GOOD.replace("Yrotation Zrotation\n", "Yrotation Wrotation\n"), "unknown channels"),
        (_GOOD.replace("MOTION", "MOTON"), "no MOTION"),
        (_GOOD.replace("Frame Time: 0.05", "Frame Time: 0"), "positive"),
        (_GOOD.replace("OFFSET 1 2 3", "OFFSET 1 two 3"), "bad OFFSET"),
    ],
)
def test_broken_bvh_raises_clear_error(text, message):
    with pytest.raises(BvhError, match=message):
        parse_bvh(text)


def test_bandai_parse_and_fk(bandai1):
    clip = read_bvh(bandai1 / "data" / f"{WALK}.bvh")
    sk = clip.skeleton
    assert clip.num_frames == 247 and abs(clip.fps - 30) < 1e-3
    assert sk.channels[sk.index("Hips")][3:] == ("Zrotation", "Xrotation", "Yrotation")
    assert sum(sk.end_site) == 5 and sk.num_joints - sum(sk.end_site) == 22  # joint_Root + 21
    pos = clip.joint_positions()
    par = np.array(sk.parents)
    # Bones below the hips are rigid; joint_Root -> Hips is the free root translation.
    child = np.arange(2, sk.num_joints)
    lengths = np.linalg.norm(pos[:, child] - pos[:, par[child]], axis=-1)
    assert lengths.std(axis=0).max() < 1e-6
    hips, head = sk.index("Hips"), sk.index("Head")
    assert 80 < pos[0, hips, 1] < 110  # Y up, centimetres
    assert (pos[:, head, 1] > pos[:, hips, 1] + 40).all()


def test_other_rigs_parse_and_fk(shared_data):
    for path in sorted((shared_data / "bvh" / "misc").glob("*.bvh")):
        clip = read_bvh(path)
        pos = clip.joint_positions()
        assert pos.shape == (clip.num_frames, clip.skeleton.num_joints, 3)
        assert np.isfinite(pos).all()
        par = np.array(clip.skeleton.parents)
        lengths = np.linalg.norm(pos[:, 1:] - pos[:, par[1:]], axis=-1)
        assert lengths.std(axis=0).max() < 1e-6, path.name
        assert 140 < pos[0, :, 1].max() - pos[0, :, 1].min() < 220, path.name  # a standing person in cm


def test_write_round_trip_real_clip(bandai1, tmp_path):
    clip = read_bvh(bandai1 / "data" / f"{WALK}.bvh")
    rotations, translations = clip.local_transforms()
    out = tmp_path / "copy.bvh"
    write_bvh(out, clip.skeleton, rotations, translations[:, 0], clip.frame_time, translations=translations)
    back = read_bvh(out)
    assert back.skeleton.names == clip.skeleton.names and back.num_frames == clip.num_frames
    assert np.abs(back.joint_positions() - clip.joint_positions()).max() < 0.1  # cm: < 1 mm


def test_write_round_trip_22_joint_skeleton(tmp_path):
    skel = get_skeleton("humanml3d")
    sk = skeleton_from_offsets(list(skel.joint_names), list(skel.parents), skel.target_offsets)
    rng = np.random.default_rng(0)
    T = 5
    rotvec = rng.normal(scale=0.8, size=(T, sk.num_joints, 3))
    quats_xyzw = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat().reshape(T, sk.num_joints, 4)
    quats = quats_xyzw[..., [3, 0, 1, 2]]
    root = rng.normal(size=(T, 3))
    write_bvh(tmp_path / "smpl.bvh", sk, quats, root, 0.05)
    back = read_bvh(tmp_path / "smpl.bvh")
    # The file lists joints depth-first, so compare them by name.
    assert sorted(back.skeleton.names) == sorted(sk.names) and abs(back.fps - 20) < 1e-6
    order = [back.skeleton.index(n) for n in sk.names]
    translations = np.broadcast_to(sk.offsets, (T, sk.num_joints, 3)).copy()
    translations[:, 0] = root
    matrices = Rotation.from_quat(quats_xyzw.reshape(-1, 4)).as_matrix().reshape(T, -1, 3, 3)
    expected = forward_kinematics(sk.parents, matrices, translations)
    assert np.abs(back.joint_positions()[:, order] - expected).max() < 1e-3  # metres: < 1 mm
    # Rotations of the 22 joints alone (no end-site rows) give the same file.
    write_bvh(tmp_path / "smpl22.bvh", sk, quats[:, :22], root, 0.05)
    assert (tmp_path / "smpl22.bvh").read_text() == (tmp_path / "smpl.bvh").read_text()


def test_point_along_chain():
    chain = np.array([[[0, 0, 0], [0, 1, 0], [0, 1, 3]]], dtype=float)  # lengths 1 + 3
    np.testing.assert_allclose(point_along(chain, 0.0)[0], [0, 0, 0])
    np.testing.assert_allclose(point_along(chain, 0.125)[0], [0, 0.5, 0])
    np.testing.assert_allclose(point_along(chain, 0.5)[0], [0, 1, 1])
    np.testing.assert_allclose(point_along(chain, 1.0)[0], [0, 1, 3])


def test_bandai_map_covers_rig(bandai1):
    names = read_bvh(bandai1 / "data" / f"{WALK}.bvh").skeleton.names
    joint_map = JointMap.load("bandai_namco")
    assert joint_map.missing_in(names) == []
    assert set(joint_map.joints) == set(get_skeleton("humanml3d").joint_names)


def _read(path, **options) -> MotionRecord:
    (record,) = list(open_source("bvh", path=str(path), keep_joints=True, **options))
    assert isinstance(record, MotionRecord), record
    return record


def test_bandai_walks_forward_y_up_on_floor(bandai1):
    data = bandai1 / "data"
    walk = _read(data / f"{WALK}.bvh")
    back = _read(data / "dataset-1_walk-back_normal_001.bvh")
    for rec in (walk, back):
        assert rec.meta["units"] == "cm" and rec.fps == 20 and rec.features.shape[1] == 263
        joints = rec.joints
        assert (joints[:, 15, 1] > joints[:, 0, 1] + 0.4).all()  # head well above pelvis: Y up
        assert 0.75 < np.median(joints[:, 0, 1]) < 1.1  # pelvis height in metres (cm -> m)
        feet_low = joints[:, [7, 8, 10, 11], 1].min(axis=1)
        assert np.median(feet_low) < 0.03 and feet_low.min() > -0.02  # on the floor
    # 247 frames at 30 fps -> 165 frames at 20 fps -> 164 feature frames
    assert walk.meta["bvh_frames"] == 247 and walk.features.shape[0] == 164
    assert walk.features[:, 2].mean() > 0.02  # forward (+Z in the facing frame)
    assert back.features[:, 2].mean() < -0.02  # walking backwards: the opposite sign


def test_bandai_units_and_up_axis(bandai1):
    clip = read_bvh(bandai1 / "data" / f"{WALK}.bvh")
    joint_map = JointMap.load("bandai_namco")
    metres, units, up = retarget_clip(clip, joint_map, units="auto", up_axis="auto")
    assert (units, up) == ("cm", "y")
    raw, _, _ = retarget_clip(clip, joint_map, units="m")
    np.testing.assert_allclose(metres, raw * 0.01)
    assert 0.75 < metres[0, 0, 1] - metres[0, :, 1].min() < 1.1  # hip height in metres
    # The same motion stored Z-up is detected and turned back to Y-up.
    z_up = np.stack([-metres[..., 0], metres[..., 2], metres[..., 1]], axis=-1)
    back, _units2, up2 = to_metres_y_up(z_up, "m", "auto")
    assert up2 == "z"
    np.testing.assert_allclose(back, metres, atol=1e-12)


def test_bandai_captions_from_labels(bandai1, shared_data):
    rec = _read(bandai1 / "data" / f"{WALK}.bvh")
    assert (rec.meta["content"], rec.meta["style"]) == ("walk", "tired")
    texts = [c.text for c in rec.captions]
    assert len(texts) == 3 and len(set(texts)) == 3
    assert all("walk" in t and "tired" in t for t in texts)
    assert texts == [c.text for c in _read(bandai1 / "data" / f"{WALK}.bvh").captions]  # deterministic
    normal = [c.text for c in label_captions("dataset-1_bow", "dataset-1_normal")]
    assert all("bow" in t for t in normal) and not any("normal" in t for t in normal)
    # dataset-2: same layout (cfg/ beside data/), its own labels
    part2 = shared_data / "bvh" / "bandai_dataset2_part" / "data"
    rec2 = _read(part2 / "dataset-2_walk_exhausted_001.bvh")
    assert (rec2.meta["content"], rec2.meta["style"]) == ("walk", "exhausted")
    assert rec2.features[:, 2].mean() > 0.02


def test_bvh_reader_rejections(shared_data, tmp_path):
    misc_folder = str(shared_data / "bvh" / "misc")
    misc = list(open_source("bvh", path=misc_folder, rig="bandai_namco", require_captions=False))
    assert len(misc) == 2 and all(isinstance(r, Rejected) and r.reason == "bad_shape" for r in misc)
    unlabelled = list(open_source("bvh", path=misc_folder))
    assert {r.reason for r in unlabelled} == {"missing_text"}
    (tmp_path / "broken.bvh").write_text("HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n")
    (tmp_path / "broken.txt").write_text("a person stands.\n")
    (broken,) = list(open_source("bvh", path=str(tmp_path)))
    assert isinstance(broken, Rejected) and broken.reason == "unreadable" and "MOTION" in broken.detail


def test_bandai_item_rejections(bandai1, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    source = (bandai1 / "data" / f"{WALK}.bvh").read_text()
    head, motion = source.split("MOTION\n")
    lines = motion.splitlines()
    lines[3] = "nan " + lines[3].split(" ", 1)[1]  # second frame's first channel (root X)
    (data / "nan.bvh").write_text(head + "MOTION\n" + "\n".join(lines) + "\n")
    (data / "nan.json").write_text('{"content": 0, "style": 10}')
    (data / "badlabel.bvh").write_text(source)
    (data / "badlabel.json").write_text('{"content": 99, "style": 0}')
    (data / "long.bvh").write_text(source)
    (data / "long.json").write_text('{"content": 0, "style": 0}')
    items = list(open_source("bvh", path=str(data), cfg_dir=str(bandai1 / "cfg"), max_frames=150))
    assert {r.id: r.reason for r in items} == {"badlabel": "empty_caption", "long": "too_long", "nan": "non_finite"}


MIXAMO_NAMES = {  # the 22 SMPL joints under Mixamo's names
    "pelvis": "Hips", "left_hip": "LeftUpLeg", "right_hip": "RightUpLeg", "spine1": "Spine",
    "left_knee": "LeftLeg", "right_knee": "RightLeg", "spine2": "Spine1", "left_ankle": "LeftFoot",
    "right_ankle": "RightFoot", "spine3": "Spine2", "left_foot": "LeftToeBase", "right_foot": "RightToeBase",
    "neck": "Neck", "left_collar": "LeftShoulder", "right_collar": "RightShoulder", "head": "Head",
    "left_shoulder": "LeftArm", "right_shoulder": "RightArm", "left_elbow": "LeftForeArm",
    "right_elbow": "RightForeArm", "left_wrist": "LeftHand", "right_wrist": "RightHand",
}  # fmt: skip


def _still_take(path, names: list[str], frames: int = 40) -> None:
    """A take of the SMPL skeleton under `names`: rest pose, the pelvis moving forward, 30 fps."""
    skel = get_skeleton("humanml3d")
    sk = skeleton_from_offsets(names, list(skel.parents), skel.target_offsets)
    quats = np.zeros((frames, len(names), 4))
    quats[..., 0] = 1.0
    root = np.stack([np.zeros(frames), np.full(frames, 0.95), np.linspace(0.0, 1.0, frames)], axis=1)
    write_bvh(path, sk, quats, root, 1.0 / 30)


def test_the_default_rig_is_the_shipped_map_that_fits_each_file(tmp_path):
    smpl = list(get_skeleton("humanml3d").joint_names)
    _still_take(tmp_path / "mixamo_take.bvh", [f"mixamorig:{MIXAMO_NAMES[n]}" for n in smpl])
    _still_take(tmp_path / "smpl_take.bvh", smpl)
    items = {r.id: r for r in open_source("bvh", path=str(tmp_path), require_captions=False)}
    assert isinstance(items["mixamo_take"], MotionRecord) and items["mixamo_take"].meta["rig"] == "mixamo"
    rejected = items["smpl_take"]
    assert isinstance(rejected, Rejected) and rejected.reason == "bad_shape"
    assert "no shipped joint map fits this rig (bandai_namco lacks ['Chest', 'Foot_L'" in rejected.detail
    assert "mixamo lacks ['Head', 'Hips', 'LeftArm', 'LeftFoot'] and 18 more" in rejected.detail
    assert "--option rig=PATH" in rejected.detail
    # A map named explicitly is used as it is: Bandai's names what this rig lacks.
    (named,) = list(
        open_source("bvh", path=str(tmp_path / "mixamo_take.bvh"), rig="bandai_namco", require_captions=False)
    )
    assert isinstance(named, Rejected) and named.detail.startswith("rig lacks joints of map 'bandai_namco'")


def test_mixamo_map_on_namespaced_rig(shared_data):
    misc = shared_data / "bvh" / "misc"
    (rec,) = list(
        open_source("bvh", path=str(misc / "test_freebvh.bvh"), rig="mixamo", require_captions=False, keep_joints=True)
    )
    assert isinstance(rec, MotionRecord) and rec.meta["units"] == "cm" and rec.captions == []
    assert (rec.joints[:, 15, 1] > rec.joints[:, 0, 1] + 0.4).all()
    (other,) = list(open_source("bvh", path=str(misc / "test_mocapbank.bvh"), rig="mixamo", require_captions=False))
    assert isinstance(other, Rejected) and other.reason == "bad_shape" and "LeftToeBase" in other.detail
    # The default picks the Mixamo map for the first file; the second fits no shipped map.
    (auto,) = list(open_source("bvh", path=str(misc / "test_freebvh.bvh"), require_captions=False))
    assert auto.meta["rig"] == "mixamo" and np.allclose(auto.features, rec.features)
    (none,) = list(open_source("bvh", path=str(misc / "test_mocapbank.bvh"), require_captions=False))
    assert isinstance(none, Rejected) and "no shipped joint map fits" in none.detail
