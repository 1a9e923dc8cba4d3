"""Tiny token shards (random codes + captions) for the LM stage tests, written with the schema's
encoders and the deterministic tar writer, with each split's columns file as the builder writes
it (columns=False: a set built before columns files existed)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mgpt.data.records import Caption
from mgpt.data.schema import SCHEMA_VERSION, TokenMeta, TokenSample, encode_token_sample
from mgpt.data.shards import extra_entry, file_entry
from mgpt.data.tario import write_tar
from mgpt.data.token_columns import TokenColumns, columns_file
from mgpt.stages.token_data import TOKEN_KIND

CODEBOOK = 32
ACTIONS = ["walks forward", "jumps twice", "waves the right hand", "sits down", "turns around"]


def fake_token_sample(
    i: int, split: str, seed: int = 0, captioned: bool = True, codebook: int = CODEBOOK
) -> TokenSample:
    rng = np.random.default_rng([seed, i])
    frames = int(rng.integers(40, 100))
    codes = rng.integers(0, codebook, size=frames // 4).astype(np.int16)
    captions = []
    if captioned:
        action = ACTIONS[i % len(ACTIONS)]
        captions = [Caption(text=f"a person {action}"), Caption(text=f"someone {action} slowly")]
        if i % 3 == 0:  # a sub-clip caption: the second half of the motion
            captions.append(Caption(text=f"then the person {action}", start=frames / 40.0, end=frames / 20.0))
    meta = TokenMeta(
        id=f"{split}{i:04d}",
        source="fake",
        fps=20.0,
        skeleton="humanml3d",
        num_frames=frames,
        split=split,
        downsample=4,
    )
    return TokenSample(meta=meta, codes=codes, captions=captions)


def write_token_shards(
    out: Path,
    samples: dict[str, list[TokenSample]],
    codebook: int = CODEBOOK,
    shards_per_split: int = 2,
    columns: bool = True,
) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    splits, extras = {}, {}
    for split, items in samples.items():
        (out / split).mkdir()
        n = min(shards_per_split, len(items))
        shards = []
        for s in range(n):
            chunk = items[s * len(items) // n : (s + 1) * len(items) // n]
            rel = f"{split}/shard-{s:06d}.tar"
            write_tar(out / rel, (encode_token_sample(x) for x in chunk))
            shards.append({"path": rel, "samples": len(chunk), **file_entry(out, rel)})
        splits[split] = {"samples": len(items), "shards": shards}
        if columns:
            name = columns_file(split)
            TokenColumns.from_samples(items).write(out / name)
            extras[name] = extra_entry(out, name)
    manifest = {
        "kind": TOKEN_KIND,
        "schema_version": SCHEMA_VERSION,
        "splits": splits,
        "tokenizer": {"codebook_size": codebook, "frames_per_code": 4},
        **({"extras": extras} if columns else {}),
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return out


def tiny_token_set(out: Path, train: int = 12, val: int = 4, uncaptioned: int = 0) -> Path:
    samples = {
        "train": [fake_token_sample(i, "train") for i in range(train)]
        + [fake_token_sample(train + i, "train", captioned=False) for i in range(uncaptioned)],
        "val": [fake_token_sample(i, "val", seed=1) for i in range(val)],
    }
    return write_token_shards(out, samples)
