"""Motion shards from a Bandai-style BVH folder with whole performances held out for validation.

    python -m data_pipelines.build_bvh_heldout --source ../shared/data/bvh/bandai_dataset1 \\
        --source ../shared/data/bvh/bandai_dataset2_part --out data/bandai/shards --val-fraction 0.15

A performance is one content x style pair (`dataset-1_bow_active_001` and `..._002` are takes of
the performance `bow_active`, in whichever dataset); all of its takes land in the same split, so the validation clips
show performances the tokenizer never saw, not other takes of them. A performance goes to `val`
when the SHA-256 of its name, read as a number in [0, 1), is below --val-fraction: the choice
does not depend on which other files the folder holds. Everything else (reader, checks,
quarantine, manifest) is build_motion_shards's.

Written as its own entry point because the generic builder puts a BVH folder into a single split.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import itertools
import json
import re
import sys
from collections import Counter
from pathlib import Path
from typing import Iterable, Iterator

from mgpt.data.records import MotionRecord, Rejected
from mgpt.data.shards import ShardBuildError, ShardBuildOptions, ShardRule, build_motion_shards

# "<dataset>_<content>_<style>_<take>", the take a number; sub-clip ids carry "#first_last".
_TAKE = re.compile(r"_\d+$")


def performance_of(motion_id: str) -> str:
    """`data/dataset-1_bow_active_001#0_40` -> `bow_active` (content_style, dataset prefix off)."""
    stem = Path(motion_id.split("#", 1)[0]).name
    stem = _TAKE.sub("", stem)
    _, _, rest = stem.partition("_")
    return rest or stem


def held_out(performance: str, val_fraction: float) -> bool:
    digest = hashlib.sha256(performance.encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "big") / 2**64 < val_fraction


def assign_splits(items: Iterable[MotionRecord | Rejected], val_fraction: float,
                  counts: Counter) -> Iterator[MotionRecord | Rejected]:  # fmt: skip
    for item in items:
        split = "val" if held_out(performance_of(item.id), val_fraction) else "train"
        if isinstance(item, MotionRecord):
            counts[split] += 1
        yield dataclasses.replace(item, split=split)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--source", required=True, action="append",
                   help="BVH folder (searched recursively) with Bandai JSON labels; repeatable")
    p.add_argument("--out", required=True, help="output folder of the shard set")
    p.add_argument("--val-fraction", type=float, default=0.15, help="share of performances held out (default 0.15)")
    p.add_argument("--rig", default="bandai_namco", help="joint map of the BVH rig (default bandai_namco)")
    p.add_argument("--min-frames", type=int, default=40, help="at 20 fps (default 40)")
    p.add_argument("--max-frames", type=int, default=600, help="at 20 fps (default 600: the long dances stay)")
    p.add_argument("--max-bad-fraction", type=float, default=0.05,
                   help="share of rejected inputs that fails the build (default 0.05)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--overwrite", action="store_true", help="replace an existing shard set in --out")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    from mgpt.data.sources import SourceConfigError, open_source

    if not 0.0 < args.val_fraction < 1.0:
        print("build_bvh_heldout: error: --val-fraction must lie in (0, 1)", file=sys.stderr)
        return 2
    try:
        sources = [open_source("bvh", path=path, rig=args.rig) for path in args.source]
        options = ShardBuildOptions(seed=args.seed, min_frames=args.min_frames, max_frames=args.max_frames,
                                    require_captions=True, max_bad_fraction=args.max_bad_fraction,
                                    shards_per_split=1, rule=ShardRule(), overwrite=args.overwrite)  # fmt: skip
        counts: Counter = Counter()
        info = {"kind": "bvh", "paths": [str(Path(p).resolve()) for p in args.source],
                "held_out": "content x style performances", "val_fraction": args.val_fraction,
                "options": json.loads(json.dumps(dataclasses.asdict(sources[0].options), default=str))}
        items = itertools.chain.from_iterable(sources)
        manifest = build_motion_shards(assign_splits(items, args.val_fraction, counts), args.out, options,
                                       source=info, command=["build_bvh_heldout.py", *argv])  # fmt: skip
    except (ShardBuildError, SourceConfigError) as exc:
        print(f"build_bvh_heldout: error: {exc}", file=sys.stderr)
        return 2
    if "val" not in manifest["splits"] or "train" not in manifest["splits"]:
        print(f"build_bvh_heldout: error: a split is empty ({dict(counts)}); change --val-fraction", file=sys.stderr)
        return 2
    total = manifest["counts"]["total"]
    per_split = ", ".join(f"{s}={v['samples']}" for s, v in manifest["splits"].items())
    print(f"build_bvh_heldout: read {total['read']}, wrote {total['written']}, "
          f"quarantined {sum(total['quarantined'].values())}; {per_split} -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
