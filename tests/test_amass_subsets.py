"""Own AMASS subsets (no index.csv): whole sequences or windows, captions cut to each clip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from amass_synth import write_body_models, write_sequence, write_shape_only

from mgpt.data.amass import BodyModelBank, BuildConfig, CaptionFileError, build, read_amass_file, read_captions
from mgpt.data.amass.subsets import SegmentCaption, caption_lines
from mgpt.motion import joints_to_features

ANNOTATIONS = {
    "00007": {
        "path": "KIT/4/Walk01_poses",
        "duration": 10.0,
        "annotations": [
            {"seg_id": "00007_0", "text": "a person walks forward.", "start": 0.0, "end": 10.0},
            {"seg_id": "00007_1", "text": "a person waves the left hand.", "start": 1.0, "end": 3.0},
        ],
    },
    "00008": {
        "path": "CMU/99/elsewhere_poses",
        "duration": 2.0,
        "annotations": [{"seg_id": "00008_0", "text": "not in the folder", "start": 0.0, "end": 2.0}],
    },
}


@pytest.fixture()
def inputs(tmp_path):
    write_body_models(tmp_path / "bm")
    amass = tmp_path / "amass"
    write_sequence(amass / "KIT/4/Walk01_poses.npz", frames=1200, fps=120.0)  # 10 s -> 200 frames
    write_sequence(amass / "ACCAD/Male1/run_poses.npz", frames=300, fps=60.0, seed=4)  # 5 s -> 100 frames
    write_shape_only(amass / "ACCAD/Male1/shape.npz")
    captions = tmp_path / "annotations.json"
    captions.write_text(json.dumps(ANNOTATIONS))
    return BuildConfig(
        amass=str(amass), body_models=str(tmp_path / "bm"), out=str(tmp_path / "out"), captions=str(captions)
    )


def test_windows_cut_the_sequence_and_its_caption_segments(inputs):
    inputs.window_seconds, inputs.stride_seconds = 4.0, 2.0
    report = build(inputs)
    joints = read_amass_file(f"{inputs.amass}/KIT/4/Walk01_poses.npz", BodyModelBank(inputs.body_models)).joints.copy()
    joints[..., 0] *= -1
    windows = sorted(
        (p.stem for p in (Path(inputs.out) / "new_joint_vecs").glob("00007@*.npy")),
        key=lambda name: int(name.split("@")[1]),
    )
    # starts 0, 2, 4, 6 s, and the 2 s remainder (40 frames, the minimum) as a last, shorter window
    assert windows == ["00007@0", "00007@40", "00007@80", "00007@120", "00007@160"]
    for name in windows:
        start = int(name.split("@")[1])
        np.testing.assert_allclose(
            np.load(f"{inputs.out}/new_joint_vecs/{name}.npy"),
            joints_to_features(joints[start : start + 80]),
            atol=1e-5,
        )

    def lines(name):
        return Path(f"{inputs.out}/texts/{name}.txt").read_text().splitlines()

    assert lines("00007@0") == ["a person walks forward.##0.0#0.0", "a person waves the left hand.##1.0#3.0"]
    assert lines("00007@40") == ["a person walks forward.##0.0#0.0", "a person waves the left hand.##0.0#1.0"]
    assert lines("00007@80") == ["a person walks forward.##0.0#0.0"]
    assert lines("M00007@0")[1] == "a person waves the right hand.##1.0#3.0"
    counts = report.subdatasets
    assert counts["KIT"].read == 5 and counts["KIT"].written == 5
    # run (5 s, 100 frames): one full window and the 60-frame remainder (>= 40); the shape-only
    # file: one clip, rejected
    assert counts["ACCAD"].read == 3 and counts["ACCAD"].rejected == {"no_pose_data": 1}
    assert counts["ACCAD"].missing_text == 2 and report.unmatched_captions == 1
    assert report.totals()["accounted"]


def test_whole_sequences_named_by_the_annotation_id_or_the_path(inputs):
    report = build(inputs)  # BuildConfig keeps sequences whole unless window_seconds is set
    out = Path(inputs.out)
    assert (out / "new_joint_vecs" / "00007.npy").exists()
    assert np.load(out / "new_joint_vecs" / "ACCAD__Male1__run_poses.npy").shape == (99, 263)
    # both annotations cover [0, 10] s or part of it; the whole-sequence one is 0.0#0.0
    assert Path(out / "texts" / "00007.txt").read_text().splitlines()[0] == "a person walks forward.##0.0#0.0"
    assert report.checks["checked"] == 4 and report.stats_over == "all written motions"


def test_csv_captions_and_bad_caption_files(tmp_path):
    csv_file = tmp_path / "captions.csv"
    csv_file.write_text(
        'path,text,start,end\nKIT/4/Walk01_poses.npz,"walks, then stops",,\nKIT/4/Walk01_poses,turns,2.5,4\n'
    )
    captions = read_captions(csv_file)
    assert captions == {
        "KIT/4/Walk01_poses": [SegmentCaption("walks, then stops", None, None), SegmentCaption("turns", 2.5, 4.0)]
    }
    (tmp_path / "bad.json").write_text(json.dumps([{"text": "no path"}]))
    with pytest.raises(CaptionFileError, match="cannot read captions"):
        read_captions(tmp_path / "bad.json")


def test_caption_overlap_rule():
    short = SegmentCaption("jumps", 5.0, 6.0)
    assert caption_lines([short], 0.0, 4.0) == []  # outside
    assert caption_lines([short], 0.0, 5.4) == []  # 0.4 s of a 1 s segment
    assert caption_lines([short], 5.0, 9.0) == ["jumps##0.0#1.0"]


def test_reads_the_real_kitml_annotations(shared_data):
    captions = read_captions(shared_data / "kitml" / "annotations.json")
    assert len(captions) == 5766 and sum(len(v) for v in captions.values()) == 12164
    first = captions["KIT/4/WalkingStraightForward01_poses"][0]
    assert first.key == "00001" and first.end == pytest.approx(3.78)


def test_bad_window_or_mixed_modes_are_refused(inputs, capsys):
    from data_pipelines.build_humanml3d import main

    base = ["--amass", inputs.amass, "--body-models", inputs.body_models, "--out", inputs.out]
    assert main([*base, "--window-seconds", "0.01"]) == 2
    assert "at least 2 frames" in capsys.readouterr().err
    assert main([*base, "--index", "index.csv", "--window-seconds", "2"]) == 2
    assert "builds without --index" in capsys.readouterr().err


def test_the_command_cuts_windows_by_default_and_keeps_short_remainders_out(inputs):
    from data_pipelines.build_humanml3d import main

    base = ["--amass", inputs.amass, "--body-models", inputs.body_models, "--captions", inputs.captions]
    assert main([*base, "--out", inputs.out]) == 0
    names = {p.stem for p in (Path(inputs.out) / "new_joint_vecs").glob("*.npy")}
    # Walk01: 200 frames -> a 192-frame window (9.6 s), the 8-frame remainder < 40 is left out;
    # run: 100 frames fit in one window and keep their id.
    assert {"00007@0", "ACCAD__Male1__run_poses"} <= names and not any(n.startswith("00007@1") for n in names)
    whole = str(Path(inputs.out).parent / "whole")
    assert main([*base, "--out", whole, "--no-window"]) == 0
    assert (Path(whole) / "new_joint_vecs" / "00007.npy").exists()
