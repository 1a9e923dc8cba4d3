"""Tiny fake MotionRecords and shard sets for the shard writer and loader tests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mgpt.data.records import Caption, MotionRecord
from mgpt.data.schema import decode_json, decode_npy
from mgpt.data.shards import ShardBuildOptions, build_motion_shards
from mgpt.data.tario import iter_shard

DIM = 263  # humanml3d features, so the writer's feature-size check applies
FPS = 20.0


def fake_record(
    i: int, frames: int, split: str = "train", seed: int = 0, captions: list[Caption] | None = None
) -> MotionRecord:
    rng = np.random.default_rng([seed, i])
    feats = (rng.normal(size=(frames, DIM)) * 0.5 + 3.0 * (i % 7)).astype(np.float32)
    caps = (
        captions
        if captions is not None
        else [
            Caption(text=f"a person walks to the left {i}", tokens=["a/DET", "person/NOUN", "left/ADJ"]),
            Caption(text=f"someone strolls {i}", tokens=["someone/PRON"]),
        ]
    )
    return MotionRecord(
        id=f"{i:06d}", source="fake", fps=FPS, skeleton="humanml3d", features=feats, captions=caps, split=split
    )


def fake_records(
    n: int, split_of=lambda i: "train", frames_of=lambda i: 12 + (i * 7) % 29, seed: int = 0
) -> list[MotionRecord]:
    return [fake_record(i, frames_of(i), split_of(i), seed) for i in range(n)]


def small_options(**overrides) -> ShardBuildOptions:
    base = {"min_frames": 8, "max_frames": 64, "max_bad_fraction": 1.0}
    return ShardBuildOptions(**{**base, **overrides})


def build(out: Path, records, **overrides) -> dict:
    return build_motion_shards(records, out, small_options(**overrides), source={"kind": "fake"}, command=["test"])


def read_samples(out: Path) -> dict[str, dict]:
    """Every written sample by id: meta, captions, frame count."""
    manifest = json.loads((out / "manifest.json").read_text())
    samples = {}
    for split in manifest["splits"].values():
        for shard in split["shards"]:
            for sample in iter_shard(str(out / shard["path"])):
                meta = decode_json(sample["meta.json"])
                samples[meta["id"]] = {
                    "meta": meta,
                    "captions": decode_json(sample["captions.json"]),
                    "frames": decode_npy(sample["features.npy"]).shape[0],
                }
    return samples
