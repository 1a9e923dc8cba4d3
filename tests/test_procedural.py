"""The built-in procedural dataset: motions, captions and the HumanML3D folder it writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from data_pipelines import build_procedural
from mgpt.data.procedural import (
    FAMILIES,
    FAMILY_NAMES,
    GROUND_BOUND,
    ProceduralBuildError,
    ProceduralConfig,
    ProceduralConfigError,
    build_folder,
    iter_records,
    plan_joints,
    plan_motion,
)
from mgpt.data.procedural.grammar import UPOS, GrammarError, inflect, realise
from mgpt.data.procedural.kinematics import PARENTS, target_offsets
from mgpt.motion import features_to_joints

FOOT = [7, 8, 10, 11]
SMALL = 24


@pytest.fixture(scope="module")
def offsets() -> np.ndarray:
    return target_offsets()


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("procedural") / "raw"
    build_folder(ProceduralConfig(num_motions=SMALL, seed=0), out)
    return out


def _single(family: str, index: int) -> ProceduralConfig:
    """Settings whose motion `index` is one `family` action."""
    return ProceduralConfig(num_motions=index + 1, families=[family], composite_fraction=0.0)


def _joints_of(family: str, index: int, offsets: np.ndarray, **attrs) -> np.ndarray:
    plan = plan_motion(index, _single(family, index))
    plan.segments[0].attrs.update(attrs)
    return plan_joints(plan, offsets)


def _path_length(joints: np.ndarray, j: int) -> float:
    return float(np.linalg.norm(np.diff(joints[:, j], axis=0), axis=-1).sum())


def _read_meta(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "procedural_meta.jsonl").read_text().splitlines()]


def test_same_seed_is_byte_identical_and_other_seed_differs(built, tmp_path):
    again = tmp_path / "again"
    build_folder(ProceduralConfig(num_motions=SMALL, seed=0), again)
    files = sorted(p.relative_to(built) for p in built.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for rel in files:
        assert (built / rel).read_bytes() == (again / rel).read_bytes(), rel
    other = tmp_path / "other"
    build_folder(ProceduralConfig(num_motions=SMALL, seed=1), other)
    assert (built / "texts" / "000000.txt").read_text() != (other / "texts" / "000000.txt").read_text()
    a = np.load(built / "new_joint_vecs" / "000000.npy")
    b = np.load(other / "new_joint_vecs" / "000000.npy")
    assert a.shape != b.shape or not np.array_equal(a, b)
    assert (built / "train.txt").read_text() != (other / "train.txt").read_text()


def test_motion_does_not_depend_on_dataset_size(offsets):
    small = plan_motion(5, ProceduralConfig(num_motions=10, seed=3))
    large = plan_motion(5, ProceduralConfig(num_motions=5000, seed=3))
    assert small.captions == large.captions
    np.testing.assert_array_equal(plan_joints(small, offsets), plan_joints(large, offsets))


def test_worker_count_does_not_change_files(built, tmp_path):
    out = tmp_path / "pool"
    build_folder(ProceduralConfig(num_motions=4, seed=0, workers=2), out)
    for i in range(4):
        for sub, ext in (("new_joint_vecs", "npy"), ("new_joints", "npy"), ("texts", "txt")):
            assert (out / sub / f"00000{i}.{ext}").read_bytes() == (built / sub / f"00000{i}.{ext}").read_bytes()


def test_folder_layout_matches_humanml3d(built):
    ids = (built / "all.txt").read_text().split()
    assert ids == [f"{i:06d}" for i in range(SMALL)]
    train, val, test = ((built / f"{s}.txt").read_text().split() for s in ("train", "val", "test"))
    assert sorted(train + val + test) == ids and len(set(train) | set(val) | set(test)) == SMALL
    assert sorted((built / "train_val.txt").read_text().split()) == sorted(train + val)
    assert (len(train), len(val), len(test)) == (SMALL - 1 - 4, 1, 4)  # 80/5/15, rounded
    feats_train = []
    for i in ids:
        feats = np.load(built / "new_joint_vecs" / f"{i}.npy", allow_pickle=False)
        joints = np.load(built / "new_joints" / f"{i}.npy", allow_pickle=False)
        assert feats.dtype == np.float32 and joints.dtype == np.float32
        assert feats.shape[1] == 263 and joints.shape == (feats.shape[0], 22, 3)
        assert 40 <= feats.shape[0] <= 196
        assert np.isfinite(feats).all() and np.isfinite(joints).all()
        np.testing.assert_array_equal(joints, features_to_joints(feats))
        if i in train:
            feats_train.append(feats)
    mean, std = np.load(built / "Mean.npy"), np.load(built / "Std.npy")
    assert mean.shape == std.shape == (263,) and (std > 0).all()
    np.testing.assert_allclose(mean, np.concatenate(feats_train).mean(0), atol=1e-4)


def _parse_line(line: str) -> tuple[float, float]:
    """Check one texts line (caption#word/POS ...#start#end); return (start, end)."""
    text, tokens, start, end = line.split("#")
    words = [w.strip(",.") for w in text.lower().split() if w.strip(",.").isalpha()]
    tags = [t.rpartition("/") for t in tokens.split()]
    assert tags and all(pos in UPOS and lemma.isalpha() for lemma, _, pos in tags), line
    # One token per word; only nouns and verbs are lemmatised (as in the real files).
    assert len(tags) == len(words), line
    for word, (lemma, _, pos) in zip(words, tags):
        assert lemma == lemma.lower() and (pos in ("NOUN", "VERB") or lemma == word), line
    return float(start), float(end)


def test_texts_parse_with_well_formed_pos_tags(built):
    meta = {m["id"]: m for m in _read_meta(built)}
    for path in sorted((built / "texts").glob("*.txt")):
        lines = path.read_text().splitlines()
        whole = 0
        for line in lines:
            start, end = _parse_line(line)
            if end > start:
                assert end <= meta[path.stem]["seconds"] + 1e-6 and end - start >= 2.0, line
            else:
                assert start == end == 0.0
                whole += 1
        assert whole >= 3


def test_lemmas_and_tags_follow_the_dataset_style():
    plans = [
        plan_motion(i, ProceduralConfig(num_motions=40, families=["walk"], composite_fraction=0.0)) for i in range(40)
    ]
    pairs = {(w.strip(",."), t) for p in plans for c in p.captions for w, t in zip(c.text.split(), c.tokens)}
    assert ("walks", "walk/VERB") in pairs and ("walking", "walk/VERB") in pairs
    assert ("is", "is/AUX") in pairs and ("a", "a/DET") in pairs
    kicks = [c for i in range(30) for c in plan_motion(i, _single("kick", i)).captions]
    assert any("left/ADJ" in c.tokens for c in kicks) and any("leg/NOUN" in c.tokens for c in kicks)


def test_meta_records_family_parameters_and_split(built):
    metas = _read_meta(built)
    assert [m["id"] for m in metas] == [f"{i:06d}" for i in range(SMALL)]
    split = {s: set((built / f"{s}.txt").read_text().split()) for s in ("train", "val", "test")}
    for m in metas:
        assert m["id"] in split[m["split"]]
        assert m["frames"] == np.load(built / "new_joint_vecs" / f"{m['id']}.npy").shape[0]
        assert all(f in FAMILY_NAMES for f in m["families"]) and m["family"] == "+".join(m["families"])
        assert m["segments"][0]["start"] == 0 and m["segments"][-1]["end"] == m["frames"]
        if not m["composite"]:
            assert (m["side"] is not None) == FAMILIES[m["family"]].sided


def test_every_family_in_200_motions_and_composites_present():
    cfg = ProceduralConfig(num_motions=200, seed=0)
    plans = [plan_motion(i, cfg) for i in range(200)]
    singles = {p.family for p in plans if len(p.segments) == 1}
    assert singles == set(FAMILY_NAMES) and len(FAMILY_NAMES) >= 12
    composites = [p for p in plans if len(p.segments) == 2]
    assert 0.15 < len(composites) / 200 < 0.45
    assert all(40 <= p.joint_frames - 1 <= 196 for p in plans)
    timed = [c for p in composites for c in p.captions if c.end > c.start]
    assert timed, "some two-action motions must carry sub-clip captions"
    for p in composites:
        second = p.segments[1].family
        joined = [c.text for c in p.captions if c.whole]
        assert all(any(w in t.split() for w in ("then", "before", "after", "afterwards")) for t in joined), (
            second,
            joined,
        )


@pytest.mark.parametrize("family", FAMILY_NAMES)
def test_captions_vary_within_a_family(family):
    texts = {c.text.rstrip(".") for i in range(12) for c in plan_motion(i, _single(family, i)).captions}
    assert len(texts) >= 12


def test_bone_lengths_constant_no_nan_and_feet_on_floor(offsets):
    parents = np.array(PARENTS[1:])
    for family in FAMILY_NAMES:
        for index in range(2):
            joints = plan_joints(plan_motion(index, _single(family, index)), offsets)
            assert np.isfinite(joints).all()
            bones = np.linalg.norm(joints[:, 1:] - joints[:, parents], axis=-1)
            assert bones.std(axis=0).max() < 1e-5
            np.testing.assert_allclose(bones[0], np.linalg.norm(offsets[1:], axis=-1), atol=1e-9)
            lowest = joints[:, FOOT, 1].min(axis=1)
            assert lowest.min() > -1e-9, family  # never below the floor
            if family in GROUND_BOUND:
                assert lowest.max() < 0.02, family


def test_jumps_leave_the_floor_and_walks_travel(offsets):
    jump = _joints_of("jump", 0, offsets)
    assert jump[:, FOOT, 1].min(axis=1).max() > 0.1
    forward = _joints_of("walk", 1, offsets, direction="forward", path="straight")
    backward = _joints_of("walk", 1, offsets, direction="backward", path="straight")
    assert forward[-1, 0, 2] > 1.0 and backward[-1, 0, 2] < -0.5 and abs(forward[-1, 0, 0]) < 0.2
    # The planted foot does not slide: where a foot joint touches the floor it barely moves.
    feet = forward[:, FOOT]
    touching = (feet[:-1, :, 1] < 0.002) & (feet[1:, :, 1] < 0.002)
    speed = np.linalg.norm(np.diff(feet[..., [0, 2]], axis=0), axis=-1) * 20
    assert np.median(speed[touching]) < 0.05


def test_left_and_right_use_the_matching_joints(offsets):
    # +X is the body's left: the left hip (joint 1) sits at +X in the rest pose.
    assert offsets[1, 0] > 0 and offsets[2, 0] < 0
    for side, own, other in (("left", 20, 21), ("right", 21, 20)):
        wave = _joints_of("wave", 0, offsets, side=side)
        assert _path_length(wave, own) > 5 * _path_length(wave, other)
        assert wave[:, own, 1].max() > wave[0, 15, 1] > wave[:, other, 1].max()
        punch = _joints_of("punch", 0, offsets, side=side)
        # At the strike the punching arm is straight and the guarding arm stays bent.
        hit = int(punch[:, own, 2].argmax())
        reach = {w: np.linalg.norm(punch[hit, w] - punch[hit, w - 4]) for w in (own, other)}
        full = np.linalg.norm(offsets[own]) + np.linalg.norm(offsets[own - 2])
        assert reach[own] > 0.97 * full and reach[other] < 0.8 * full
        assert punch[:, own, 2].max() > punch[:, other, 2].max() + 0.1
    for side, own, other in (("left", 7, 8), ("right", 8, 7)):
        kick = _joints_of("kick", 0, offsets, side=side)
        assert kick[:, own, 2].max() > 0.3 and kick[:, other, 2].max() - kick[:, other, 2].min() < 0.05
        knee = _joints_of("balance", 0, offsets, side=side)
        assert knee[:, own, 1].max() > 0.3 > knee[:, other, 1].max()
    step_left = _joints_of("sidestep", 0, offsets, side="left")
    step_right = _joints_of("sidestep", 0, offsets, side="right")
    assert step_left[-1, 0, 0] > 0.2 and step_right[-1, 0, 0] < -0.2
    turn_left = _joints_of("turn", 0, offsets, side="left", angle=90)
    across = turn_left[-1, 1] - turn_left[-1, 2]  # left hip - right hip
    assert across[2] < -0.15  # facing +X (the start's left): the left hip now points to -Z


def test_real_clip_confirms_the_left_convention(shared_data):
    # Clip 000000: "a man kicks something or someone with his left leg".
    joints = np.load(shared_data / "humanml3d_mini" / "new_joints" / "000000.npy", allow_pickle=False)
    assert _path_length(joints, 7) > 3 * _path_length(joints, 8)
    assert joints[0, 1, 0] > joints[0, 2, 0]  # left hip at +X when facing +Z, as in our rest pose
    # The real caption files pass the same format check as ours.
    for clip in ("000000", "012314"):
        for line in (shared_data / "humanml3d_mini" / "texts" / f"{clip}.txt").read_text().splitlines():
            assert _parse_line(line) == (0.0, 0.0)


def test_families_are_separable_by_a_nearest_centroid(offsets):
    def describe(j: np.ndarray) -> np.ndarray:
        rel = j - j[:, :1] * np.array([1, 0, 1])
        travel = np.linalg.norm(j[-1, 0, [0, 2]] - j[0, 0, [0, 2]])
        spread = rel.max(0) - rel.min(0)
        return np.concatenate([spread.ravel(), rel[:, :, 1].max(0), [travel, np.ptp(j[:, 0, 1])]])

    labels, rows = [], []
    for family in FAMILY_NAMES:
        for index in range(5):
            plan = plan_motion(index, _single(family, index))
            side = plan.segments[0].attrs.get("side", "")
            labels.append(f"{family}:{side}")
            rows.append(describe(plan_joints(plan, offsets)))
    x = np.array(rows)
    x = (x - x.mean(0)) / (x.std(0) + 1e-6)
    labels = np.array(labels)
    hits = 0
    for i in range(len(x)):  # leave-one-out
        keep = np.arange(len(x)) != i
        names = sorted(set(labels[keep]))
        cents = np.array([x[keep & (labels == n)].mean(0) for n in names])
        guess = names[int(np.linalg.norm(cents - x[i], axis=1).argmin())]
        hits += guess.split(":")[0] == labels[i].split(":")[0]
    assert hits / len(x) > 0.85


def test_bad_settings_raise_readable_errors(tmp_path):
    for bad in (
        dict(num_motions=0),
        dict(families=["fly"]),
        dict(min_frames=10),
        dict(split_fractions=(0.5, 0.5, 0.5)),
        dict(composite_fraction=1.5),
        dict(max_captions=1, min_captions=3),
    ):
        with pytest.raises(ProceduralConfigError):
            ProceduralConfig(**bad).validate()
    (tmp_path / "stuff.txt").write_text("keep me")
    with pytest.raises(ProceduralBuildError, match="not empty"):
        build_folder(ProceduralConfig(num_motions=2), tmp_path)
    assert (tmp_path / "stuff.txt").read_text() == "keep me"


def test_overwrite_removes_stale_ids(tmp_path):
    build_folder(ProceduralConfig(num_motions=5), tmp_path)
    build_folder(ProceduralConfig(num_motions=3), tmp_path, overwrite=True)
    assert sorted(p.stem for p in (tmp_path / "new_joint_vecs").iterdir()) == ["000000", "000001", "000002"]


def test_cli_builds_and_reports_bad_input(tmp_path, capsys):
    out = tmp_path / "raw"
    assert build_procedural.main(["--out", str(out), "--num-motions", "3", "--seed", "2", "--workers", "1"]) == 0
    assert len(list((out / "texts").glob("*.txt"))) == 3 and (out / "manifest.json").is_file()
    assert build_procedural.main(["--out", str(out), "--num-motions", "3"]) == 2
    assert "not empty" in capsys.readouterr().err


def test_in_memory_records_match_the_files(built):
    records = list(iter_records(ProceduralConfig(num_motions=SMALL, seed=0)))
    assert [r.id for r in records] == [f"{i:06d}" for i in range(SMALL)]
    splits = {s: set((built / f"{s}.txt").read_text().split()) for s in ("train", "val", "test")}
    for rec in records[:3]:
        np.testing.assert_array_equal(rec.features, np.load(built / "new_joint_vecs" / f"{rec.id}.npy"))
        assert rec.source == "procedural" and rec.fps == 20 and rec.id in splits[rec.split]


def test_verb_inflection_and_template_errors():
    forms = {v: (inflect(v, "3s"), inflect(v, "ing")) for v in ("run", "wave", "punch", "do", "clap", "hurry", "bow")}
    assert forms == {
        "run": ("runs", "running"),
        "wave": ("waves", "waving"),
        "punch": ("punches", "punching"),
        "do": ("does", "doing"),
        "clap": ("claps", "clapping"),
        "hurry": ("hurries", "hurrying"),
        "bow": ("bows", "bowing"),
    }
    tokens = realise("{kick} with/ADP {poss} {side}/ADJ legs/NOUN=leg", "3s", {"poss": "his/DET", "side": "left"})
    assert [t.text for t in tokens] == ["kicks", "with", "his", "left", "legs"]
    assert [t.tagged() for t in tokens] == ["kick/VERB", "with/ADP", "his/DET", "left/ADJ", "leg/NOUN"]
    for bad in ("walk/VRB", "/NOUN", "walk"):
        with pytest.raises(GrammarError):
            realise(bad, "3s", {})
