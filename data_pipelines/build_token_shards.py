"""Tokenise every motion of a motion-shard set (every split, mirrored copies included) with a
trained tokenizer, into token shards.

    python -m data_pipelines.build_token_shards --motion-shards data/humanml3d/shards \\
        --tokenizer runs/vqvae/RUN/checkpoints/step-00150000 --out data/humanml3d/tokens
    torchrun --nproc-per-node 8 -m data_pipelines.build_token_shards ...   (one shard set, 8 ranks)

Each motion shard gives one token shard with the same samples in the same order (so the shard-count
rule of the motion shards carries over), followed, in the train split, by the shifted copies of
--shifted-copies N: each training motion encoded again from N later first frames, spread over
one code's frames (with 4 frames per code and N = 3: from frames 1, 2 and 3). The encoder then
sees every motion at each phase of its code grid, which gives the LM other code strings of the
same motions to learn from instead of the one string per motion it memorises on small sets.
Validation and test motions are not copied (each is counted once). Each split is also written as columns
(token_columns-<split>.tar, what the LM stages read; mgpt/data/token_columns.py). Under torchrun rank r encodes shards r, r + W, ... of the
flat list of all splits' shards, on its own GPU when there is one; rank 0 writes the manifest once
every rank is done. In one process the motions go through the model in batches of --batch-size.
The features are normalised with the statistics stored with the tokenizer (those it was trained
with), not the source's. Outputs depend only on the inputs: a second run gives byte-identical
shards and manifest (no time stamps; the world size is not recorded).

The tokenizer checkpoint is verified against its COMPLETE marker and read without executing
anything in it; each source shard is checked against its manifest (SHA-256, sample count). The
output is locked, built beside --out and moved into place when complete (mgpt/data/build_output.py).

Exit code 2 with a one-line reason when an input is unusable.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist

from mgpt.checkpoint.folders import CheckpointError
from mgpt.data.build_output import StagedOutput
from mgpt.data.integrity import check_count, read_verified
from mgpt.data.loader import ShardEntry, ShardSet, ShardSetError
from mgpt.data.records import Caption
from mgpt.data.schema import (
    SCHEMA_VERSION,
    MotionSample,
    TokenMeta,
    TokenSample,
    decode_motion_sample,
    decode_token_sample,
    encode_token_sample,
)
from mgpt.data.shards import extra_entry, file_entry
from mgpt.data.tario import iter_samples, read_shard_samples, write_tar
from mgpt.data.token_columns import TokenColumns, columns_file
from mgpt.data.token_shards import TOKEN_SHARDS_KIND
from mgpt.devices import DeviceError, rank_world, resolve_device
from mgpt.hashing import folder_sha256, sha256_file
from mgpt.progress import progress
from mgpt.vq.checkpoint import LoadedTokenizer, TokenizerLoadError, load_tokenizer

MANIFEST = "manifest.json"


class TokenShardBuildError(RuntimeError):
    """The inputs cannot be tokenised (mismatched tokenizer, existing output, too-short motion)."""


def _check_compatible(source: ShardSet, tokenizer: LoadedTokenizer) -> None:
    dim, want = source.feature_dim, tokenizer.model.cfg.feature_dim
    if dim != want:
        raise TokenShardBuildError(f"the motion shards have {dim}-d features, the tokenizer was trained on {want}-d")
    skeleton = source.manifest.get("skeleton")
    if skeleton and skeleton != tokenizer.skeleton:
        raise TokenShardBuildError(
            f"the motion shards are {skeleton!r} motions, the tokenizer was trained on {tokenizer.skeleton!r}"
        )


def tokenise_samples(
    samples: list[MotionSample], tokenizer: LoadedTokenizer, batch_size: int, device: torch.device
) -> list[TokenSample]:
    """Encode in batches of similar length (less padding; codes do not depend on the batch)."""
    f = tokenizer.frames_per_code
    short = [s.id for s in samples if s.features.shape[0] < f]
    if short:
        raise TokenShardBuildError(f"motions shorter than {f} frames cannot be tokenised: {short[:5]}")
    order = sorted(range(len(samples)), key=lambda i: samples[i].features.shape[0])
    codes: dict[int, Any] = {}
    for start in range(0, len(order), batch_size):
        chunk = order[start : start + batch_size]
        for i, c in zip(chunk, tokenizer.encode_features([samples[i].features for i in chunk], device), strict=True):
            codes[i] = c
    out = []
    for i, s in enumerate(samples):
        m = s.meta
        meta = TokenMeta(
            id=m.id,
            source=m.source,
            fps=m.fps,
            skeleton=m.skeleton,
            num_frames=m.num_frames,
            split=m.split,
            mirror_of=m.mirror_of,
            downsample=f,
        )
        out.append(TokenSample(meta=meta, codes=codes[i], captions=list(s.captions)))
    return out


def shift_offsets(copies: int, frames_per_code: int) -> list[int]:
    """First frames of `copies` shifted copies, spread evenly over one code's frames (a shift by a
    whole code would mostly repeat the original's codes, one place later)."""
    if not 0 <= copies < frames_per_code:
        raise TokenShardBuildError(
            f"--shifted-copies must be between 0 and {frames_per_code - 1} for a tokenizer of "
            f"{frames_per_code} frames per code, got {copies}"
        )
    return [round(i * frames_per_code / (copies + 1)) for i in range(1, copies + 1)]


