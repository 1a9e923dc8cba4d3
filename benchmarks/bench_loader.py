"""The loaders the training stages really use vs an eager per-file folder loader.

    .venv/bin/python benchmarks/bench_loader.py                  # 10,000 procedural motions
    .venv/bin/python benchmarks/bench_loader.py --motions 500    # small run

Stage loaders, each against the same two baselines in the same run:

- tokenizer: the tokenizer stage's window loader (`tokenizer_datamodule(...).train_dataloader`: the
  shard set opened and checked, the random-access index, random 64-frame windows, normalised),
  against the folder loader cutting the same kind of windows;
- evaluator: the evaluator stage's pair loader (`EvaluatorData(...).datamodule.train_dataloader`: whole
  captioned motions, normalised, captions encoded to word ids and POS one-hots), against the folder
  loader giving whole motions with a caption, encoded by the same function (`encode_captions`,
  with a vocabulary learned from the folder's captions at start-up);
- stream: the streaming shard loader (`make_loader`), which the tokenizer stage trains from when
  `data.shards` is a URL (read here from the folder, whole motions);
- pretrain, instruct: the LM stages' train loaders (the pre-training mixture and the instruction
  templates filled from token shards, batch 32 as in the quickstart), against a per-file folder
  of codes and captions; see benchmarks/token_loaders.py for how their data is built and what
  their baselines do.

Loader workers: the stages' default (`data.num_workers` automatic, mgpt.data.config.loader_workers:
none on a machine of 2 CPUs) unless --workers gives a count; every loader, baselines included,
runs with the same count, printed with the result.

Baselines. Both read the HumanML3D-layout folder at start-up, one np.load per motion and a parse
of its caption file (caption sub-clips become their own entries), hold everything in memory and
normalise each item in __getitem__:
- "eager" (the issue's eager per-file loader, the headline ratios): batches padded the way motion
  loaders commonly do it, each item made a tensor of its own and copied into a zero batch one at
  a time (`per_item_collate`);
- "same_collate": batches made by our own `collate_examples`, so the comparison isolates the
  reads. Reported as `*_steady_ratio_same_collate` and never left out: a loader that keeps every
  motion in memory and shares our collate is the bound a reader from disk can at best approach.

Each loader is timed as a training process meets it, after a collection (nothing of the loaders
timed before it left for the collector): the first batch (counted from building the data module,
shard checks and the evaluator's caption summary included, the LM stages' token shards read and
their dataset built, or the folder dataset), then a first pass over the data (12,872 samples
here: every sample read, checked and decoded for the first time in the process), then `--steady-batches` batches more: the steady state, which is
what every later epoch of a training costs (the stages' samplers are endless, so loader workers
and what they checked live on across epochs). Shards are built once beforehand, as
data_pipelines/build_motion_shards.py builds them (with the evaluator's caption summary); that
time is printed, not compared (a --work-dir whose shards were built before the caption summary
existed: pass --rebuild-shards). Both read from a warm page cache. Each loader runs --repeats times,
interleaved; the best first-batch time and rates are kept.

Last line: ``bench_loader: first_batch_speedup=X steady_ratio=Y steady_ratio_same_collate=Z
first_pass_ratio=.. shard_samples_per_s=.. folder_samples_per_s=.. eval_... stream_... pretrain_...
instruct_...`` (the unprefixed fields: the tokenizer stage's loader; speedup = eager time to first
batch / stage time; ratio = stage samples/s / baseline samples/s, steady or over the first pass;
pretrain_samples_per_s / instruct_samples_per_s: the LM stage loaders' steady rates).
"""

from __future__ import annotations

import argparse
import gc
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from token_loaders import LM_BATCH, build_tokens, lm_loaders
from torch.utils.data import DataLoader, Dataset

from mgpt.data.config import DataConfig, loader_workers, usable_cpus
from mgpt.data.integrity import _VERIFIED
from mgpt.data.loader import ShardSet, make_loader
from mgpt.data.motion_batch import collate_examples
from mgpt.data.shards import ShardBuildOptions, build_motion_shards
from mgpt.evaluator.config import EvaluatorConfig
from mgpt.evaluator.words import WordVocabulary, encode_captions
from mgpt.motion.normalizer import Normalizer
from mgpt.stages.evaluator_captions import learned_vocabulary, write_evaluator_captions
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


