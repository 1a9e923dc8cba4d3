"""`mgpt export CHECKPOINT_DIR`: sharded training checkpoints -> one portable bundle folder.

Inputs: a checkpoint of an LM stage (pretrain / instruct: T5 weights, the vocabulary files next to
them, config.yaml) and one of the tokenizer stage (vqvae). Either may be given as the checkpoint
folder itself (`step-XXXXXXXX/` with its COMPLETE marker), its `checkpoints/` folder or the run
folder above it; the newest complete checkpoint is taken.

Each checkpoint is verified against its COMPLETE marker first (every file's size, and its SHA-256
unless `verify_sha256` is off); then the model tensors are read with mgpt.checkpoint.dcp (DCP with
a restricted unpickler: nothing in a checkpoint can run code) into plain tensors sized from the
checkpoint's metadata, in one process, whatever the number of ranks that wrote them. The LM's are
matched to the model by name suffix, so the attribute under which a training module holds it does
not matter; the tokenizer is read by mgpt.vq.checkpoint, the one reader of its checkpoints.

The feature statistics come from --stats, else from the `tokenizer.json` that the tokenizer stage
writes into each of its checkpoints, else from the tokenizer run's motion shards.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import torch
import yaml

from mgpt.bundle.errors import BundleError
from mgpt.bundle.pipeline import MotionGPT
from mgpt.bundle.spec import BundleSpec, lm_config_from_dict
from mgpt.checkpoint.dcp import read_tensors
from mgpt.checkpoint.digests import verify_checkpoint
from mgpt.checkpoint.folders import COMPLETE_MARKER, CheckpointError, find_checkpoint, is_complete
from mgpt.hashing import file_hashes, folder_digest, sha256_file
from mgpt.lm.model import new_model
from mgpt.lm.presets import LMBuildError
from mgpt.lm.templates import task_names
from mgpt.lm.vocab import MotionVocab, VocabError
from mgpt.motion.normalizer import STATS_FILE_NAMES, Normalizer
from mgpt.motion.skeleton import get_skeleton, skeleton_for_feature_dim
from mgpt.vq.checkpoint import (
    TOKENIZER_FILE,
    TokenizerLoadError,
    description_normalizer,
    read_description,
    tokenizer_model,
)
from mgpt.vq.model import MotionVQVAE

LM_STAGES = ("pretrain", "instruct")
VQ_STAGE = "vqvae"
# Pre-training objectives that are instruction tasks of their own.
TRANSLATION_TASKS = ("t2m", "m2t")


def resolve_checkpoint(path: str | Path, what: str, verify_sha256: bool = True) -> Path:
    """The newest complete checkpoint at `path` (a checkpoint, a checkpoints/ or a run folder),
    verified against its COMPLETE marker."""
    path = Path(path)
    if not path.exists():
        raise BundleError(f"{what} {path} does not exist")
    if (path / ".metadata").is_file() and not is_complete(path):
        raise BundleError(f"{what} {path} is an interrupted checkpoint (no {COMPLETE_MARKER} marker)")
    found = find_checkpoint(path)
    if found is None:
        raise BundleError(
            f"{what} {path}: no complete checkpoint there (expected a step-XXXXXXXX folder with a "
            f"{COMPLETE_MARKER} marker, or a run folder holding checkpoints/)"
        )
    try:
        verify_checkpoint(found, sha256=verify_sha256)
    except CheckpointError as err:
        raise BundleError(f"{what}: {err}") from None
    return found


def read_run_config(checkpoint: Path) -> dict[str, Any]:
    path = checkpoint / "config.yaml"
    if not path.is_file():
        raise BundleError(f"{checkpoint} has no config.yaml: cannot tell what model it holds")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as err:
        raise BundleError(f"cannot read {path}: {err}") from None
    if not isinstance(data, dict):
        raise BundleError(f"{path} does not hold a run config")
    return data


def read_model_tensors(checkpoint: Path) -> dict[str, torch.Tensor]:
    """Every tensor saved under the checkpoint's "model" key, as plain CPU tensors."""
    try:
        state = read_tensors(checkpoint, "model")
    except CheckpointError as err:
        raise BundleError(str(err)) from None
    if not state:
        raise BundleError(f"{checkpoint} holds no model tensors")
    return state


def find_prefix(
    state: dict[str, torch.Tensor], module: torch.nn.Module, what: str, optional: frozenset[str] = frozenset()
) -> str:
    """The key prefix under which `state` holds every (non-optional) tensor of `module`."""
    wanted = [k for k in module.state_dict() if k not in optional]
    anchor = wanted[0]
    prefixes = {k[: -len(anchor)] for k in state if k.endswith(anchor)}
    candidates = {p for p in prefixes if p == "" or p.endswith(".")}
    matches = sorted(p for p in candidates if all(p + k in state for k in wanted))
    if len(matches) != 1:
        sample = ", ".join(sorted(state)[:4])
        found = "several" if matches else "no"
        raise BundleError(
            f"the checkpoint holds {found} complete set(s) of {what} weights (prefixes {matches}; "
            f"keys look like {sample}, ...)"
        )
    return matches[0]