def shifted_copy(sample: MotionSample, frames: int, frames_per_code: int) -> MotionSample | None:
    """`sample` without its first `frames` frames, caption spans moved with them; None when too
    little would be left: less than one code, or a caption span ending inside the dropped frames."""
    meta, seconds = sample.meta, frames / sample.meta.fps
    if sample.features.shape[0] - frames < frames_per_code:
        return None
    captions = []
    for c in sample.captions:
        if not c.whole:
            if c.end - seconds <= max(c.start - seconds, 0.0):
                return None
            c = Caption(c.text, list(c.tokens), max(c.start - seconds, 0.0), c.end - seconds)
        captions.append(c)
    meta = dataclasses.replace(meta, id=f"{meta.id}~{frames}", num_frames=meta.num_frames - frames)
    return MotionSample(meta=meta, features=sample.features[frames:], captions=captions)


def _tokenise_shard(
    entry: ShardEntry,
    out: Path,
    rel: str,
    tokenizer: LoadedTokenizer,
    batch_size: int,
    device: torch.device,
    offsets: list[int],
) -> dict[str, Any]:
    data = read_verified(entry.url, entry.sha256, TokenShardBuildError)
    samples = [decode_motion_sample(members) for members in iter_samples(memoryview(data))]
    check_count(entry.url, len(samples), entry.samples, TokenShardBuildError)
    copies, parents = [], []
    for frames in offsets:
        for s in samples:
            copy = shifted_copy(s, frames, tokenizer.frames_per_code)
            if copy is not None:
                copies.append(copy)
                parents.append((s.id, frames))
    tokens = tokenise_samples(samples + copies, tokenizer, batch_size, device)
    for i, (parent, frames) in enumerate(parents, start=len(samples)):
        tokens[i].meta = dataclasses.replace(tokens[i].meta, shift_of=parent, shift_frames=frames)
    write_tar(out / rel, (encode_token_sample(t) for t in tokens))
    return {
        "path": rel,
        "samples": len(tokens),
        **file_entry(out, rel),
        "source_sha256": entry.sha256 or sha256_file(entry.url),
        "mirrors": sum(t.meta.mirror_of is not None for t in tokens),
        "codes": int(sum(len(t.codes) for t in tokens)),
        # Only for a shard asked for copies: samples = the source's + shifted, and shifted +
        # not_shifted = the copies asked for.
        **({"shifted": len(copies), "not_shifted": len(offsets) * len(samples) - len(copies)} if offsets else {}),
    }


