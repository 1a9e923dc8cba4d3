"""Code usage of every tokenizer of a sweep over one whole split (by default the training split).

    python -m data_pipelines.sweep_code_usage runs/sweeps/vqvae/<date> --shards data/bandai/shards

The validation pass counts the codes of the held-out clips only, which at K = 1,024 are too few
codes to use every entry even if usage were uniform; the training split is what the LM learns
from, so "every code used" is asked of it. For each run folder (config.yaml + run.json, as the
sweep report finds them) with a complete checkpoint, the newest checkpoint's tokenizer encodes
every motion of the split and `<run>/code_usage.json` records the counts; the sweep report shows
them. Runs without a checkpoint are listed and skipped.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from data_pipelines.sweep_report import SweepReportError, find_run_folders

USAGE_FILE = "code_usage.json"


def split_features(shards: Path, split: str) -> list[np.ndarray]:
    from mgpt.data.loader import ShardSet
    from mgpt.data.schema import decode_motion_sample
    from mgpt.data.tario import iter_samples, open_shard

    source = ShardSet(shards)
    if split not in source.splits:
        raise SweepReportError(f"{shards} has no split {split!r} (it has {', '.join(source.splits)})")
    features = []
    for entry in source.shards(split):
        with open_shard(entry.url) as stream:
            features += [decode_motion_sample(m).features for m in iter_samples(stream)]
    return features


def code_usage(run: Path, features: list[np.ndarray], batch_size: int = 16) -> dict:
    from mgpt.vq.checkpoint import load_tokenizer

    tokenizer = load_tokenizer(run)
    size = tokenizer.model.codebook_size
    counts = np.zeros(size, dtype=np.int64)
    usable = [f for f in features if len(f) >= tokenizer.frames_per_code]
    by_length = sorted(usable, key=len)  # similar lengths per batch: less padding
    for start in range(0, len(by_length), batch_size):
        for codes in tokenizer.encode_features(by_length[start : start + batch_size]):
            counts += np.bincount(codes, minlength=size)
    probs = counts / max(1, counts.sum())
    entropy = -float(sum(p * math.log(p) for p in probs if p > 0))
    return {
        "checkpoint": str(tokenizer.checkpoint),
        "motions": len(usable),
        "codes": int(counts.sum()),
        "codebook_size": size,
        "used_codes": int((counts > 0).sum()),
        "perplexity": math.exp(entropy),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("multirun_dir", type=Path, help="the folder of a Hydra multirun of stage=vqvae")
    parser.add_argument("--shards", type=Path, required=True, help="the motion shards the sweep trained on")
    parser.add_argument("--split", default="train", help="split to encode (default train)")
    args = parser.parse_args(argv)
    from mgpt.vq.checkpoint import TokenizerLoadError

    try:
        runs = find_run_folders(args.multirun_dir)
        features = split_features(args.shards, args.split)
        for run in runs:
            if not (run / "checkpoints").is_dir() or not any((run / "checkpoints").iterdir()):
                print(f"sweep_code_usage: {run}: no checkpoint, skipped")
                continue
            usage = {"split": args.split, "shards": str(args.shards.resolve()), **code_usage(run, features)}
            (run / USAGE_FILE).write_text(json.dumps(usage, indent=1) + "\n")
            print(
                f"sweep_code_usage: {run.name}: {usage['used_codes']}/{usage['codebook_size']} codes used over "
                f"{usage['codes']} codes of {args.split}"
            )
    except (SweepReportError, TokenizerLoadError) as exc:
        print(f"sweep_code_usage: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