def per_item_collate(examples: list[dict]) -> dict:
    """The eager loader's collate, the way motion loaders commonly pad: each (already normalised)
    item becomes a tensor of its own and is copied into a zero batch, one item at a time."""
    tensors = [torch.tensor(e["features"], dtype=torch.float32) for e in examples]
    lengths = torch.tensor([len(t) for t in tensors])
    features = torch.zeros(len(tensors), int(lengths.max()), tensors[0].shape[1])
    for row, t in enumerate(tensors):
        features[row, : len(t)] = t
    return {
        "features": features,
        "lengths": lengths,
        "mask": torch.arange(features.shape[1])[None, :] < lengths[:, None],
        "captions": [e["caption"] for e in examples],
        "tokens": [e["tokens"] for e in examples],
        "ids": [e["id"] for e in examples],
    }


@dataclass
class WithCaptions:
    """A collate plus the evaluator's caption encoding (word ids, POS one-hots, lengths)."""

    collate: Callable[[list[dict]], dict]
    vocab: WordVocabulary

    def __call__(self, examples: list[dict]) -> dict:
        batch = self.collate(examples)
        encoded = encode_captions(batch["tokens"], self.vocab)
        return {
            **batch,
            "word_ids": encoded.word_ids,
            "pos_onehot": encoded.pos_onehot,
            "text_lengths": encoded.lengths,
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


@dataclass
class Reading:
    first_s: float  # from `loader()` being called to the first batch in hand
    first_pass: float  # samples/s over the first pass through the data (every sample read for the first time)
    steady: float  # samples/s after that pass: what the rest of a many-epoch training sees


def endless(loader) -> Iterator:
    """A finite DataLoader's epochs one after another (the stage loaders are endless already)."""
    while True:
        yield from loader


def batch_len(batch: dict) -> int:
    return len(batch["ids"] if "ids" in batch else batch["input_ids"])


def rate(it: Iterator, samples: int) -> float:
    done, t0 = 0, time.perf_counter()
    while done < samples:
        done += batch_len(next(it))
    return done / max(time.perf_counter() - t0, 1e-9)


def measure(loader, pass_samples: int, steady_batches: int, batch: int) -> Reading:
    """Every run starts as a new training process would: no shard or sample counted as checked,
    and nothing of the loaders timed before it left for the collector to walk or free."""
    _VERIFIED.clear()
    gc.collect()
    start = time.perf_counter()
    it = endless(loader())
    first = next(it)
    first_s = time.perf_counter() - start
    first_pass = rate(it, pass_samples - batch_len(first))
    return Reading(first_s, first_pass, rate(it, steady_batches * batch))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="shard loader vs folder loader")
    p.add_argument("--motions", type=int, default=10_000)
    p.add_argument("--data", choices=("procedural", "synthetic"), default="procedural")
    p.add_argument("--work-dir", default=None, help="keep the folder and shards here (reused when present)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--workers", type=int, default=None, help="loader workers of every loader (default: the stages')")
    p.add_argument("--steady-batches", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3, help="interleaved runs of each loader; the best is kept")
    p.add_argument("--rebuild-shards", action="store_true", help="rebuild the shards even when present")
    p.add_argument(
        "--stages", default="tokenizer,evaluator,stream,pretrain,instruct", help="which stage loaders to compare"
    )
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    work = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(prefix="bench_loader_"))
    folder_root, shards = work / f"{args.data}_{args.motions}", work / f"{args.data}_{args.motions}_shards"
    t = time.perf_counter()
    kind = make_folder(folder_root, args.motions, args.data)
    print(f"data: {kind}, {args.motions} motions, folder ready in {time.perf_counter() - t:.1f} s")
    if not (shards / "manifest.json").is_file() or args.rebuild_shards:
        from mgpt.data.sources import open_source

        t = time.perf_counter()
        build_motion_shards(
            open_source("humanml3d", path=str(folder_root), split="train"),
            shards,
            ShardBuildOptions(overwrite=True),
            extras=write_evaluator_captions,  # as data_pipelines/build_motion_shards.py builds
        )
        print(f"shards built in {time.perf_counter() - t:.1f} s (offline, not compared)")

    data = DataConfig(
        shards=str(shards),
        train_split="train",
        val_split="train",
        batch_size=args.batch_size,
        num_workers=args.workers,  # None: the stages' automatic count
        window=WINDOW,
    )

    workers = loader_workers(args.workers)

    def folder(window: int | None, collate, captions: bool = False):
        ds = EagerFolderDataset(folder_root, "train", window=window)
        if captions:  # the evaluator's batches: captions encoded as the stage's collate does
            collate = WithCaptions(collate, learned_vocabulary(t for _, _, caps in ds.items for _, t in caps))
        return DataLoader(ds, batch_size=args.batch_size, shuffle=True, num_workers=workers, collate_fn=collate)

    def tokenizer_loader():
        return tokenizer_datamodule(data, ShardSet(shards)).train_dataloader()

    def evaluator_loader():
        return EvaluatorData(replace(data, window=None), EvaluatorConfig()).datamodule.train_dataloader()

    def stream_loader():
        return make_loader(
            shards, "train", batch_size=args.batch_size, num_workers=workers, max_frames=196, rank=0, world_size=1
        )

    stage_loaders = {
        "tokenizer": (tokenizer_loader, WINDOW),
        "evaluator": (evaluator_loader, None),
        "stream": (stream_loader, None),
    }
    pass_samples = ShardSet(shards).manifest["splits"]["train"]["samples"]
    results: dict[str, dict[str, Reading]] = {}
    stages = args.stages.split(",")
    if {"pretrain", "instruct"} & set(stages):
        t = time.perf_counter()
        tokens = build_tokens(shards, work)
        print(f"token shards ready in {time.perf_counter() - t:.1f} s (offline, not compared)")
    for name in stages:
        if name in ("pretrain", "instruct"):
            loaders, lm_workers = lm_loaders(name, tokens, work / "token_folder", args.workers)
            assert lm_workers == workers, (lm_workers, workers)
        else:
            shard_loader, window = stage_loaders[name]
            loaders = {
                "stage": shard_loader,
                "eager": lambda w=window, c=name == "evaluator": folder(w, per_item_collate, c),
                "same_collate": lambda w=window, c=name == "evaluator": folder(w, collate_examples, c),
            }
        # Interleaved repeats, best of each: on a shared machine the best run is the least disturbed.
        runs: dict[str, list[Reading]] = {k: [] for k in loaders}
        for _ in range(args.repeats):
            for kind, make in loaders.items():
                runs[kind].append(measure(make, pass_samples, args.steady_batches, args.batch_size))
        best = {
            kind: Reading(min(r.first_s for r in rs), max(r.first_pass for r in rs), max(r.steady for r in rs))
            for kind, rs in runs.items()
        }
        results[name] = best
        for kind, r in best.items():
            print(
                f"{name:9s} {kind:12s}: first batch {r.first_s * 1e3:8.1f} ms, first pass {r.first_pass:7.0f} "
                f"samples/s, steady {r.steady:7.0f} samples/s"
            )
    if not args.work_dir:
        shutil.rmtree(work, ignore_errors=True)
    parts = []
    prefixes = ("tokenizer", ""), ("evaluator", "eval_"), ("stream", "stream_")
    for name, prefix in (*prefixes, ("pretrain", "pretrain_"), ("instruct", "instruct_")):
        if name not in results:
            continue
        r = results[name]
        parts += [
            f"{prefix}first_batch_speedup={r['eager'].first_s / r['stage'].first_s:.1f}",
            f"{prefix}steady_ratio={r['stage'].steady / r['eager'].steady:.2f}",
            f"{prefix}steady_ratio_same_collate={r['stage'].steady / r['same_collate'].steady:.2f}",
            f"{prefix}first_pass_ratio={r['stage'].first_pass / r['eager'].first_pass:.2f}",
        ]
        if name == "tokenizer":
            parts += [
                f"shard_samples_per_s={r['stage'].steady:.0f}",
                f"folder_samples_per_s={r['eager'].steady:.0f}",
            ]
        if name in ("pretrain", "instruct"):  # what the LM stages' loaders can feed (benchmarks/gpu_check.sh)
            parts.append(f"{prefix}samples_per_s={r['stage'].steady:.0f}")
    how = "--workers" if args.workers is not None else "the stages' automatic data.num_workers"
    print(
        f"load_average={os.getloadavg()[0]:.2f} workers={workers} ({how}, {usable_cpus()} usable CPUs) "
        f"batch={args.batch_size} (LM stages: {LM_BATCH})"
    )
    print("bench_loader: " + " ".join(parts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
