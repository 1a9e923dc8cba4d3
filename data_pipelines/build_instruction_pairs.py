"""Build instruction-pair shards from token shards (templates filled offline, deterministically).

    python data_pipelines/build_instruction_pairs.py --tokens data/humanml3d/tokens \\
        --out data/humanml3d/pairs --seed 0 --draws-per-motion 8 [--tasks t2m m2t] [--splits train val]

Each motion gives --draws-per-motion pairs: a task among those it can serve, a train template and
a caption, drawn from (seed, motion id, draw). The same inputs give byte-identical shards. Train
with them by `mgpt-train stage=instruct instruct.pairs=<out> ...`. Exit code 2 with a one-line
reason when the input is unusable.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

from mgpt.stages.pair_shards import build_pairs, write_pair_shards
from mgpt.stages.token_data import TOKEN_KIND, TokenDataError, codebook_size_of, load_token_split, read_manifest


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--tokens", required=True, help="token-shard folder (manifest.json + split folders)")
    p.add_argument("--out", required=True, help="output folder of the pair shards (must not hold a shard set)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--draws-per-motion", type=int, default=4, help="pairs per motion and split")
    p.add_argument("--tasks", nargs="+", default=None, help="restrict to these tasks (default: every task)")
    p.add_argument("--splits", nargs="+", default=None, help="default: every split of the token shards")
    p.add_argument(
        "--codebook-size",
        type=int,
        default=None,
        help="codes per motion token set; default: what the token manifest records",
    )
    p.add_argument("--shards-per-split", type=int, default=None, help="override the shard-count rule")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        manifest = read_manifest(args.tokens, TOKEN_KIND)
        codebook_size = args.codebook_size or codebook_size_of(manifest)
        if codebook_size is None:
            raise TokenDataError(f"{args.tokens}/manifest.json records no codebook size; pass --codebook-size")
        splits = args.splits or sorted(manifest.get("splits", {}))
        pairs = {
            split: build_pairs(
                load_token_split(args.tokens, split), codebook_size, args.seed, args.draws_per_motion, args.tasks
            )
            for split in splits
        }
        token_manifest = (Path(args.tokens) / "manifest.json").read_bytes()
        provenance = {
            "source": {"tokens": str(args.tokens), "manifest_sha256": hashlib.sha256(token_manifest).hexdigest()},
            "draws_per_motion": args.draws_per_motion,
            "tasks": args.tasks,
            "codebook_size": codebook_size,
            "command": ["build_instruction_pairs.py", *(argv if argv is not None else sys.argv[1:])],
        }
        result = write_pair_shards(
            pairs, args.out, seed=args.seed, shards_per_split=args.shards_per_split, provenance=provenance
        )
    except (TokenDataError, ValueError) as err:
        print(f"build_instruction_pairs: {err}", file=sys.stderr)
        return 2
    for split, info in result["splits"].items():
        print(f"{split}: {info['samples']} pairs in {len(info['shards'])} shard(s); by task {info['tasks']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