def load_into(
    module: torch.nn.Module, state: dict[str, torch.Tensor], what: str, optional: frozenset[str] = frozenset()
) -> None:
    prefix = find_prefix(state, module, what, optional)
    own = {k: state[prefix + k] for k in module.state_dict() if prefix + k in state}
    try:
        missing, _ = module.load_state_dict(own, strict=False)
    except RuntimeError as err:
        raise BundleError(f"the checkpoint's {what} weights do not fit the model its config describes: {err}") from None
    if set(missing) - optional:
        raise BundleError(f"the checkpoint lacks {what} weights {sorted(set(missing) - optional)[:5]}")


def _section(cfg: dict[str, Any], *keys: str) -> Any:
    node: Any = cfg
    for key in keys:
        node = node.get(key) if isinstance(node, dict) else None
    return node


def _language_model(checkpoint: Path, cfg: dict[str, Any]):
    lm_cfg = lm_config_from_dict(_section(cfg, "model", "lm") or {}, f"{checkpoint}/config.yaml model.lm")
    try:
        vocab = MotionVocab.from_pretrained(checkpoint)
    except (OSError, VocabError) as err:
        raise BundleError(f"{checkpoint}: the vocabulary files of the LM run are missing or broken: {err}") from None
    state = read_model_tensors(checkpoint)
    embeddings = [k for k in state if k == "shared.weight" or k.endswith(".shared.weight")]
    if len(embeddings) != 1:
        raise BundleError(f"{checkpoint}: expected one T5 embedding table (shared.weight), found {embeddings}")
    rows = int(state[embeddings[0]].shape[0])
    # The preset is the architecture: a run from a pretrained folder checked that the folder is one.
    try:
        model = new_model(lm_cfg.preset, rows, lm_cfg)
    except LMBuildError as err:
        raise BundleError(f"{checkpoint}: {err}") from None
    tied = frozenset({"encoder.embed_tokens.weight", "decoder.embed_tokens.weight"})
    if model.get_output_embeddings().weight is model.get_input_embeddings().weight:
        tied |= {"lm_head.weight"}
    load_into(model, state, "T5", optional=tied)
    model.tie_weights()
    return model.eval(), vocab, lm_cfg


def _tokenizer(checkpoint: Path, cfg: dict[str, Any]) -> tuple[MotionVQVAE, dict[str, Any] | None]:
    """The tokenizer and its tokenizer.json; checkpoints that predate that file give the settings in
    their config.yaml."""
    try:
        description = read_description(checkpoint)
        model = tokenizer_model(checkpoint, description or {"vq": _section(cfg, "model", "vq")})
        return model, description
    except (TokenizerLoadError, CheckpointError) as err:
        raise BundleError(str(err)) from None


def _statistics(
    stats: str | Path | None, description: dict[str, Any] | None, vq_run: dict[str, Any], vq_checkpoint: Path
):
    """--stats if given, else the statistics recorded in tokenizer.json, else Mean.npy / Std.npy
    of the motion shards the tokenizer was trained on. Returns (normalizer, source path)."""
    if stats is None and description and isinstance(description.get("normalizer"), dict):
        try:
            return description_normalizer(description, vq_checkpoint), vq_checkpoint / TOKENIZER_FILE
        except TokenizerLoadError as err:
            raise BundleError(str(err)) from None
    if stats is None:
        shards = _section(vq_run, "data", "shards")
        if not shards or "${" in str(shards) or not Path(shards).is_dir():
            raise BundleError(
                f"the tokenizer run's motion shards ({shards!r}, from {vq_checkpoint}/config.yaml) are "
                "not here to read Mean.npy / Std.npy from: pass --stats FILE_OR_FOLDER"
            )
        stats = shards
    try:
        return Normalizer.from_file(Path(stats)), Path(stats)
    except (OSError, ValueError) as err:
        raise BundleError(f"cannot read feature statistics from {stats}: {err}") from None


def _served_tasks(stage: str, cfg: dict[str, Any]) -> list[str]:
    if stage == "pretrain":
        mixture = _section(cfg, "pretrain", "mixture") or {name: 1.0 for name in TRANSLATION_TASKS}
        return [t for t in TRANSLATION_TASKS if float(mixture.get(t, 0.0)) > 0]
    return list(_section(cfg, "data", "tasks") or task_names())


