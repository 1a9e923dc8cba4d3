"""Real-mocap import: windowed takes, several sources in one shard set, splits by id."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from data_pipelines.build_motion_shards import main as build_main
from mgpt.data.records import Caption, MotionRecord
from mgpt.data.schema import decode_json, decode_npy
from mgpt.data.sources.windows import WindowRule, cut_windows, window_spans
from mgpt.data.splits import SplitRule, SplitRuleError
from mgpt.data.tario import iter_shard
from mgpt.motion.bvh import skeleton_from_offsets, write_bvh
from mgpt.motion.skeleton import get_skeleton

BVH_FPS = 30


def _identity_rig(path: Path) -> Path:
    """A joint map for a BVH written with the 22 SMPL joint names (metres, Y up)."""
    names = get_skeleton("humanml3d").joint_names
    path.write_text(json.dumps({"name": "smpl22", "units": "m", "up_axis": "y", "joints": {n: n for n in names}}))
    return path


def write_walk_bvh(path: Path, frames: int, seed: int = 0) -> None:
    """A take of `frames` frames at 30 fps: the pelvis walks forward, the limbs swing."""
    skel = get_skeleton("humanml3d")
    sk = skeleton_from_offsets(list(skel.joint_names), list(skel.parents), skel.target_offsets)
    t = np.arange(frames) / BVH_FPS
    rng = np.random.default_rng(seed)
    swing = 0.4 * np.sin(2 * np.pi * (1.0 + 0.1 * rng.random()) * t)
    angles = np.zeros((frames, sk.num_joints, 3))
    for j, name in enumerate(sk.names):
        if "hip" in name or "shoulder" in name:
            angles[:, j, 0] = swing if "left" in name else -swing
    half = angles / 2  # rotations about x: quaternion (cos, sin, 0, 0)
    quats = np.zeros((frames, sk.num_joints, 4))
    quats[..., 0], quats[..., 1] = np.cos(half[..., 0]), np.sin(half[..., 0])
    root = np.stack([np.zeros(frames), np.full(frames, 0.95), 1.2 * t], axis=1)
    write_bvh(path, sk, quats, root, 1.0 / BVH_FPS)


def read_samples(out: Path) -> dict[str, dict]:
    """Every written sample by id: meta, captions, frame count."""
    manifest = json.loads((out / "manifest.json").read_text())
    samples = {}
    for split in manifest["splits"].values():
        for shard in split["shards"]:
            for sample in iter_shard(str(out / shard["path"])):
                meta = decode_json(sample["meta.json"])
                samples[meta["id"]] = {"meta": meta, "captions": decode_json(sample["captions.json"]),
                                       "frames": decode_npy(sample["features.npy"]).shape[0]}
    return samples


# --------------------------------------------------------------------------- windowing


def test_window_spans_rule():
    assert window_spans(150, 192, 192, 40) == ([(0, 150)], 0)  # fits: kept whole
    assert window_spans(466, 192, 192, 40) == ([(0, 192), (192, 384), (384, 466)], 0)  # 82-frame remainder kept
    assert window_spans(410, 192, 192, 40) == ([(0, 192), (192, 384)], 26)  # 26 < 40: dropped, counted
    assert window_spans(300, 192, 96, 40) == ([(0, 192), (96, 288), (192, 300)], 0)  # overlapping windows


def test_cut_windows_retimes_captions():
    feats = np.zeros((400, 263), np.float32)
    rec = MotionRecord(id="take", source="x", fps=20.0, features=feats,
                       captions=[Caption("a person walks."), Caption("a person waves.", start=9.0, end=11.0)])
    windows = cut_windows(rec, WindowRule(window_seconds=10.0))
    assert [w.id for w in windows] == ["take@0", "take@200"]
    assert [w.meta["parent"] for w in windows] == ["take", "take"]
    assert windows[0].captions[1].start == 9.0 and windows[0].captions[1].end == 10.0
    assert windows[1].captions[1].start == 0.0 and windows[1].captions[1].end == 1.0
    assert all(w.captions[0].whole and w.captions[0].text == "a person walks." for w in windows)


def _bvh_folder(tmp_path: Path, lengths: dict[str, int]) -> tuple[Path, Path]:
    folder = tmp_path / "takes"
    folder.mkdir()
    for i, (stem, frames) in enumerate(lengths.items()):
        write_walk_bvh(folder / f"{stem}.bvh", frames, seed=i)
        (folder / f"{stem}.txt").write_text(f"a person walks forward {stem}.#a/DET person/NOUN#0.0#0.0\n")
    return folder, _identity_rig(tmp_path / "smpl22.json")


def test_long_bvh_take_is_windowed_by_default(tmp_path, capsys):
    # 700 frames at 30 fps -> 467 joint frames at 20 fps -> 466 feature frames; 9.6 s windows = 192.
    folder, rig = _bvh_folder(tmp_path, {"long": 700, "short": 150})
    out = tmp_path / "shards"
    assert build_main(["--source", f"bvh:{folder}", "--option", f"rig={rig}", "--out", str(out)]) == 0
    samples = read_samples(out)
    assert sorted(samples) == ["long@0", "long@192", "long@384", "short"]
    assert [samples[f"long@{s}"]["frames"] for s in (0, 192, 384)] == [192, 192, 82]
    for start in (0, 192, 384):
        meta = samples[f"long@{start}"]["meta"]
        assert meta["parent"] == "long" and meta["clip_frames"][0] == start
        assert [c["text"] for c in samples[f"long@{start}"]["captions"]] == ["a person walks forward long."]
    assert samples["short"]["meta"]["parent"] is None and samples["short"]["frames"] == 99
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["windows"] == {"parents": 1, "samples": 3, "remainder_frames_dropped": 0}
    assert manifest["counts"]["total"]["read"] == 4 and manifest["counts"]["total"]["written"] == 4
    assert "1 long takes cut into 3 windows" in capsys.readouterr().out


def test_short_remainder_is_dropped_and_counted_and_windowing_can_be_turned_off(tmp_path):
    folder, rig = _bvh_folder(tmp_path, {"long": 700})
    out = tmp_path / "shards"
    assert build_main(["--source", f"bvh:{folder}", "--option", f"rig={rig}", "--out", str(out),
                       "--min-frames", "100"]) == 0
    assert sorted(read_samples(out)) == ["long@0", "long@192"]
    assert json.loads((out / "manifest.json").read_text())["windows"]["remainder_frames_dropped"] == 82
    off = tmp_path / "off"
    assert build_main(["--source", f"bvh:{folder}", "--option", f"rig={rig}", "--out", str(off),
                       "--no-window", "--max-bad-fraction", "1"]) == 2  # the one take is too_long: nothing to write
    lines = [json.loads(x) for x in (off / "quarantine.jsonl").read_text().splitlines()]
    assert [(x["id"], x["reason"]) for x in lines] == [("long", "too_long")]


def test_window_options_are_checked(tmp_path, capsys):
    folder, rig = _bvh_folder(tmp_path, {"long": 100})
    base = ["--source", f"bvh:{folder}", "--option", f"rig={rig}", "--out", str(tmp_path / "s")]
    assert build_main([*base, "--window-seconds", "4", "--stride-seconds", "6"]) == 2
    assert "skip frames" in capsys.readouterr().err
    assert build_main(["--source", f"humanml3d:{tmp_path}", "--out", str(tmp_path / "h"), "--window-seconds", "4"]) == 2
    assert "keep their own cuts" in capsys.readouterr().err
