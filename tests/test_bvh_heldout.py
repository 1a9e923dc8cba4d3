"""BVH shards with whole content x style performances held out: every take of a performance is
in one split, the choice is stable, and the counts add up."""

from __future__ import annotations

import json
from collections import defaultdict

import pytest

from data_pipelines.build_bvh_heldout import held_out, main, performance_of
from mgpt.data.loader import ShardSet
from mgpt.data.schema import decode_motion_sample
from mgpt.data.tario import iter_samples, open_shard


def test_performance_is_content_and_style_without_take_or_dataset():
    assert performance_of("data/dataset-1_bow_active_001") == "bow_active"
    assert performance_of("dataset-2_raise-up-both-hands_active_002#0_40") == "raise-up-both-hands_active"
    picks = [held_out(f"move{i}_style", 0.25) for i in range(400)]
    assert 0.15 < sum(picks) / len(picks) < 0.35  # about the asked share
    assert picks == [held_out(f"move{i}_style", 0.25) for i in range(400)]  # and always the same


def _ids_per_split(shards) -> dict[str, list[str]]:
    source, out = ShardSet(shards), {}
    for split in source.splits:
        out[split] = []
        for entry in source.shards(split):
            with open_shard(entry.url) as stream:
                out[split] += [decode_motion_sample(m).id for m in iter_samples(stream)]
    return out


@pytest.mark.timeout(120)
def test_takes_of_a_performance_share_a_split(shared_data, tmp_path):
    bandai = shared_data / "bvh" / "bandai_dataset1"
    if not (bandai / "data").is_dir():
        pytest.skip(f"{bandai} is absent")
    by_performance = defaultdict(list)
    for path in sorted((bandai / "data").glob("*.bvh")):
        by_performance[performance_of(path.stem)].append(path)
    # Performances with two or more takes, a few from each side of the split.
    multi = [p for p, files in by_performance.items() if len(files) > 1]
    chosen = [p for p in multi if held_out(p, 0.3)][:2] + [p for p in multi if not held_out(p, 0.3)][:2]
    source = tmp_path / "bvh"
    (source / "data").mkdir(parents=True)
    (source / "cfg").symlink_to(bandai / "cfg")
    for performance in chosen:
        for path in by_performance[performance]:
            for file in (path, path.with_suffix(".json")):
                (source / "data" / file.name).symlink_to(file)
    assert main(["--source", str(source), "--out", str(tmp_path / "shards"), "--val-fraction", "0.3",
                 "--max-bad-fraction", "0.5"]) == 0  # fmt: skip
    manifest = json.loads((tmp_path / "shards" / "manifest.json").read_text())
    total = manifest["counts"]["total"]
    assert total["read"] == sum(len(by_performance[p]) for p in chosen)
    assert total["read"] == total["written"] + sum(total["quarantined"].values())
    ids = _ids_per_split(tmp_path / "shards")
    performances = {split: {performance_of(i) for i in split_ids} for split, split_ids in ids.items()}
    assert set(ids) == {"train", "val"} and not performances["train"] & performances["val"]
    assert performances["val"] <= set(chosen[:2]) and performances["train"] <= set(chosen[2:])


def test_a_bad_fraction_is_refused(tmp_path, capsys):
    assert main(["--source", str(tmp_path), "--out", str(tmp_path / "o"), "--val-fraction", "1.5"]) == 2
    assert "--val-fraction must lie in (0, 1)" in capsys.readouterr().err