def _source(role: str, path: Path, extra: dict[str, Any], only: tuple[str, ...] = ()) -> dict[str, Any]:
    """Provenance of one input; `only` limits a folder's hash to the named files (the statistics
    inside a shard folder, not the shards)."""
    if path.is_dir():
        hashes = file_hashes(path)
        if only:
            hashes = {k: v for k, v in hashes.items() if k in only}
        digest = folder_digest(hashes)
    else:
        digest = sha256_file(path)
    return {"role": role, "path": str(path.resolve()), "sha256": digest, **extra}


def export_checkpoints(
    lm_checkpoint: str | Path,
    output: str | Path,
    vq_checkpoint: str | Path | None = None,
    stats: str | Path | None = None,
    overwrite: bool = False,
    verify_sha256: bool = True,
) -> Path:
    """Consolidate an LM checkpoint and a tokenizer checkpoint into a bundle at `output`.

    `vq_checkpoint` defaults to the LM run's `tokenizer_ckpt`; `stats` (Mean.npy/Std.npy folder,
    .npz or .json) defaults to the statistics in the tokenizer checkpoint's tokenizer.json, else
    to Mean.npy / Std.npy of the motion shards the tokenizer was trained on. Both checkpoints are
    verified (sizes always, SHA-256 unless `verify_sha256` is False) before anything is read.
    """
    lm_path = resolve_checkpoint(lm_checkpoint, "LM checkpoint", verify_sha256)
    lm_run = read_run_config(lm_path)
    stage = str(lm_run.get("stage"))
    if stage == VQ_STAGE:
        raise BundleError(
            f"{lm_path} is a tokenizer (vqvae) checkpoint; give the LM checkpoint first and the tokenizer with --vq"
        )
    if stage not in LM_STAGES:
        raise BundleError(f"{lm_path} was written by stage {stage!r}; an LM stage ({', '.join(LM_STAGES)}) is needed")
    vq_source = vq_checkpoint or lm_run.get("tokenizer_ckpt")
    if not vq_source:
        raise BundleError("no tokenizer checkpoint: pass --vq VQ_CHECKPOINT (the LM run records none)")
    vq_path = resolve_checkpoint(vq_source, "tokenizer checkpoint", verify_sha256)
    vq_run = read_run_config(vq_path)
    if vq_run.get("stage") != VQ_STAGE:
        raise BundleError(f"{vq_path} was written by stage {vq_run.get('stage')!r}, not by the tokenizer stage (vqvae)")
    vq, description = _tokenizer(vq_path, vq_run)
    vq_cfg = vq.cfg
    lm, vocab, lm_cfg = _language_model(lm_path, lm_run)
    if vocab.codebook_size != vq_cfg.codebook_size:
        raise BundleError(
            f"the LM was trained on {vocab.codebook_size} motion codes but the tokenizer {vq_path} has "
            f"{vq_cfg.codebook_size}: not the tokenizer of this LM"
        )
    normalizer, stats_path = _statistics(stats, description, vq_run, vq_path)
    try:
        if description:
            skeleton = get_skeleton(description["skeleton"])
        else:
            skeleton = skeleton_for_feature_dim(vq_cfg.feature_dim)
    except (KeyError, ValueError) as err:
        raise BundleError(f"{vq_path}: cannot tell the tokenizer's skeleton: {err}") from None
    if abs(lm_cfg.fps - skeleton.fps) > 1e-6:
        raise BundleError(f"model.lm.fps={lm_cfg.fps} but {skeleton.name} motions run at {skeleton.fps} fps")
    max_frames = int(_section(lm_run, "data", "max_frames") or BundleSpec.max_frames)
    max_codes = max_frames // vq_cfg.frames_per_code
    lm_cfg.pretrained = None  # the bundle holds the weights
    lm_cfg.decoding = replace(lm_cfg.decoding, max_motion_codes=min(lm_cfg.decoding.max_motion_codes, max_codes))
    spec = BundleSpec(
        skeleton=skeleton.name,
        fps=skeleton.fps,
        feature_dim=vq_cfg.feature_dim,
        frames_per_code=vq_cfg.frames_per_code,
        codebook_size=vq_cfg.codebook_size,
        max_frames=max_frames,
        tasks=_served_tasks(stage, lm_run),
        stage=stage,
        vq=vq_cfg,
        lm=lm_cfg,
    )
    sources = [
        _source("language_model", lm_path, {"stage": stage}),
        _source("motion_tokenizer", vq_path, {"stage": VQ_STAGE}),
        _source("feature_statistics", stats_path, {}, only=STATS_FILE_NAMES),
    ]
    model = MotionGPT(vq, lm, vocab, normalizer, spec)
    return model.save_pretrained(output, overwrite=overwrite, sources=sources, producer="mgpt export")
