"""KIT-ML JSON annotations + joint arrays, and AMASS-style joint array folders."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mgpt.data.records import MotionRecord, Rejected
from mgpt.data.sources import open_source
from mgpt.data.sources.common import resample_linear
from mgpt.motion.skeleton import get_skeleton


def _walking_clip(skeleton: str, frames: int, fps: float, speed: float = 1.0) -> np.ndarray:
    """(T, J, 3) rest pose of the skeleton walking the way it faces at `speed` body heights per
    second, with a small sideways sway (Y up, skeleton units)."""
    skel = get_skeleton(skeleton)
    rest = np.zeros((skel.num_joints, 3))
    for j, p in enumerate(skel.parents):
        if p >= 0:
            rest[j] = rest[p] + skel.target_offsets[j]
    rest[:, 1] -= rest[:, 1].min()
    height = rest[:, 1].max()
    t = np.arange(frames) / fps
    right_hip, left_hip = skel.face_joints[:2]
    forward = np.cross([0.0, 1.0, 0.0], rest[right_hip] - rest[left_hip])
    forward /= np.linalg.norm(forward)
    side = np.cross([0.0, 1.0, 0.0], forward)
    clip = np.repeat(rest[None], frames, axis=0)
    clip += (speed * height * t)[:, None, None] * forward
    clip += (0.02 * height * np.sin(2 * np.pi * t))[:, None, None] * side
    return clip


# ---------------------------------------------------------------- KIT-ML JSON


@pytest.fixture()
def kit_setup(shared_data, tmp_path):
    """Joint arrays for three real annotation ids (one stored under its AMASS path)."""
    annotations = json.loads((shared_data / "kitml" / "annotations.json").read_text())
    ids = ["00001", "00002", "00003"]
    joints_dir = tmp_path / "joints"
    for motion_id in ids[:2]:
        frames = round(annotations[motion_id]["duration"] * 12.5)
        (joints_dir).mkdir(exist_ok=True)
        np.save(joints_dir / f"{motion_id}.npy", _walking_clip("kit", frames, 12.5).astype(np.float32))
    amass = joints_dir / f"{annotations['00003']['path']}.npy"
    amass.parent.mkdir(parents=True)
    np.save(amass, _walking_clip("kit", 60, 12.5).astype(np.float32))
    (tmp_path / "splits").mkdir()
    (tmp_path / "splits" / "mini.txt").write_text("00001\n00002\n00003\n00004\n99999\n")
    return annotations, joints_dir, tmp_path / "splits"


def test_kitml_json_reads_real_annotations(shared_data, kit_setup):
    annotations, joints_dir, splits = kit_setup
    items = list(
        open_source(
            "kitml_json",
            path=str(shared_data / "kitml" / "annotations.json"),
            joints_dir=str(joints_dir),
            split="mini",
            splits_dir=str(splits),
        )
    )
    assert [r.id for r in items] == ["00001", "00002", "00003", "00004", "99999"]
    records = {r.id: r for r in items if isinstance(r, MotionRecord)}
    assert set(records) == {"00001", "00002", "00003"}
    rejected = [(r.id, r.reason) for r in items if isinstance(r, Rejected)]
    assert rejected == [("00004", "missing_motion"), ("99999", "missing_motion")]
    for motion_id, rec in records.items():
        assert (rec.skeleton, rec.fps, rec.split, rec.features.shape[1]) == ("kit", 12.5, "mini", 251)
        assert [c.text for c in rec.captions] == [a["text"] for a in annotations[motion_id]["annotations"]]
        assert all(c.whole for c in rec.captions)  # start 0, end == duration
    assert records["00001"].features.shape[0] == round(3.78 * 12.5) - 1
    assert records["00003"].meta["amass_path"] == annotations["00003"]["path"]
    assert records["00001"].features[:, 2].mean() > 0  # moving forward


def test_kitml_json_subclips_and_empty(tmp_path):
    joints_dir = tmp_path / "j"
    joints_dir.mkdir()
    for name in ("a", "b"):
        np.save(joints_dir / f"{name}.npy", _walking_clip("humanml3d", 100, 20.0))
    ann = {
        "a": {
            "path": "x/a",
            "duration": 5.0,
            "annotations": [
                {"seg_id": "a_0", "text": "walks ahead", "start": 0.0, "end": 5.0},
                {"seg_id": "a_1", "text": "keeps walking", "start": 2.0, "end": 4.0},
            ],
        },
        "b": {"path": "x/b", "duration": 5.0, "annotations": []},
    }
    (tmp_path / "ann.json").write_text(json.dumps(ann))
    items = list(
        open_source("kitml_json", path=str(tmp_path / "ann.json"), joints_dir=str(joints_dir), skeleton="humanml3d")
    )
    outcome = [(r.id, getattr(r, "reason", "ok")) for r in items]
    assert outcome == [("a", "ok"), ("a#40_80", "ok"), ("b", "empty_caption")]
    whole, sub = items[:2]
    assert [c.text for c in whole.captions] == ["walks ahead"] and whole.fps == 20 and whole.features.shape == (99, 263)
    assert [c.text for c in sub.captions] == ["keeps walking"] and sub.meta["clip_seconds"] == (2.0, 4.0)
    np.testing.assert_array_equal(sub.features, whole.features[40:80])


# ---------------------------------------------------------------- joint arrays


def test_resample_linear_is_interpolation():
    t = np.arange(301, dtype=np.float64) / 60.0
    out = resample_linear(t, 60.0, 20.0)
    assert out.shape == (101,)
    np.testing.assert_allclose(out, np.arange(101) / 20.0, atol=1e-12)
    up = resample_linear(np.arange(4, dtype=float), 10.0, 20.0)  # upsampling interpolates between frames
    np.testing.assert_allclose(up, [0, 0.5, 1, 1.5, 2, 2.5, 3])


def test_joint_arrays_resample_and_fps_sources(tmp_path):
    clip60 = _walking_clip("humanml3d", 301, 60.0)
    np.savez(tmp_path / "with_rate.npz", joints=clip60, mocap_framerate=np.array(60.0))
    np.save(tmp_path / "plain.npy", clip60)
    (tmp_path / "with_rate.txt").write_text("a person walks forward#a/DET person/NOUN walk/VERB forward/ADV#0.0#0.0\n")
    found = {r.id: r for r in open_source("joints", path=str(tmp_path))}
    assert isinstance(found["plain"], Rejected) and found["plain"].reason == "unreadable"  # no fps anywhere
    rec = found["with_rate"]
    assert rec.features.shape == (101 - 1, 263) and rec.meta["source_fps"] == 60.0
    assert [c.text for c in rec.captions] == ["a person walks forward"]
    assert rec.features[:, 2].mean() > 0
    stated = {r.id: r for r in open_source("joints", path=str(tmp_path), fps=60.0, keep_joints=True)}
    assert stated["plain"].features.shape == (100, 263) and stated["plain"].joints.shape == (100, 22, 3)
    np.testing.assert_allclose(stated["plain"].features, rec.features, atol=1e-5)


def test_joint_arrays_units_and_up_axis(tmp_path):
    clip = _walking_clip("humanml3d", 60, 20.0)
    z_up = np.stack([-clip[..., 0], clip[..., 2], clip[..., 1]], axis=-1)  # to_y_up("z") undoes this
    (tmp_path / "m").mkdir(), (tmp_path / "cm").mkdir()
    np.save(tmp_path / "m" / "clip.npy", clip)
    np.save(tmp_path / "cm" / "clip.npy", z_up * 100.0)
    ref = next(iter(open_source("joints", path=str(tmp_path / "m"), fps=20.0, keep_joints=True)))
    got = next(
        iter(open_source("joints", path=str(tmp_path / "cm"), fps=20.0, up_axis="z", units="auto", keep_joints=True))
    )
    np.testing.assert_allclose(got.features, ref.features, atol=1e-4)
    wrong_axis = next(iter(open_source("joints", path=str(tmp_path / "cm"), fps=20.0, units="cm", keep_joints=True)))
    assert np.abs(wrong_axis.joints - ref.joints).max() > 0.1


def test_joint_arrays_caption_mappings_and_rejections(tmp_path):
    clip = _walking_clip("humanml3d", 60, 20.0)
    sub = tmp_path / "sub"
    sub.mkdir()
    np.save(sub / "a.npy", clip)
    np.save(tmp_path / "b.npy", clip)
    np.save(tmp_path / "nan.npy", np.where(np.arange(3) == 1, np.nan, clip))
    np.save(tmp_path / "flat.npy", clip[:, :21])
    np.savez(tmp_path / "shape_only.npz", betas=np.zeros(16))
    np.save(tmp_path / "short.npy", clip[:1])
    (tmp_path / "broken.npy").write_bytes(b"\x93NUMPY garbage")
    (tmp_path / "caps.csv").write_text(
        "id,text,start,end\nsub/a,a person walks,,\nsub/a,then keeps going,1.0,2.0\n"
        "nan,a person walks,,\nshort,a person walks,,\n"
    )
    items = {
        r.id: r
        for r in open_source(
            "joints", path=str(tmp_path), fps=20.0, captions=str(tmp_path / "caps.csv"), require_captions=True
        )
    }
    reasons = {k: getattr(v, "reason", "ok") for k, v in items.items()}
    assert reasons == {
        "sub/a": "ok",
        "sub/a#20_40": "ok",
        "b": "missing_text",
        "nan": "non_finite",
        "flat": "bad_shape",
        "shape_only": "no_pose_data",
        "short": "too_short",
        "broken": "unreadable",
    }
    assert [c.text for c in items["sub/a"].captions] == ["a person walks"]
    (tmp_path / "caps.json").write_text(json.dumps({"b": ["a person strides#a/DET person/NOUN#0#0"], "sub/a": "walks"}))
    json_caps = str(tmp_path / "caps.json")
    by_json = {r.id: r for r in open_source("joints", path=str(tmp_path), fps=20.0, captions=json_caps)}
    assert [c.text for c in by_json["b"].captions] == ["a person strides"]
    assert [c.text for c in by_json["sub/a"].captions] == ["walks"]
    long = list(open_source("joints", path=str(sub), fps=20.0, max_frames=30))
    assert [(r.id, r.reason) for r in long] == [("a", "too_long")]
