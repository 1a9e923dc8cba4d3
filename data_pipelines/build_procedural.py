"""Build the built-in procedural dataset in the HumanML3D folder layout.

  python -m data_pipelines.build_procedural --out data/procedural/raw --num-motions 1000 --seed 0

Writes new_joint_vecs/, new_joints/, texts/, Mean.npy, Std.npy, the split lists,
procedural_meta.jsonl (family and parameters of every motion) and manifest.json. The same
settings give byte-identical files. Bad settings print one message and exit with status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from mgpt.data.procedural import (
    FAMILY_NAMES,
    ProceduralBuildError,
    ProceduralConfig,
    ProceduralConfigError,
    build_folder,
)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    defaults = ProceduralConfig()
    parser = argparse.ArgumentParser(
        prog="python -m data_pipelines.build_procedural", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--out", required=True, help="output folder (HumanML3D layout)")
    parser.add_argument("--num-motions", type=int, default=defaults.num_motions)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument(
        "--composite-fraction",
        type=float,
        default=defaults.composite_fraction,
        help="share of motions made of two actions in sequence",
    )
    parser.add_argument("--families", nargs="+", choices=FAMILY_NAMES, help="only these action families")
    parser.add_argument("--workers", type=int, default=0, help="processes (0 = one per CPU core, at most 8)")
    parser.add_argument("--overwrite", action="store_true", help="replace a previous build in --out")
    return parser.parse_args(argv)


def _usable_cores() -> int:
    # The cores this process may run on (a container or taskset can allow fewer than cpu_count).
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    workers = args.workers or min(8, _usable_cores())
    cfg = ProceduralConfig(
        num_motions=args.num_motions,
        seed=args.seed,
        composite_fraction=args.composite_fraction,
        families=args.families,
        workers=workers,
    )
    start = time.perf_counter()
    try:
        manifest = build_folder(cfg, args.out, overwrite=args.overwrite)
    except (ProceduralConfigError, ProceduralBuildError) as err:
        print(f"build_procedural: {err}", file=sys.stderr)
        return 2
    counts = manifest["counts"]
    print(
        f"wrote {counts['motions']} motions, {counts['captions']} captions, {counts['frames']} frames to {args.out} "
        f"in {time.perf_counter() - start:.1f} s; splits {counts['splits']}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
