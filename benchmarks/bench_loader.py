"""The loaders the training stages really use vs an eager per-file folder loader.

    .venv/bin/python benchmarks/bench_loader.py                  # 10,000 procedural motions
    .venv/bin/python benchmarks/bench_loader.py --motions 500    # small run

Compared, each side by side with the same baseline in the same run:

- tokenizer: the tokenizer stage's window loader (`tokenizer_datamodule(...).train_dataloader`: the
  shard set opened and checked, the random-access index, random 64-frame windows, normalised),
  against the folder loader cutting the same kind of windows;
- evaluator: the evaluator stage's pair loader (`EvaluatorData(...).datamodule.train_dataloader`: whole
  captioned motions, normalised, captions encoded to word vectors), against the folder loader
  giving whole motions with a caption;
- stream: the streaming shard loader (`make_loader`), which the tokenizer stage trains from when
  `data.shards` is a URL (read here from the folder, whole motions).

Baseline ("folder"): at start-up, one np.load per motion and a parse of its caption file (caption
sub-clips become their own entries), everything held in memory; items are cut, normalised and
padded by the same collate function. The time to the first batch counts from building the data
module (shard checks included) or the folder dataset. Shards are built once beforehand (an
offline step; its time is printed but not compared). Both read from a warm page cache. Each
loader runs --repeats times, interleaved; the best first-batch time and steady rate are kept.

Last line: ``bench_loader: first_batch_speedup=X steady_ratio=Y shard_samples_per_s=Z
folder_samples_per_s=W eval_first_batch_speedup=.. eval_steady_ratio=.. stream_first_batch_speedup=..
stream_steady_ratio=..`` (the first four: the tokenizer stage's loader; speedup = folder time to
first batch / shard time; ratio = shard samples/s / folder samples/s).
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from mgpt.data.config import DataConfig
from mgpt.data.integrity import _VERIFIED
from mgpt.data.loader import ShardSet, make_loader
from mgpt.data.motion_batch import collate_examples
from mgpt.data.shards import ShardBuildOptions, build_motion_shards
from mgpt.evaluator.config import EvaluatorConfig
from mgpt.motion.normalizer import Normalizer
from mgpt.stages.evaluator_data import EvaluatorData
from mgpt.stages.vqvae_data import tokenizer_datamodule

FPS = 20.0
WINDOW = 64  # the tokenizer stage's window (stage=vqvae)


class EagerFolderDataset(Dataset):
    """Reads a HumanML3D-layout folder completely at construction, one file at a time."""

    def __init__(
        self,
        root: Path,
        split: str,
        min_frames: int = 40,
        max_frames: int = 196,
        seed: int = 0,
        window: int | None = None,
    ) -> None:
        self.normalizer = Normalizer.from_folder(root)
        self.max_frames = window or max_frames
        self.rng = np.random.default_rng(seed)
        self.items: list[tuple[str, np.ndarray, list[tuple[str, list[str]]]]] = []
        for motion_id in (root / f"{split}.txt").read_text().split():
            motion = np.load(root / "new_joint_vecs" / f"{motion_id}.npy", allow_pickle=False)
            whole: list[tuple[str, list[str]]] = []
            for line in (root / "texts" / f"{motion_id}.txt").read_text(encoding="utf-8").splitlines():
                parts = line.strip().split("#")
                if len(parts) < 4:
                    continue
                start = 0.0 if math.isnan(float(parts[2])) else float(parts[2])
                end = 0.0 if math.isnan(float(parts[3])) else float(parts[3])
                caption = (parts[0], parts[1].split(" "))
                if start == 0.0 and end == 0.0:
                    whole.append(caption)
                    continue
                clip = motion[int(start * FPS) : int(end * FPS)]
                if min_frames <= len(clip) < 200:
                    self.items.append((f"{motion_id}#{start}_{end}", clip, [caption]))
            if whole and min_frames <= len(motion) < 200:
                self.items.append((motion_id, motion, whole))

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict:
        motion_id, motion, captions = self.items[i]
        text, tokens = captions[int(self.rng.integers(len(captions)))]
        if len(motion) > self.max_frames:
            start = int(self.rng.integers(0, len(motion) - self.max_frames + 1))
            motion = motion[start : start + self.max_frames]
        return {
            "id": motion_id,
            "features": self.normalizer.normalize(motion).astype(np.float32),
            "caption": text,
            "tokens": tokens,
            "repeat": False,
        }


def write_synthetic_folder(root: Path, motions: int, seed: int = 0) -> None:
    """HumanML3D layout with random features (when the procedural generator is unavailable)."""
    rng = np.random.default_rng(seed)
    for sub in ("new_joint_vecs", "texts"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    ids = [f"{i:06d}" for i in range(motions)]
    for motion_id in ids:
        frames = int(rng.integers(40, 197))
        np.save(root / "new_joint_vecs" / f"{motion_id}.npy", rng.normal(size=(frames, 263)).astype(np.float32))
        lines = [f"a person walks forward number {k}#a/DET person/NOUN walk/VERB forward/ADV#0.0#0.0" for k in range(3)]
        (root / "texts" / f"{motion_id}.txt").write_text("\n".join(lines) + "\n")
    (root / "train.txt").write_text("\n".join(ids) + "\n")
    Normalizer(np.zeros(263), np.ones(263)).save(root)


def make_folder(root: Path, motions: int, kind: str) -> str:
    if (root / "train.txt").is_file():
        return f"{kind} (reused {root})"
    if kind == "procedural":
        from mgpt.data.procedural import ProceduralConfig, build_folder

        build_folder(ProceduralConfig(num_motions=motions, split_fractions=(1.0, 0.0, 0.0)), root, overwrite=True)
    else:
        write_synthetic_folder(root, motions)
    return kind


def measure(loader, steady_batches: int) -> tuple[float, float, int, float]:
    """(seconds to the first batch from `loader()` being called, steady samples/s, samples,
    steady samples per CPU second of this process: meaningful with --workers 0 only). Every run
    starts as a new training process would: no shard counted as already checked."""
    _VERIFIED.clear()
    start = time.perf_counter()
    it = iter(loader())
    first = next(it)
    first_s = time.perf_counter() - start
    samples, t0, cpu0 = 0, time.perf_counter(), time.process_time()
    for n, batch in enumerate(it):
        samples += len(batch["ids"])
        if n + 1 >= steady_batches:
            break
    steady = samples / max(time.perf_counter() - t0, 1e-9)
    per_cpu = samples / max(time.process_time() - cpu0, 1e-9)
    return first_s, steady, samples + len(first["ids"]), per_cpu


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="shard loader vs folder loader")
    p.add_argument("--motions", type=int, default=10_000)
    p.add_argument("--data", choices=("procedural", "synthetic"), default="procedural")
    p.add_argument("--work-dir", default=None, help="keep the folder and shards here (reused when present)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--workers", type=int, default=0, help="loader workers for both loaders")
    p.add_argument("--steady-batches", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3, help="interleaved runs of each loader; the best is kept")
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    work = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(prefix="bench_loader_"))
    folder_root, shards = work / f"{args.data}_{args.motions}", work / f"{args.data}_{args.motions}_shards"
    t = time.perf_counter()
    kind = make_folder(folder_root, args.motions, args.data)
    print(f"data: {kind}, {args.motions} motions, folder ready in {time.perf_counter() - t:.1f} s")
    if not (shards / "manifest.json").is_file():
        from mgpt.data.sources import open_source

        t = time.perf_counter()
        build_motion_shards(
            open_source("humanml3d", path=str(folder_root), split="train"), shards, ShardBuildOptions(overwrite=True)
        )
        print(f"shards built in {time.perf_counter() - t:.1f} s (offline, not compared)")

    data = DataConfig(
        shards=str(shards),
        train_split="train",
        val_split="train",
        batch_size=args.batch_size,
        num_workers=args.workers,
        window=WINDOW,
    )

    def folder(window: int | None):
        ds = EagerFolderDataset(folder_root, "train", window=window)
        return DataLoader(
            ds, batch_size=args.batch_size, shuffle=True, num_workers=args.workers, collate_fn=collate_examples
        )

    def tokenizer_loader():
        return tokenizer_datamodule(data, ShardSet(shards)).train_dataloader()

    def evaluator_loader():
        return EvaluatorData(replace(data, window=None), EvaluatorConfig()).datamodule.train_dataloader()

    def stream_loader():
        return make_loader(
            shards, "train", batch_size=args.batch_size, num_workers=args.workers, max_frames=196, rank=0, world_size=1
        )

    pairs = {
        "tokenizer": (tokenizer_loader, lambda: folder(WINDOW)),
        "evaluator": (evaluator_loader, lambda: folder(None)),
        "stream": (stream_loader, lambda: folder(None)),
    }
    results = {}
    for name, (shard_loader, folder_loader) in pairs.items():
        # Interleaved repeats, best of each: on a shared machine the best run is the least disturbed.
        runs: dict[str, list[tuple[float, float, int, float]]] = {"shard": [], "folder": []}
        for _ in range(args.repeats):
            runs["shard"].append(measure(shard_loader, args.steady_batches))
            runs["folder"].append(measure(folder_loader, args.steady_batches))
        shard_first, folder_first = (min(r[0] for r in runs[k]) for k in ("shard", "folder"))
        shard_rate, folder_rate = (max(r[1] for r in runs[k]) for k in ("shard", "folder"))
        print(
            f"{name:9s}: stage loader first batch {shard_first * 1e3:8.1f} ms, steady {shard_rate:7.0f} samples/s | "
            f"folder loader first batch {folder_first * 1e3:8.1f} ms, steady {folder_rate:7.0f} samples/s"
        )
        results[name] = (folder_first / shard_first, shard_rate / folder_rate, shard_rate, folder_rate)
    if not args.work_dir:
        shutil.rmtree(work, ignore_errors=True)
    speedup, ratio, shard_rate, folder_rate = results["tokenizer"]
    parts = [
        f"first_batch_speedup={speedup:.1f}",
        f"steady_ratio={ratio:.2f}",
        f"shard_samples_per_s={shard_rate:.0f}",
        f"folder_samples_per_s={folder_rate:.0f}",
    ]
    for name, prefix in (("evaluator", "eval"), ("stream", "stream")):
        speedup, ratio, _, _ = results[name]
        parts += [f"{prefix}_first_batch_speedup={speedup:.1f}", f"{prefix}_steady_ratio={ratio:.2f}"]
    print(f"load_average={os.getloadavg()[0]:.2f} workers={args.workers} batch={args.batch_size}")
    print("bench_loader: " + " ".join(parts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
