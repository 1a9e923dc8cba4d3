"""What the shard integrity checks cost, next to reading the data: SHA-256 of every shard, the full
check of `mgpt verify` (hash, index, sample counts), one pass decoding every sample the way the
streaming loader does (memory-mapped shard, header walk, npy and JSON decode; no hashing), and one
epoch of the streaming loader (whole motions, batches of 32, normalised) with the first-read
check (as a fresh process does it) and without it.

    .venv/bin/python benchmarks/bench_verify.py --shards /tmp/xs        # an existing shard set
    .venv/bin/python benchmarks/bench_verify.py --motions 1000          # builds the quickstart-size set

All three read a warm page cache (one untimed pass first); each runs --repeats times, interleaved,
and the best time of each is kept (the least disturbed runs on a shared machine).

Last line: ``bench_verify: shard_mb=M sha256_s=A verify_s=B decode_s=C sha256_mb_per_s=R
sha256_vs_decode=A/C epoch_checked_s=E epoch_unchecked_s=U``.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from mgpt.data import integrity
from mgpt.data.integrity import verify_shard_set
from mgpt.data.loader import ShardSet, make_loader
from mgpt.data.schema import decode_motion_sample
from mgpt.data.tario import iter_shard
from mgpt.hashing import sha256_file


def _shard_files(shard_set: ShardSet) -> list[Path]:
    return [Path(e.url) for split in shard_set.splits for e in shard_set.shards(split)]


def hash_all(files: list[Path]) -> None:
    for path in files:
        sha256_file(path)


def decode_all(shard_set: ShardSet) -> int:
    count = 0
    for split in shard_set.splits:
        for entry in shard_set.shards(split):
            for raw in iter_shard(entry.url):  # no sha256 given: decoding only
                decode_motion_sample(raw)
                count += 1
    return count


def loader_epoch(shard_set: ShardSet, checked: bool) -> None:
    """One epoch of every split through the streaming loader, in this process."""
    integrity._VERIFIED.clear()  # each run reads the shards as a fresh process would
    for split in shard_set.splits:
        loader = make_loader(shard_set, split, batch_size=32, shuffle=False, rank=0, world_size=1)
        if not checked:
            loader.dataset.shards = [dataclasses.replace(e, sha256=None) for e in loader.dataset.shards]
        for _ in loader:
            pass


def _build(motions: int, work: Path) -> Path:
    from data_pipelines.build_motion_shards import main as build_shards
    from mgpt.data.procedural import ProceduralConfig, build_folder

    build_folder(ProceduralConfig(num_motions=motions, seed=0), work / "raw")
    if build_shards(["--kind", "humanml3d", "--source", str(work / "raw"), "--out", str(work / "shards")]) != 0:
        raise SystemExit("building the shards failed")
    return work / "shards"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--shards", type=Path, help="an existing motion shard set (default: build one)")
    p.add_argument("--motions", type=int, default=1000, help="procedural motions to build when --shards is not given")
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = args.shards or _build(args.motions, Path(tmp))
        shard_set = ShardSet(root)
        files = _shard_files(shard_set)
        megabytes = sum(f.stat().st_size for f in files) / 1e6
        hash_all(files)  # warm the page cache
        runs = {
            "sha256": lambda: hash_all(files),
            "verify": lambda: verify_shard_set(root),
            "decode": lambda: decode_all(shard_set),
            "checked": lambda: loader_epoch(shard_set, True),
            "unchecked": lambda: loader_epoch(shard_set, False),
        }
        best = dict.fromkeys(runs, float("inf"))
        samples = 0
        for _ in range(args.repeats):
            for name, work in runs.items():
                started = time.perf_counter()
                result = work()
                best[name] = min(best[name], time.perf_counter() - started)
                if name == "decode":
                    samples = result
        print(
            f"{len(files)} shards, {samples} samples, {megabytes:.1f} MB; best of {args.repeats}: "
            f"sha256 {best['sha256']:.3f} s, verify {best['verify']:.3f} s, decode {best['decode']:.3f} s, "
            f"loader epoch {best['checked']:.3f} s checked / {best['unchecked']:.3f} s unchecked"
        )
        print(
            f"bench_verify: shard_mb={megabytes:.1f} sha256_s={best['sha256']:.3f} verify_s={best['verify']:.3f} "
            f"decode_s={best['decode']:.3f} sha256_mb_per_s={megabytes / best['sha256']:.0f} "
            f"sha256_vs_decode={best['sha256'] / best['decode']:.2f} epoch_checked_s={best['checked']:.3f} "
            f"epoch_unchecked_s={best['unchecked']:.3f}"
        )


if __name__ == "__main__":
    main()
