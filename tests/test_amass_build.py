"""HumanML3D rebuilt from synthetic AMASS files through index.csv: trims, cut, x flip, mirrors,
texts, splits, stats, report, checks, resumability, the CLI and read-back as a dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from amass_synth import write_body_models, write_sequence, write_shape_only

from mgpt.data.amass import BodyModelBank, BuildConfig, build, read_amass_file
from mgpt.data.amass.checks import check_outputs
from mgpt.data.records import MotionRecord
from mgpt.hashing import sha256_file
from mgpt.motion import joints_to_features, mirror_joints

CAPTION = "a person kicks with the left leg.#a/DET person/NOUN kick/VERB with/ADP the/DET left/ADJ leg/NOUN#0.0#0.0"
INDEX_ROWS = [
    ("./pose_data/KIT/3/walk_poses.npy", 0, 60, "000000"),
    ("./pose_data/KIT/3/walk_poses.npy", 10, -1, "000001"),
    ("./pose_data/Eyes_Japan_Dataset/frank/walk-01_poses.npy", 5, 55, "000002"),
    ("./pose_data/TotalCapture/s1/acting_poses.npy", 0, 30, "000003"),  # too short for 40..196: reported
    ("./pose_data/humanact12/humanact12/P01G01R01F0001T0064A0101.npy", 0, -1, "000004"),
    ("./pose_data/KIT/3/shape.npy", 0, -1, "000005"),  # shape-only file
    ("./pose_data/CMU/01/absent_poses.npy", 0, 50, "000006"),  # not in the AMASS folder
]


def _write_inputs(root):
    write_body_models(root / "body_models")
    amass = root / "amass"
    write_sequence(amass / "KIT/3/walk_poses.npz", frames=600, fps=120.0)  # 100 frames at 20 fps
    write_sequence(
        amass / "Eyes_Japan_Dataset/frank/walk-01_poses.npz", frames=1200, fps=120.0, gender="female", seed=1
    )
    write_sequence(amass / "TotalCapture/s1/acting_poses.npz", frames=300, fps=60.0, seed=2)
    write_shape_only(amass / "KIT/3/shape.npz")
    index = root / "splits" / "index.csv"
    index.parent.mkdir()
    index.write_text(
        "source_path,start_frame,end_frame,new_name\n" + "".join(f"{p},{s},{e},{n}.npy\n" for p, s, e, n in INDEX_ROWS)
    )
    (root / "splits" / "train.txt").write_text("000000\nM000000\n000001\nM000001\n000002\nM000002\n000006\n")
    (root / "splits" / "test.txt").write_text("000003\nM000003\n")
    texts = root / "texts"
    texts.mkdir()
    for _, _, _, name in INDEX_ROWS:
        (texts / f"{name}.txt").write_text(CAPTION + "\n")
    (texts / "M000001.txt").write_text("given mirror caption#given/VERB#0.0#0.0\n")
    return BuildConfig(
        amass=str(amass),
        body_models=str(root / "body_models"),
        out=str(root / "out"),
        index=str(index),
        texts=str(texts),
    )


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("amass_build")
    cfg = _write_inputs(root)
    return cfg, build(cfg), root


def _expected_joints(cfg, rel, start, end, head_frames):
    seq = read_amass_file(f"{cfg.amass}/{rel}", BodyModelBank(cfg.body_models))
    joints = seq.joints[head_frames:][start : None if end == -1 else end].copy()
    joints[..., 0] *= -1
    return joints


@pytest.mark.parametrize(
    ("motion_id", "rel", "start", "end", "head_frames"),
    [
        ("000000", "KIT/3/walk_poses.npz", 0, 60, 0),
        ("000001", "KIT/3/walk_poses.npz", 10, -1, 0),  # -1 = to the last frame
        ("000002", "Eyes_Japan_Dataset/frank/walk-01_poses.npz", 5, 55, 60),  # 3 s head trim
        ("000003", "TotalCapture/s1/acting_poses.npz", 0, 30, 20),  # 1 s head trim
    ],
)
def test_clips_follow_head_trim_cut_and_x_flip(built, motion_id, rel, start, end, head_frames):
    cfg, _, _ = built
    joints = _expected_joints(cfg, rel, start, end, head_frames)
    features = np.load(f"{cfg.out}/new_joint_vecs/{motion_id}.npy")
    assert features.shape == (len(joints) - 1, 263) and features.dtype == np.float32
    np.testing.assert_allclose(features, joints_to_features(joints), atol=1e-5)
    assert np.load(f"{cfg.out}/new_joints/{motion_id}.npy").shape == (len(joints) - 1, 22, 3)


def test_mirrored_copy_swaps_joints_and_caption_words(built):
    cfg, _, _ = built
    joints = _expected_joints(cfg, "KIT/3/walk_poses.npz", 0, 60, 0)
    mirrored = mirror_joints(joints)
    np.testing.assert_allclose(
        mirrored[:, [2, 5, 8, 11, 14, 17, 19, 21], 0], -joints[:, [1, 4, 7, 10, 13, 16, 18, 20], 0]
    )
    np.testing.assert_allclose(
        np.load(f"{cfg.out}/new_joint_vecs/M000000.npy"), joints_to_features(mirrored), atol=1e-5
    )
    text = Path(f"{cfg.out}/texts/M000000.txt").read_text()
    assert text == CAPTION.replace("left", "right") + "\n"
    assert (
        Path(f"{cfg.out}/texts/M000001.txt").read_text().startswith("given mirror caption")
    )  # shipped mirror text wins


def test_report_accounts_for_every_row_per_subdataset_and_reason(built):
    cfg, _report, _ = built
    data = json.loads(Path(f"{cfg.out}/build_report.json").read_text())
    assert data["totals"]["read"] == len(INDEX_ROWS) and data["totals"]["accounted"]
    assert data["totals"]["rejected"] == {"missing_motion": 2, "no_pose_data": 1}
    sub = data["subdatasets"]
    assert sub["KIT"]["read"] == 3 and sub["KIT"]["written"] == 2 and sub["KIT"]["rejected"] == {"no_pose_data": 1}
    assert sub["humanact12"]["rejected"] == {"missing_motion": 1} and sub["CMU"]["rejected"] == {"missing_motion": 1}
    # the short clip is written and reported by the checks, not dropped
    assert data["checks"]["problems"] == {"too_short": 2}
    assert {i["id"] for i in data["checks"]["issues"]} == {"000003", "M000003"}
    assert data["missing_split_ids"] == {"train": 1, "test": 0}
    assert "| KIT | 3 | 2 |" in Path(f"{cfg.out}/build_report.md").read_text()
    manifest = json.loads(Path(f"{cfg.out}/manifest.json").read_text())
    assert manifest["counts"] == data["totals"] and manifest["config"]["index"] == cfg.index
    assert manifest["inputs"]["body_model_male"]["sha256"] == sha256_file(
        Path(cfg.body_models) / "smplh/male/model.npz"
    )


def test_splits_are_copied_and_stats_come_from_the_train_split(built):
    cfg, report, root = built
    assert Path(f"{cfg.out}/train.txt").read_text() == (root / "splits" / "train.txt").read_text()
    train = [
        np.load(f"{cfg.out}/new_joint_vecs/{i}.npy")
        for i in ("000000", "M000000", "000001", "M000001", "000002", "M000002")
    ]
    np.testing.assert_allclose(np.load(f"{cfg.out}/Mean.npy"), np.concatenate(train).mean(0), atol=1e-5)
    std = np.load(f"{cfg.out}/Std.npy")
    assert std.shape == (263,) and np.allclose(std[4:67], std[4])  # one value per feature group
    assert report.stats_over == "train split"


def test_built_folder_reads_back_as_humanml3d(built):
    from mgpt.data.sources import open_source

    cfg, _, _ = built
    records = [r for r in open_source("humanml3d", path=cfg.out, read="both") if isinstance(r, MotionRecord)]
    assert {r.id for r in records} == {
        "000000",
        "M000000",
        "000001",
        "M000001",
        "000002",
        "M000002",
        "000003",
        "M000003",
    }
    kick = next(r for r in records if r.id == "M000000")
    assert kick.captions[0].text == "a person kicks with the right leg." and "right/ADJ" in kick.captions[0].tokens


def test_humanact12_folder_is_used_without_x_flip(tmp_path):
    cfg = _write_inputs(tmp_path)
    act = tmp_path / "humanact12"
    act.mkdir()
    joints = read_amass_file(f"{cfg.amass}/KIT/3/walk_poses.npz", BodyModelBank(cfg.body_models)).joints
    np.save(
        act / "P01G01R01F0001T0064A0101.npy", np.concatenate([joints, np.zeros((len(joints), 2, 3), np.float32)], 1)
    )
    cfg.humanact12, cfg.mirror = str(act), False
    report = build(cfg)
    assert report.subdatasets["humanact12"].written == 1
    np.testing.assert_allclose(np.load(f"{cfg.out}/new_joint_vecs/000004.npy"), joints_to_features(joints), atol=1e-5)
    assert not (tmp_path / "out" / "new_joint_vecs" / "M000004.npy").exists()


def test_second_run_skips_verified_outputs_and_redoes_corrupted_ones(tmp_path):
    cfg = _write_inputs(tmp_path)
    first = build(cfg)
    out = tmp_path / "out"
    hashes = {p.name: sha256_file(p) for p in (out / "new_joint_vecs").glob("*.npy")}
    cfg.workers = 2
    second = build(cfg)
    assert second.totals()["resumed"] == first.totals()["written"] == 4
    victim = out / "new_joint_vecs" / "000001.npy"
    victim.write_bytes(victim.read_bytes()[:-40])
    third = build(cfg)
    # 000001 shares its source file with 000000, so that file's unit (2 clips) is redone
    assert third.totals()["resumed"] == 2
    assert {p.name: sha256_file(p) for p in (out / "new_joint_vecs").glob("*.npy")} == hashes


def test_checks_catch_varying_bone_lengths_and_bad_values(built, tmp_path):
    cfg, _, _ = built
    folder = tmp_path / "copy"
    for sub in ("new_joints", "new_joint_vecs"):
        (folder / sub).mkdir(parents=True)
        for name in ("000000", "000001"):
            (folder / sub / f"{name}.npy").write_bytes(Path(f"{cfg.out}/{sub}/{name}.npy").read_bytes())
    joints = np.load(folder / "new_joints" / "000000.npy")
    joints[::2, 4] *= 1.2  # knee position jitters: thigh and shin lengths change
    np.save(folder / "new_joints" / "000000.npy", joints)
    features = np.load(folder / "new_joint_vecs" / "000001.npy")
    features[3, 7] = np.nan
    np.save(folder / "new_joint_vecs" / "000001.npy", features)
    result = check_outputs(folder, {"000000": "KIT", "000001": "KIT"}, 40, 196, 1e-4)
    assert result["problems"] == {"bone_length_varies": 1, "non_finite": 1} and result["passed"] == 0


def test_cli_reports_a_missing_body_model_without_traceback(tmp_path, capsys):
    from data_pipelines.build_humanml3d import main

    cfg = _write_inputs(tmp_path)
    empty = tmp_path / "no_models"
    empty.mkdir()
    code = main(["--amass", cfg.amass, "--body-models", str(empty), "--index", cfg.index, "--out", cfg.out])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert f"{(empty / 'smplh' / 'neutral' / 'model.npz').resolve()}" in err


def test_cli_builds_and_streams_into_motion_shards(tmp_path, capsys):
    from data_pipelines.build_humanml3d import main

    cfg = _write_inputs(tmp_path)
    rows = Path(cfg.index).read_text().splitlines()
    Path(cfg.index).write_text(
        "\n".join(r for r in rows if "000003" not in r) + "\n"
    )  # the shard step rejects short clips
    shards = tmp_path / "shards"
    code = main(
        [
            "--amass",
            cfg.amass,
            "--body-models",
            cfg.body_models,
            "--index",
            cfg.index,
            "--texts",
            cfg.texts,
            "--out",
            cfg.out,
            "--to-shards",
            "--shards-out",
            str(shards),
            "--workers",
            "2",
        ]
    )
    assert code == 0, capsys.readouterr().err
    manifest = json.loads((shards / "manifest.json").read_text())
    assert manifest["counts"]["total"]["written"] == 6  # 3 clips with their mirrors
    assert sum(manifest["counts"]["total"]["quarantined"].values()) == 0


def test_renamed_subdataset_folders_are_found(tmp_path):
    from mgpt.data.amass.reader import resolve_amass_path

    path = write_sequence(tmp_path / "BMLrub/rub001/0001_treadmill_norm_poses.npz", frames=12, fps=60.0)
    assert resolve_amass_path(tmp_path, "BioMotionLab_NTroje/rub001/0001_treadmill_norm_poses.npy") == path
    assert resolve_amass_path(tmp_path, "BioMotionLab_NTroje/rub001/absent_poses") is None


def test_real_index_without_amass_counts_every_row(shared_data, tmp_path):
    index = shared_data / "humanml3d_mini" / "official_splits" / "index.csv"
    (tmp_path / "amass").mkdir()
    write_body_models(tmp_path / "bm", genders=("neutral",))
    cfg = BuildConfig(
        amass=str(tmp_path / "amass"), body_models=str(tmp_path / "bm"), out=str(tmp_path / "out"), index=str(index)
    )
    report = build(cfg)
    totals = report.totals()
    assert totals["read"] == 14616 and totals["rejected"] == {"missing_motion": 14616} and totals["accounted"]
    assert report.subdatasets["humanact12"].read == 1191 and report.subdatasets["KIT"].read == 4648
    assert report.missing_split_ids["train"] == 23384  # split files copied from next to index.csv


def test_an_interrupted_rebuild_is_refused_until_a_build_finishes_and_builds_are_locked(tmp_path, monkeypatch):
    from data_pipelines.build_humanml3d import main
    from mgpt.data.amass import BuildInputError, humanml3d_build
    from mgpt.data.build_output import BuildLock
    from mgpt.data.sources import SourceConfigError, open_source

    cfg = _write_inputs(tmp_path)
    build(cfg)
    out = Path(cfg.out)

    def killed(*args, **kwargs):  # stands in for a kill after the units, before the manifest
        raise KeyboardInterrupt("killed")

    monkeypatch.setattr(humanml3d_build, "write_report", killed)
    with pytest.raises(KeyboardInterrupt):
        build(cfg)
    monkeypatch.undo()
    assert (out / ".build").is_dir() and not (out / "manifest.json").exists()
    with pytest.raises(SourceConfigError, match="rebuild from AMASS that has not finished"):
        list(open_source("humanml3d", path=str(out)))
    with BuildLock(out, BuildInputError):
        with pytest.raises(BuildInputError, match="another build is writing"):
            build(cfg)
        assert (
            main(["--amass", cfg.amass, "--body-models", cfg.body_models, "--index", cfg.index, "--out", cfg.out]) == 2
        )
    assert build(cfg).totals()["resumed"] == 4 and (out / "manifest.json").is_file()
    assert any(isinstance(r, MotionRecord) for r in open_source("humanml3d", path=str(out)))
