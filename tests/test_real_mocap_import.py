"""Real-mocap import: windowed takes, several sources in one shard set, splits by id."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from shard_fakes import read_samples

from data_pipelines.build_motion_shards import main as build_main
from mgpt.data.records import Caption, MotionRecord
from mgpt.data.sources.windows import WindowRule, cut_windows, window_spans
from mgpt.data.splits import SplitRule, SplitRuleError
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


# --------------------------------------------------------------------------- windowing


def test_window_spans_rule():
    assert window_spans(150, 192, 192, 40) == ([(0, 150)], 0)  # fits: kept whole
    assert window_spans(466, 192, 192, 40) == ([(0, 192), (192, 384), (384, 466)], 0)  # 82-frame remainder kept
    assert window_spans(410, 192, 192, 40) == ([(0, 192), (192, 384)], 26)  # 26 < 40: dropped, counted
    assert window_spans(300, 192, 96, 40) == ([(0, 192), (96, 288), (192, 300)], 0)  # overlapping windows


def test_cut_windows_retimes_captions():
    feats = np.zeros((400, 263), np.float32)
    rec = MotionRecord(
        id="take",
        source="x",
        fps=20.0,
        features=feats,
        captions=[Caption("a person walks."), Caption("a person waves.", start=9.0, end=11.0)],
    )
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
    assert (
        build_main(["--source", f"bvh:{folder}", "--option", f"rig={rig}", "--out", str(out), "--min-frames", "100"])
        == 0
    )
    assert sorted(read_samples(out)) == ["long@0", "long@192"]
    assert json.loads((out / "manifest.json").read_text())["windows"]["remainder_frames_dropped"] == 82
    off = tmp_path / "off"
    assert (
        build_main(
            [
                "--source",
                f"bvh:{folder}",
                "--option",
                f"rig={rig}",
                "--out",
                str(off),
                "--no-window",
                "--max-bad-fraction",
                "1",
            ]
        )
        == 2
    )  # the one take is too_long: nothing to write
    lines = [json.loads(x) for x in (off / "quarantine.jsonl").read_text().splitlines()]
    assert [(x["id"], x["reason"]) for x in lines] == [("long", "too_long")]


def test_window_options_are_checked(tmp_path, capsys):
    folder, rig = _bvh_folder(tmp_path, {"long": 100})
    base = ["--source", f"bvh:{folder}", "--option", f"rig={rig}", "--out", str(tmp_path / "s")]
    assert build_main([*base, "--window-seconds", "4", "--stride-seconds", "6"]) == 2
    assert "skip frames" in capsys.readouterr().err
    assert build_main(["--source", f"humanml3d:{tmp_path}", "--out", str(tmp_path / "h"), "--window-seconds", "4"]) == 2
    assert "keep their own cuts" in capsys.readouterr().err


# --------------------------------------------------------------------------- several sources


def _labelled_set(root: Path, cfg: Path, contents: list[str], takes: dict[str, tuple[int, int]]) -> None:
    """A Bandai-like set: BVH takes with {content, style} label files, labels in `cfg`."""
    (root / "data").mkdir(parents=True)
    cfg.mkdir(parents=True, exist_ok=True)
    (cfg / "content_label.txt").write_text("\n".join(contents) + "\n")
    (cfg / "style_label.txt").write_text("set_normal\nset_happy\n")
    for i, (stem, (content, frames)) in enumerate(takes.items()):
        write_walk_bvh(root / "data" / f"{stem}.bvh", frames, seed=i)
        (root / "data" / f"{stem}.json").write_text(json.dumps({"content": content, "style": 1}))


def test_two_sources_with_their_own_label_folders_make_one_set(tmp_path):
    rig = _identity_rig(tmp_path / "smpl22.json")
    # The same label index means different actions in the two sets; set b keeps its labels elsewhere.
    _labelled_set(
        tmp_path / "a",
        tmp_path / "a" / "cfg",
        ["a_walk", "a_bow"],
        {"a_walk_happy_001": (0, 120), "a_bow_happy_001": (1, 90), "a_walk_happy_002": (0, 400)},
    )
    _labelled_set(tmp_path / "b", tmp_path / "labels_b", ["b_bow", "b_walk"], {"b_bow_happy_001": (0, 100)})
    out = tmp_path / "shards"
    assert (
        build_main(
            [
                "--option",
                f"rig={rig}",
                "--out",
                str(out),
                "--source",
                f"bvh:{tmp_path / 'a'}",
                "--source",
                f"bvh:{tmp_path / 'b'}",
                "--option",
                f"cfg_dir={tmp_path / 'labels_b'}",
                "--option",
                "name=set_b",
            ]
        )
        == 0
    )
    samples = read_samples(out)
    assert sorted(samples) == [
        "a/data/a_bow_happy_001",
        "a/data/a_walk_happy_001",
        "a/data/a_walk_happy_002@0",
        "a/data/a_walk_happy_002@192",
        "set_b/data/b_bow_happy_001",
    ]
    assert samples["set_b/data/b_bow_happy_001"]["captions"][0]["text"] == "a person bows happily."
    assert samples["a/data/a_walk_happy_001"]["captions"][0]["text"] == "a person walks happily."
    assert samples["a/data/a_walk_happy_002@192"]["meta"]["parent"] == "a/data/a_walk_happy_002"
    assert {s["meta"]["origin"] for s in samples.values()} == {"a", "set_b"}
    manifest = json.loads((out / "manifest.json").read_text())
    per_source = manifest["counts"]["sources"]
    assert {k: v["written"] for k, v in per_source.items()} == {"a": 4, "set_b": 1}
    assert sum(v["read"] for v in per_source.values()) == manifest["counts"]["total"]["read"] == 5
    assert [s["name"] for s in manifest["source"]["sources"]] == ["a", "set_b"]
    # One Mean/Std over the train split of both sources.
    assert manifest["stats"]["split"] == "train"
    assert manifest["stats"]["frames"] == sum(s["frames"] for s in samples.values())


def test_clashing_source_names_are_refused(tmp_path, capsys):
    rig = _identity_rig(tmp_path / "smpl22.json")
    folder, _ = _bvh_folder(tmp_path, {"x": 90})
    args = [
        "--option",
        f"rig={rig}",
        "--out",
        str(tmp_path / "s"),
        "--source",
        f"bvh:{folder}",
        "--source",
        f"bvh:{folder}",
    ]
    assert build_main(args) == 2
    assert "distinct name" in capsys.readouterr().err


# --------------------------------------------------------------------------- splits by id


BANDAI_GROUP = r"(.+)_\d+"  # dataset-1_bow_active_001 -> dataset-1_bow_active (content x style)


def _bandai_ids(contents: list[str], styles: list[str], takes: int) -> list[str]:
    return [f"data/dataset-1_{c}_{s}_{n:03d}" for c in contents for s in styles for n in range(1, takes + 1)]


def test_split_of_an_id_does_not_depend_on_other_files():
    rule = SplitRule(ratios=(0.8, 0.1, 0.1), group_pattern=BANDAI_GROUP)
    few = _bandai_ids(["walk", "bow"], ["happy", "sad"], 2)
    many = few + _bandai_ids(["run", "kick", "dance-long"], ["happy", "sad", "old", "tired"], 3)
    before = {i: rule.split_of(i) for i in few}
    after = {i: SplitRule(ratios=(0.8, 0.1, 0.1), group_pattern=BANDAI_GROUP).split_of(i) for i in many}
    assert all(after[i] == before[i] for i in few)
    assert set(after.values()) == {"train", "val", "test"}  # 60 groups spread over the three splits


def test_groups_never_straddle_splits():
    rule = SplitRule(ratios=(0.5, 0.25, 0.25), group_pattern=BANDAI_GROUP)
    ids = _bandai_ids([f"act{i}" for i in range(20)], ["happy", "sad", "old"], 4)
    ids += [f"{i}@{start}" for i in ids[:40] for start in (0, 192, 384)]  # windows of the takes
    by_group: dict[str, set[str]] = {}
    for i in ids:
        by_group.setdefault(rule.group_of(i), set()).add(rule.split_of(i))
    assert len(by_group) == 60 and all(len(s) == 1 for s in by_group.values())
    assert (
        rule.group_of("data/dataset-2_raise-up-left-hand_active_003@192") == "data/dataset-2_raise-up-left-hand_active"
    )
    # The default group is the take: its windows stay together.
    default = SplitRule(ratios=(0.5, 0.25, 0.25))
    assert len({default.split_of(f"take7@{s}") for s in range(0, 2000, 192)}) == 1


def test_split_rule_errors(tmp_path):
    with pytest.raises(SplitRuleError, match="sum to 1"):
        SplitRule(ratios=(0.8, 0.3, 0.1))
    with pytest.raises(SplitRuleError, match="bad split group pattern"):
        SplitRule(ratios=(1.0,), names=("train",), group_pattern="(")
    (tmp_path / "a.txt").write_text("x\n")
    (tmp_path / "b.txt").write_text("x\n")
    with pytest.raises(SplitRuleError, match="listed in split"):
        SplitRule(lists={"train": str(tmp_path / "a.txt"), "test": str(tmp_path / "b.txt")})


def test_built_splits_by_ratio_and_by_list(tmp_path):
    folder, rig = _bvh_folder(tmp_path, {f"take{i}": 100 + 300 * (i % 2) for i in range(12)})
    base = ["--source", f"bvh:{folder}", "--option", f"rig={rig}"]
    out = tmp_path / "ratio"
    assert build_main([*base, "--out", str(out), "--split-ratios", "0.5,0.25,0.25"]) == 0
    samples = read_samples(out)
    rule = SplitRule(ratios=(0.5, 0.25, 0.25))
    assert all(s["meta"]["split"] == rule.split_of(i) for i, s in samples.items())
    assert json.loads((out / "manifest.json").read_text())["source"]["split_rule"]["rule"] == "hash"
    # Adding takes changes no earlier take's split.
    for i in range(12, 20):
        write_walk_bvh(folder / f"take{i}.bvh", 100, seed=i)
        (folder / f"take{i}.txt").write_text("a person walks.\n")
    more = tmp_path / "more"
    assert build_main([*base, "--out", str(more), "--split-ratios", "0.5,0.25,0.25"]) == 0
    grown = read_samples(more)
    assert all(grown[i]["meta"]["split"] == s["meta"]["split"] for i, s in samples.items())
    (tmp_path / "test.txt").write_text("take1\ntake2\n")
    listed = tmp_path / "listed"
    assert build_main([*base, "--out", str(listed), "--split-file", f"test={tmp_path / 'test.txt'}"]) == 0
    splits = {i: s["meta"]["split"] for i, s in read_samples(listed).items()}
    assert {i for i, s in splits.items() if s == "test"} == {"take1@0", "take1@192", "take2"}


def test_a_ratio_split_left_empty_is_named(tmp_path, capsys):
    # One take is one group: it lands in one split, the other two ratio splits stay empty.
    folder, rig = _bvh_folder(tmp_path, {"take0": 100})
    out = tmp_path / "one"
    assert (
        build_main(
            [
                "--source",
                f"bvh:{folder}",
                "--option",
                f"rig={rig}",
                "--out",
                str(out),
                "--split-ratios",
                "0.5,0.25,0.25",
            ]
        )
        == 0
    )
    written = set(json.loads((out / "manifest.json").read_text())["splits"])
    err = capsys.readouterr().err
    assert len(written) == 1
    for split in {"train", "val", "test"} - written:
        assert f"warning: split {split!r} got no sample" in err
    assert f"split {written.pop()!r}" not in err


def test_a_mirror_copy_is_grouped_with_its_motion():
    ids = [f"{n:06d}" for n in range(300)]
    by_ratio = SplitRule(ratios=(0.8, 0.1, 0.1))
    assert {by_ratio.split_of(i) for i in ids} == {"train", "val", "test"}
    assert all(by_ratio.split_of(f"M{i}") == by_ratio.split_of(i) for i in ids)
    assert by_ratio.group_of("walks/M000007@192") == "walks/000007"
    assert by_ratio.group_of("Mdir/000007") == "Mdir/000007"  # only the file name's M marks a mirror


def test_a_listed_motion_takes_its_mirror_along(tmp_path):
    (tmp_path / "test.txt").write_text("000001\n")
    rule = SplitRule(lists={"test": str(tmp_path / "test.txt")})
    assert [rule.split_of(i) for i in ("000001", "M000001", "000002", "M000002")] == ["test", "test", "train", "train"]


def test_shipped_mirrors_share_their_motions_split_and_the_manifest_counts_groups(tmp_path, capsys):
    stems = [f"take{i}" for i in range(10)]
    folder, rig = _bvh_folder(tmp_path, {s: 100 for s in stems + [f"M{s}" for s in stems]})
    out = tmp_path / "shards"
    base = ["--source", f"bvh:{folder}", "--option", f"rig={rig}", "--out", str(out), "--split-ratios", "0.5,0.25,0.25"]
    assert build_main(base) == 0
    splits = {i: s["meta"]["split"] for i, s in read_samples(out).items()}
    assert len(splits) == 20 and len(set(splits.values())) > 1
    assert all(splits[f"M{s}"] == splits[s] for s in stems)
    rule = json.loads((out / "manifest.json").read_text())["source"]["split_rule"]
    assert rule["takes_read"] == 20 and rule["takes_unmatched"] == 0
    assert sum(rule["groups_read"].values()) == 10  # a take and its mirror are one group
    held = {split: len({s for s in stems if splits[s] == split}) for split in set(splits.values())}
    assert rule["groups_read"] == dict(sorted(held.items()))
    captured = capsys.readouterr()
    groups = ", ".join(f"{split}={n}" for split, n in sorted(held.items()))
    assert f"split by --split-group '^[^@#]+': 20 takes read, in groups {groups}" in captured.out
    assert "warning" not in captured.err


def test_a_group_pattern_that_matches_no_take_is_reported(tmp_path, capsys):
    # The Bandai pattern on takes named otherwise: each take falls back to being its own group.
    folder, rig = _bvh_folder(tmp_path, {f"take{i}": 100 for i in range(6)})
    out = tmp_path / "shards"
    argv = ["--source", f"bvh:{folder}", "--option", f"rig={rig}", "--out", str(out), "--split-ratios", "0.5,0.5,0"]
    assert build_main([*argv, "--split-group", "dataset-[0-9]+_(.+)_[0-9]+"]) == 0
    err = capsys.readouterr().err
    assert "--split-group 'dataset-[0-9]+_(.+)_[0-9]+' matched none of the 6 takes" in err
    assert "'take0', 'take1', 'take2') are each their own group" in err
    rule = json.loads((out / "manifest.json").read_text())["source"]["split_rule"]
    assert (rule["takes_read"], rule["takes_unmatched"], sum(rule["groups_read"].values())) == (6, 6, 6)
    # A pattern matching some takes names how many it missed.
    assert build_main([*argv, "--overwrite", "--split-group", "take[0-3]"]) == 0
    assert "matched 4 of 6 takes; the other 2 (e.g. 'take4', 'take5')" in capsys.readouterr().err


def test_caption_subclips_are_not_counted_as_windows(tmp_path):
    folder, rig = _bvh_folder(tmp_path, {"take": 150})
    (folder / "take.txt").write_text("a person walks.\na person waves.##1.0#3.5\n")
    out = tmp_path / "shards"
    assert build_main(["--source", f"bvh:{folder}", "--option", f"rig={rig}", "--out", str(out)]) == 0
    samples = read_samples(out)
    assert sorted(samples) == ["take", "take#20_70"] and samples["take#20_70"]["meta"]["parent"] == "take"
    assert json.loads((out / "manifest.json").read_text())["windows"]["samples"] == 0
