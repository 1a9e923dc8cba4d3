"""launch/real_mocap.sh at smoke size on real Bandai Namco BVH: every stage runs, the held-out
split is by performance, and the report holds the tables, GIFs and scored captions."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from PIL import Image
from shard_fakes import read_samples

REPO = Path(__file__).resolve().parents[1]
ACTIONS = ("walk", "wave-right-hand", "run")


@pytest.mark.slow
@pytest.mark.timeout(600)  # 85 s on the 2 shared cores at load 4, 371 s at load 7.5
def test_real_mocap_pipeline_at_smoke_size(shared_data, tmp_path):
    source = shared_data / "bvh" / "bandai_dataset2_part"
    if not source.is_dir():
        pytest.skip(f"{source} is absent")
    # A third of the set keeps the smoke run short: 3 actions x 7 styles x 3 takes, outside the repository.
    bvh = tmp_path / "bandai_small"
    shutil.copytree(source / "cfg", bvh / "cfg")
    (bvh / "data").mkdir()
    for path in sorted((source / "data").iterdir()):
        if path.stem.split("_")[1] in ACTIONS:
            shutil.copy(path, bvh / "data" / path.name)
    env = {k: v for k, v in os.environ.items() if k not in ("MASTER_PORT", "LOCAL_RANK", "RANK", "WORLD_SIZE")}
    env.update(
        SIZE="smoke",
        PROGRESS="false",
        OUT=str(tmp_path / "rm"),
        SPLIT_RATIOS="0.6,0.1,0.3",
        VQ_STEPS="10",
        PRETRAIN_STEPS="10",
        INSTRUCT_STEPS="10",
        EVALUATOR_STEPS="10",
        LM_ARGS="model.lm.dropout_rate=0.05 optim.weight_decay=0.02",
        TOKEN_ARGS="--shifted-copies 1",
        SEED="5",
        SPLIT_GROUP="dataset-[0-9]+_([^_]+_[^_]+)_[0-9]+",  # the same performances as the default's
        OMP_NUM_THREADS="1",  # the script's two threads would compete with the other test worker
        PATH=f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}",
    )
    proc = subprocess.run(
        ["bash", "launch/real_mocap.sh", str(bvh)], cwd=REPO, env=env, capture_output=True, text=True, timeout=580
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    out = tmp_path / "rm"
    # LM_ARGS reaches both LM stages (in place of the quickstart's no-dropout default).
    for stage in ("pretrain", "instruct"):
        cfg = yaml.safe_load((out / stage / "config.yaml").read_text())
        assert (cfg["model"]["lm"]["dropout_rate"], cfg["optim"]["weight_decay"]) == (0.05, 0.02), stage
    # SEED reaches every training stage; the split's seed stays the script's own (below: same groups).
    for stage in ("vqvae", "pretrain", "instruct", "evaluator"):
        assert yaml.safe_load((out / stage / "config.yaml").read_text())["seed"] == 5, stage
    # TOKEN_ARGS reaches the token shards: one copy of each train motion, from its frame 2.
    tokens = json.loads((out / "tokens" / "manifest.json").read_text())
    assert tokens["shift_frames"] == [2] and tokens["splits"]["train"]["shifted"] > 0
    manifest = json.loads((out / "shards" / "manifest.json").read_text())
    rule = manifest["source"]["split_rule"]
    assert rule["rule"] == "hash" and rule["group_pattern"] == env["SPLIT_GROUP"] and rule["takes_unmatched"] == 0
    assert "--split-group" not in proc.stderr  # no warning of unmatched takes
    # Held out by performance: no content x style pair has takes (or windows, or mirrors) on both sides.
    groups: dict[str, set[str]] = {}
    for sample_id, sample in read_samples(out / "shards").items():
        take = sample["meta"]["mirror_of"] or sample_id
        groups.setdefault(re.sub(r"_[0-9]+(@[0-9]+)?$", "", take), set()).add(sample["meta"]["split"])
    assert len(groups) == 21 and all(len(s) == 1 for s in groups.values())
    assert {"train", "test"} <= {s for splits in groups.values() for s in splits}

    report = (out / "report" / "README.md").read_text()
    assert "## Table 2" in report and "| Real |" in report and "## Table 8" in report
    assert report.count("*Protocol: paper (") >= 7
    gifs = sorted((out / "report" / "media").glob("*.gif"))
    assert {g.name for g in gifs} == {"recon_0.gif", "t2m_0.gif"} and all(f"media/{g.name}" in report for g in gifs)
    assert Image.open(gifs[0]).n_frames > 1
    quality = json.loads((out / "report" / "quality.json").read_text())
    assert quality["action_scored"] == 6 and 0 <= quality["action_accuracy"] <= 1
    assert f"{quality['action_named']} of 6 captions name the action" in report
    # The interval resamples performances: at most as many as the 6 clips, more than one held out.
    low, high = quality["action_interval"]
    assert 2 <= quality["action_performances"] <= 6 and low <= quality["action_accuracy"] <= high
    assert report.count("| data/dataset-2_") == 6  # the scored held-out clips, by id
