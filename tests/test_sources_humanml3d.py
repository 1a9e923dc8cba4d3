"""The HumanML3D / KIT folder reader, caption lines, and the source registry."""

from __future__ import annotations

import collections

import numpy as np
import pytest

from mgpt.data.records import MotionRecord, Rejected
from mgpt.data.sources import (
    CaptionFormatError,
    SourceConfigError,
    open_source,
    parse_caption_line,
    read_caption_file,
)
from mgpt.data.sources.humanml3d import load_mean_std

LINE = "a man kicks.#a/DET man/NOUN kick/VERB#0.0#0.0"


def test_parse_caption_line():
    cap = parse_caption_line(LINE + "\n")
    assert (cap.text, cap.tokens, cap.whole) == ("a man kicks.", ["a/DET", "man/NOUN", "kick/VERB"], True)
    sub = parse_caption_line("a man #1 waves#a/DET man/NOUN#1.5#4.25")
    assert (sub.text, sub.start, sub.end, sub.whole) == ("a man #1 waves", 1.5, 4.25, False)
    assert parse_caption_line("he jumps#he/PRON jump/VERB#nan#nan").whole
    plain = parse_caption_line("someone sits down")
    assert (plain.text, plain.tokens, plain.whole) == ("someone sits down", [], True)
    with pytest.raises(CaptionFormatError, match="not numbers"):
        parse_caption_line("a man#a/DET#zero#one")
    with pytest.raises(CaptionFormatError, match="empty"):
        parse_caption_line("#a/DET#0#0")


def test_read_caption_file_reasons(tmp_path):
    assert read_caption_file(tmp_path / "absent.txt").reason == "missing_text"
    (tmp_path / "empty.txt").write_text("\n  \n")
    assert read_caption_file(tmp_path / "empty.txt").reason == "empty_caption"
    (tmp_path / "latin.txt").write_bytes("un homme saute à pieds joints#x#0#0\n".encode("latin-1"))
    assert read_caption_file(tmp_path / "latin.txt").reason == "bad_encoding"
    (tmp_path / "mixed.txt").write_text(LINE + "\nbroken#x#a#b\n")
    mixed = read_caption_file(tmp_path / "mixed.txt")
    assert mixed.reason is None and len(mixed.captions) == 1 and "line 2" in mixed.bad_lines[0]


def _by_id(items):
    return {r.id: r for r in items}


def test_real_folder_with_official_splits(shared_data):
    root = shared_data / "humanml3d_mini"
    splits = root / "official_splits"
    listed = sum(len((splits / f"{name}.txt").read_text().split()) for name in ("train", "val", "test"))
    items = list(
        open_source("humanml3d", path=str(root), split=["train", "val", "test"], splits_dir=str(splits), read="both")
    )
    records = [r for r in items if isinstance(r, MotionRecord)]
    rejected = [r for r in items if isinstance(r, Rejected)]
    assert len(items) == listed  # nothing dropped: every listed id is a record or a rejection
    assert {r.id: r.split for r in records} == {"000000": "test", "012314": "train"}
    assert collections.Counter(r.reason for r in rejected) == {"missing_motion": listed - 2}
    assert any(r.id == "M000000" for r in rejected)
    kick = _by_id(records)["000000"]
    assert kick.features.shape == (116, 263) and kick.joints.shape == (116, 22, 3) and kick.fps == 20
    lines = (root / "texts" / "000000.txt").read_text().splitlines()
    assert [c.text for c in kick.captions] == [ln.split("#")[0] for ln in lines]
    assert kick.captions[0].tokens[:2] == ["a/DET", "man/NOUN"] and all(c.whole for c in kick.captions)
    np.testing.assert_array_equal(kick.features, np.load(root / "new_joint_vecs" / "000000.npy"))
    mean, std = load_mean_std(root)
    assert mean.shape == std.shape == (263,)


def test_no_split_reads_folder(shared_data):
    items = list(open_source("humanml3d", path=str(shared_data / "humanml3d_mini"), read="joints", split=None))
    assert [r.id for r in items] == ["000000", "012314"]
    assert all(r.features is None and r.joints.shape[1:] == (22, 3) and r.split is None for r in items)


@pytest.fixture()
def folder(shared_data, tmp_path):
    """A small HumanML3D folder in tmp_path: one good real clip, plus the broken ones a test adds."""
    src = shared_data / "humanml3d_mini"
    for sub in ("new_joint_vecs", "new_joints", "texts"):
        (tmp_path / sub).mkdir()
    for sub in ("new_joint_vecs", "new_joints"):
        np.save(tmp_path / sub / "good.npy", np.load(src / sub / "000000.npy"))
    (tmp_path / "texts" / "good.txt").write_text((src / "texts" / "000000.txt").read_text())
    return tmp_path


def _add(folder, name, features=None, joints=None, text=LINE + "\n", raw_text=None):
    good_f = np.load(folder / "new_joint_vecs" / "good.npy")
    np.save(folder / "new_joint_vecs" / f"{name}.npy", good_f if features is None else features)
    good_j = np.load(folder / "new_joints" / "good.npy")
    np.save(folder / "new_joints" / f"{name}.npy", good_j if joints is None else joints)
    if raw_text is not None:
        (folder / "texts" / f"{name}.txt").write_bytes(raw_text)
    elif text is not None:
        (folder / "texts" / f"{name}.txt").write_text(text)


