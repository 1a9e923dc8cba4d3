"""Rebuild HumanML3D (or any AMASS subset) from raw AMASS SMPL-H sequences.

  python -m data_pipelines.build_humanml3d --amass AMASS/ --body-models body_models/ \\
      --index index.csv [--texts texts/] --out HumanML3D/ [--workers N] [--to-shards]

Without --index, every .npz under --amass becomes a motion, sequences longer than
--window-seconds (default 9.6 s) cut into windows `<id>@<start frame>` every --stride-seconds
(--no-window keeps them whole), captioned from --captions (CSV or JSON, e.g. KIT-ML's
annotations.json). A second run skips what is done and verified. Errors in the inputs (missing
body model, bad index) print one message and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mgpt.data.amass import AmassError, BuildConfig, build
from mgpt.data.amass.engine import SIDECAR_DIR
from mgpt.data.sources.windows import DEFAULT_WINDOW_SECONDS


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m data_pipelines.build_humanml3d", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--amass", required=True, help="AMASS root: <amass>/<SubDataset>/<subject>/<name>_poses.npz")
    parser.add_argument("--body-models", required=True, help="folder holding smplh/{male,female,neutral}/model.npz")
    parser.add_argument("--out", required=True, help="output folder (HumanML3D layout)")
    parser.add_argument("--index", help="HumanML3D index.csv; omit to build every sequence of --amass")
    parser.add_argument("--texts", help="HumanML3D texts/ folder (<id>.txt caption files)")
    parser.add_argument("--splits", help="folder with train/val/test/all/train_val.txt (default: next to --index)")
    parser.add_argument("--humanact12", help="folder of HumanAct12 joint arrays (<name>.npy, 20 fps, Y up)")
    parser.add_argument(
        "--workers", type=int, default=BuildConfig.workers, help="parallel processes (one input file each)"
    )
    parser.add_argument("--no-mirror", action="store_true", help="do not write the mirrored M<id> copies")
    parser.add_argument(
        "--min-frames", type=int, default=BuildConfig.min_frames, help="report motions shorter than this"
    )
    parser.add_argument(
        "--max-frames", type=int, default=BuildConfig.max_frames, help="report motions longer than this"
    )
    parser.add_argument(
        "--window-seconds",
        type=float,
        help=f"own subsets: cut sequences into windows of this length (default {DEFAULT_WINDOW_SECONDS} s)",
    )
    parser.add_argument("--no-window", action="store_true", help="own subsets: keep every sequence whole")
    parser.add_argument("--stride-seconds", type=float, help="own subsets: hop between windows (default: window)")
    parser.add_argument("--captions", help="own subsets: CSV (path,text[,start,end]) or JSON captions")
    parser.add_argument("--to-shards", action="store_true", help="then build motion shards from the folder")
    parser.add_argument("--shards-out", help="shard folder for --to-shards (default: <out>/shards)")
    return parser.parse_args(argv)


def _window_seconds(args: argparse.Namespace) -> float | None:
    """Own subsets are cut into windows unless --no-window; index builds keep the index's cuts."""
    if args.no_window or args.index:
        return args.window_seconds if args.index else None
    return args.window_seconds if args.window_seconds is not None else DEFAULT_WINDOW_SECONDS


def config_from_args(args: argparse.Namespace) -> BuildConfig:
    return BuildConfig(
        amass=args.amass,
        body_models=args.body_models,
        out=args.out,
        index=args.index,
        texts=args.texts,
        splits=args.splits,
        humanact12=args.humanact12,
        workers=args.workers,
        mirror=not args.no_mirror,
        min_frames=args.min_frames,
        max_frames=args.max_frames,
        window_seconds=_window_seconds(args),
        stride_seconds=args.stride_seconds,
        captions=args.captions,
    )


def build_shards(folder: str, shards_out: str) -> int:
    """Hand the built folder to the motion-shard builder as a downloaded HumanML3D folder.

    The split files in the folder are the official ones and may list ids this build did not
    make (those are counted in build_report); the shard builder gets copies filtered to the
    built ids, so its quarantine holds only motions that are really bad.
    """
    from data_pipelines import build_motion_shards

    root = Path(folder)
    built = {p.stem for p in (root / "new_joint_vecs").glob("*.npy")}
    filtered = root / SIDECAR_DIR / "splits"
    splits = []
    for name in ("train", "val", "test"):
        if (root / f"{name}.txt").is_file():
            filtered.mkdir(parents=True, exist_ok=True)
            ids = [
                i.strip() for i in (root / f"{name}.txt").read_text(encoding="utf-8").splitlines() if i.strip() in built
            ]
            (filtered / f"{name}.txt").write_text("".join(f"{i}\n" for i in ids), encoding="utf-8")
            splits.append(name)
    argv = ["--kind", "humanml3d", "--source", folder, "--out", shards_out]
    if splits:
        argv += ["--option", f"split={json.dumps(splits)}", "--option", f"splits_dir={json.dumps(str(filtered))}"]
    return build_motion_shards.main(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        report = build(config_from_args(args))
        totals = report.totals()
        print(
            f"read {totals['read']} clips: {totals['written']} written "
            f"({totals['resumed']} verified from an earlier run), "
            f"rejected {totals['rejected'] or 0}; report in {Path(args.out) / 'build_report.md'}"
        )
        if args.to_shards:
            return build_shards(args.out, args.shards_out or str(Path(args.out) / "shards"))
    except AmassError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