def _write_columns(staging: Path, splits: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each split as columns (mgpt/data/token_columns.py), from the token shards as written (every
    rank's), for the manifest's extras."""
    extras = {}
    for split, info in splits.items():
        samples = [
            decode_token_sample(members)
            for entry in info["shards"]
            for members in read_shard_samples(staging / entry["path"], entry["sha256"], entry["samples"])
        ]
        name = columns_file(split)
        TokenColumns.from_samples(samples).write(staging / name)
        extras[name] = extra_entry(staging, name)
    return extras


def _barrier() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.barrier()


def _open_output(out: Path, overwrite: bool, rank: int, world: int) -> tuple[StagedOutput | None, Path]:
    """Rank 0 locks --out and makes the staging folder; every rank learns where it is (or why not)."""
    output, where = None, [None, None]
    if rank == 0:
        output = StagedOutput(out, overwrite, TokenShardBuildError, "token shard set")
        try:
            where = [str(output.__enter__().staging), None]
        except TokenShardBuildError as err:
            where, output = [None, str(err)], None
    if world > 1:
        dist.broadcast_object_list(where, src=0)
    if where[1] is not None:
        raise TokenShardBuildError(where[1])
    return output, Path(where[0])


def build_token_shards(
    motion_shards: str | Path,
    tokenizer: str | Path,
    out: str | Path,
    *,
    batch_size: int = 64,
    device: str | torch.device = "cpu",
    overwrite: bool = False,
    shifted_copies: int = 0,
    command: list[str] | None = None,
) -> dict[str, Any] | None:
    """Collective under torch.distributed. Returns the manifest on rank 0 (None on other ranks)."""
    if batch_size < 1:
        raise TokenShardBuildError("--batch-size must be at least 1")
    rank, world = rank_world()
    out, device = Path(out), resolve_device(device)
    try:
        source = ShardSet(motion_shards)
    except ShardSetError as exc:
        raise TokenShardBuildError(str(exc)) from None
    loaded = load_tokenizer(tokenizer, device)
    _check_compatible(source, loaded)
    offsets = shift_offsets(shifted_copies, loaded.frames_per_code)
    output, staging = _open_output(out, overwrite, rank, world)
    try:
        jobs = [(split, i, entry) for split in source.splits for i, entry in enumerate(source.shards(split))]
        done: dict[str, dict[str, Any]] = {}
        mine = jobs[rank::world]
        for split, i, entry in progress(
            mine,
            desc=f"build_token_shards (rank {rank})" if world > 1 else "build_token_shards",
            unit="shards",
            leave=False,
        ):
            (staging / split).mkdir(exist_ok=True)
            rel = f"{split}/shard-{i:06d}.tar"
            split_offsets = offsets if split == "train" else []
            done[rel] = _tokenise_shard(entry, staging, rel, loaded, batch_size, device, split_offsets)
        if world > 1:
            gathered: list[dict[str, dict[str, Any]] | None] = [None] * world
            dist.all_gather_object(gathered, done)
            done = {k: v for part in gathered for k, v in (part or {}).items()}
        manifest = None
        if output is not None:
            manifest = _manifest(source, loaded, jobs, done, command, offsets)
            manifest["extras"] = _write_columns(staging, manifest["splits"])
            (staging / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
            output.commit()
        _barrier()
        return manifest
    finally:
        if output is not None:
            output.__exit__(None, None, None)


def _manifest(
    source: ShardSet,
    loaded: LoadedTokenizer,
    jobs: list,
    done: dict[str, dict[str, Any]],
    command: list[str] | None,
    offsets: list[int],
) -> dict[str, Any]:
    splits: dict[str, Any] = {}
    for split, i, _ in jobs:
        entry = done[f"{split}/shard-{i:06d}.tar"]
        info = splits.setdefault(split, {"samples": 0, "mirrors": 0, "codes": 0, "shards": []})
        info["samples"] += entry["samples"]
        for count in ("mirrors", "codes"):
            info[count] += entry.pop(count)
        for count in ("shifted", "not_shifted"):
            if count in entry:
                info[count] = info.get(count, 0) + entry.pop(count)
        info["shards"].append(entry)
    cfg = loaded.model.cfg
    return {
        "kind": TOKEN_SHARDS_KIND,
        "schema_version": SCHEMA_VERSION,
        "command": command or [],
        "tokenizer": {
            "checkpoint": str(loaded.checkpoint.resolve()),
            "sha256": folder_sha256(loaded.checkpoint),
            "codebook_size": cfg.codebook_size,
            "frames_per_code": loaded.frames_per_code,
            "preset": cfg.preset,
            "code_dim": cfg.code_dim,
            "skeleton": loaded.skeleton,
        },
        "source": {
            "path": str(source.root.resolve()),
            "manifest_sha256": sha256_file(source.root / MANIFEST),
            "kind": source.manifest.get("kind"),
        },
        "skeleton": loaded.skeleton,
        "fps": source.manifest.get("fps"),
        "shift_frames": offsets,
        "splits": splits,
    }


def _init_distributed() -> torch.device:
    """torchrun sets WORLD_SIZE / RANK / LOCAL_RANK; one process otherwise."""
    local_rank = int(os.environ.get("LOCAL_RANK", 0))
    cuda = torch.cuda.is_available()
    if int(os.environ.get("WORLD_SIZE", 1)) > 1 and not dist.is_initialized():
        if cuda:
            torch.cuda.set_device(local_rank)
        dist.init_process_group("nccl" if cuda else "gloo")
    return torch.device(f"cuda:{local_rank}" if cuda else "cpu")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--motion-shards", required=True, help="folder of a motion-shard set (with manifest.json)")
    p.add_argument("--tokenizer", required=True, help="stage=vqvae checkpoint folder, or its run folder (newest)")
    p.add_argument("--out", required=True, help="output folder of the token shards")
    p.add_argument("--batch-size", type=int, default=64, help="motions per encode batch")
    p.add_argument("--device", default="auto", help="auto (the rank's GPU when there is one), cpu, cuda:N")
    p.add_argument("--overwrite", action="store_true", help="replace existing token shards in --out")
    p.add_argument(
        "--shifted-copies",
        type=int,
        default=0,
        metavar="N",
        help="also encode every train motion from N later first frames, spread over one code's frames "
        "(0 to frames per code - 1; default 0)",
    )
    args = p.parse_args(argv)
    try:
        device = _init_distributed() if args.device == "auto" else resolve_device(args.device)
        manifest = build_token_shards(
            args.motion_shards,
            args.tokenizer,
            args.out,
            batch_size=args.batch_size,
            device=device,
            overwrite=args.overwrite,
            shifted_copies=args.shifted_copies,
            command=["build_token_shards.py", *argv],
        )
    except (TokenShardBuildError, TokenizerLoadError, CheckpointError, DeviceError) as exc:
        print(f"build_token_shards: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if dist.is_available() and dist.is_initialized():
            dist.destroy_process_group()
    if manifest is not None:
        per_split = ", ".join(
            f"{s}={v['samples']} ({v['mirrors']} mirrors{_shifted_note(v)}) in {len(v['shards'])} shards"
            for s, v in manifest["splits"].items()
        )
        print(f"build_token_shards: {per_split} -> {args.out}")
    return 0


def _shifted_note(info: dict[str, Any]) -> str:
    if "shifted" not in info:
        return ""
    return f", {info['shifted']} shifted copies, {info['not_shifted']} not made: too short or a caption span cut"


if __name__ == "__main__":
    sys.exit(main())