def test_every_reject_reason(folder):
    good = np.load(folder / "new_joint_vecs" / "good.npy")
    _add(folder, "nan", features=np.where(np.arange(263) == 5, np.nan, good))
    _add(folder, "wide", features=np.zeros((50, 251), np.float32))
    _add(folder, "short", features=good[:10], joints=np.load(folder / "new_joints" / "good.npy")[:10])
    _add(folder, "notext", text=None)
    _add(folder, "emptytext", text="")
    _add(folder, "latin", raw_text="il saute à pieds joints#x#0#0\n".encode("latin-1"))
    _add(folder, "truncated")
    data = (folder / "new_joint_vecs" / "truncated.npy").read_bytes()
    (folder / "new_joint_vecs" / "truncated.npy").write_bytes(data[: len(data) // 2])
    _add(folder, "pickled")
    np.save(folder / "new_joint_vecs" / "pickled.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    _add(folder, "badjoints", joints=np.zeros((116, 21, 3), np.float32))
    (folder / "all.txt").write_text(
        "\n".join(
            [
                "good",
                "nan",
                "wide",
                "short",
                "notext",
                "emptytext",
                "latin",
                "truncated",
                "pickled",
                "badjoints",
                "absent",
            ]
        )
        + "\n"
    )
    items = _by_id(open_source("humanml3d", path=str(folder), split="all", read="both", min_frames=40))
    reasons = {k: (v.reason if isinstance(v, Rejected) else "ok") for k, v in items.items()}
    assert reasons == {
        "good": "ok",
        "nan": "non_finite",
        "wide": "bad_shape",
        "short": "too_short",
        "notext": "missing_text",
        "emptytext": "empty_caption",
        "latin": "bad_encoding",
        "truncated": "unreadable",
        "pickled": "unreadable",
        "badjoints": "bad_shape",
        "absent": "missing_motion",
    }
    assert items["good"].split == "all"
    too_long = list(open_source("humanml3d", path=str(folder), ids=["good"], max_frames=100))
    assert [(r.id, r.reason) for r in too_long] == [("good", "too_long")]


def test_subclip_captions_become_records(folder):
    text = LINE + "\nthen he waves#he/PRON wave/VERB#1.0#2.5\n"
    _add(folder, "clip", text=text)
    items = list(open_source("humanml3d", path=str(folder), ids=["clip"], read="both"))
    assert [r.id for r in items] == ["clip", "clip#20_50"]
    whole, sub = items
    assert [c.text for c in whole.captions] == ["a man kicks."] and whole.num_frames == 116
    assert [c.text for c in sub.captions] == ["then he waves"] and sub.num_frames == 30
    assert sub.meta["clip_seconds"] == (1.0, 2.5) and sub.meta["parent"] == "clip"
    np.testing.assert_array_equal(sub.features, whole.features[20:50])
    np.testing.assert_array_equal(sub.joints, whole.joints[20:50])
    kept = list(open_source("humanml3d", path=str(folder), ids=["clip"], split_subclips=False))
    assert len(kept) == 1 and [(c.start, c.end) for c in kept[0].captions] == [(0.0, 0.0), (1.0, 2.5)]
    short = list(open_source("humanml3d", path=str(folder), ids=["clip"], min_frames=40))
    assert [(r.id, getattr(r, "reason", "ok")) for r in short] == [("clip", "ok"), ("clip#20_50", "too_short")]


def test_kit_layout(tmp_path):
    for sub in ("new_joint_vecs", "new_joints", "texts"):
        (tmp_path / sub).mkdir()
    np.save(tmp_path / "new_joint_vecs" / "k1.npy", np.zeros((30, 251), np.float32))
    np.save(tmp_path / "new_joint_vecs" / "k2.npy", np.zeros((30, 263), np.float32))
    for name in ("k1", "k2"):
        (tmp_path / "texts" / f"{name}.txt").write_text("a person walks#a/DET person/NOUN walk/VERB#0.0#0.0\n")
    items = _by_id(open_source("kit", path=str(tmp_path)))
    k1 = items["k1"]
    assert isinstance(k1, MotionRecord) and (k1.skeleton, k1.source, k1.fps) == ("kit", "kit", 12.5)
    assert isinstance(items["k2"], Rejected) and items["k2"].reason == "bad_shape"
    assert k1.features.shape == (30, 251)


def test_config_errors(folder):
    with pytest.raises(SourceConfigError, match="unknown source kind"):
        open_source("mocap", path=str(folder))
    with pytest.raises(SourceConfigError, match="no option"):
        open_source("humanml3d", path=str(folder), splitt="train")
    with pytest.raises(SourceConfigError, match="split file"):
        list(open_source("humanml3d", path=str(folder), split="train"))
    with pytest.raises(SourceConfigError, match="read must be"):
        list(open_source("humanml3d", path=str(folder), read="poses"))
    with pytest.raises(SourceConfigError, match="needs a path"):
        open_source("bvh")


def test_default_reads_the_benchmark_splits_when_their_files_exist(folder):
    _add(folder, "other")
    assert {r.split for r in open_source("humanml3d", path=str(folder))} == {None}
    (folder / "train.txt").write_text("good\n")
    (folder / "test.txt").write_text("other\n")
    items = {r.id: r.split for r in open_source("humanml3d", path=str(folder))}
    assert items == {"good": "train", "other": "test"}
