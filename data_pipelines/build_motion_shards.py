"""Build motion shards from any raw source: one command, every reader.

    python data_pipelines/build_motion_shards.py --kind humanml3d --source /data/HumanML3D \\
        --out data/humanml3d/shards --option 'split=["train","val","test"]' --mirror

Writes <out>/<split>/shard-XXXXXX.tar, <out>/manifest.json, <out>/Mean.npy + Std.npy (train
split) and <out>/quarantine.jsonl (see mgpt/data/shards.py for the layout and the shard-count
rule). Exit code 2 with a one-line reason when the options or the input are unusable, including
when more than --max-bad-fraction of the inputs are rejected.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from mgpt.data.shards import ShardBuildError, ShardBuildOptions, ShardRule, build_motion_shards

# Shortest / longest motion kept, per skeleton (HumanML3D's loader keeps 40..199 frames at 20 fps,
# KIT-ML's 24..199 at 12.5 fps).
FRAME_LIMITS = {"humanml3d": (40, 199), "kit": (24, 199)}
_KIT_KINDS = {"kit", "kitml_json"}


def _option_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_reader_options(pairs: list[str]) -> dict[str, Any]:
    """['key=value', ...] -> {key: value}, values parsed as JSON when they are JSON."""
    options: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ShardBuildError(f"--option takes KEY=VALUE, got {pair!r}")
        options[key.strip()] = _option_value(value)
    return options


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--kind", required=True, help="source kind: humanml3d, kit, kitml_json, joints, bvh")
    p.add_argument("--source", required=True, help="path of the raw source")
    p.add_argument("--out", required=True, help="output folder of the shard set")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="reader option (repeatable); VALUE is parsed as JSON when it is JSON")
    p.add_argument("--seed", type=int, default=0, help="seed of the shuffle of samples across shards")
    p.add_argument("--mirror", action="store_true", help="add mirrored M<id> copies the source lacks")
    p.add_argument("--min-frames", type=int, default=None, help="default: 40 (humanml3d), 24 (kit)")
    p.add_argument("--max-frames", type=int, default=None, help="default: 199")
    p.add_argument("--require-captions", action="store_true", help="quarantine motions without captions")
    p.add_argument("--max-bad-fraction", type=float, default=0.05)
    p.add_argument("--shards-per-split", type=int, default=None, help="override the shard-count rule")
    p.add_argument("--world-size", type=int, default=64, help="ranks the shard-count rule plans for")
    p.add_argument("--workers-per-rank", type=int, default=4, help="loader workers the rule plans for")
    p.add_argument("--default-split", default="train", help="split of records whose source gives none")
    p.add_argument("--overwrite", action="store_true", help="replace an existing shard set in --out")
    return p


def resolve_options(args: argparse.Namespace) -> ShardBuildOptions:
    skeleton = "kit" if args.kind in _KIT_KINDS else "humanml3d"
    min_default, max_default = FRAME_LIMITS[skeleton]
    if args.shards_per_split is not None and args.shards_per_split < 1:
        raise ShardBuildError("--shards-per-split must be at least 1")
    if not 0.0 <= args.max_bad_fraction <= 1.0:
        raise ShardBuildError("--max-bad-fraction must lie in [0, 1]")
    return ShardBuildOptions(
        seed=args.seed,
        min_frames=args.min_frames if args.min_frames is not None else min_default,
        max_frames=args.max_frames if args.max_frames is not None else max_default,
        require_captions=args.require_captions,
        mirror=args.mirror,
        max_bad_fraction=args.max_bad_fraction,
        shards_per_split=args.shards_per_split,
        rule=ShardRule(world_size=args.world_size, workers_per_rank=args.workers_per_rank),
        default_split=args.default_split,
        overwrite=args.overwrite,
    )


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    from mgpt.data.sources import SourceConfigError, open_source

    try:
        options = resolve_options(args)
        reader_options = parse_reader_options(args.option)
        source = open_source(args.kind, path=args.source, **reader_options)
        source_info = {"kind": args.kind, "path": str(Path(args.source).resolve()),
                       "options": json.loads(json.dumps(dataclasses.asdict(source.options), default=str))}
        manifest = build_motion_shards(source, args.out, options, source=source_info,
                                       command=["build_motion_shards.py", *argv])
    except (ShardBuildError, SourceConfigError) as exc:
        print(f"build_motion_shards: error: {exc}", file=sys.stderr)
        return 2
    total = manifest["counts"]["total"]
    bad = sum(total["quarantined"].values())
    per_split = ", ".join(f"{s}={v['samples']} in {len(v['shards'])} shards" for s, v in manifest["splits"].items())
    print(f"build_motion_shards: read {total['read']}, wrote {total['written']} (+{total['mirrors_added']} mirrors), "
          f"quarantined {bad}; {per_split} -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
