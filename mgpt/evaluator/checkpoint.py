"""A trained evaluator on disk, and loading any evaluator the protocol can use.

An evaluator folder (written by the `evaluator` stage at the end of training, and as
`evaluator.json` + `tagger.json` inside every checkpoint of that stage) holds:

  evaluator.json         format, the EvaluatorConfig, the word list, the feature statistics the
                         motions must be normalised with (the shard set's, not the official ones)
  evaluator.safetensors  the weights (word vectors included, frozen or learned)
  Mean.npy / Std.npy     the same statistics, in the dataset's layout, for other tools
  tagger.json            the caption tagger (POS + lemmas) fitted on the training captions

`load_evaluator(path)` takes such a folder, a checkpoint folder of the stage (weights read from
the sharded checkpoint), a run folder (its `evaluator/`, else its newest checkpoint), or the
official T2M evaluator via `load_official_bundle`. Nothing read here can execute code: JSON,
safetensors and .npy without pickles; a checkpoint is verified against its COMPLETE marker and its
tensors read through mgpt.checkpoint.dcp (restricted unpickler); the official `finest.tar` with
`torch.load(weights_only=True)`.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from mgpt.checkpoint.dcp import read_tensors
from mgpt.checkpoint.digests import verify_checkpoint
from mgpt.checkpoint.folders import CheckpointError, is_complete, latest_checkpoint
from mgpt.evaluator.config import EvaluatorConfig
from mgpt.evaluator.model import EvaluatorModel
from mgpt.evaluator.official import load_official_evaluator
from mgpt.evaluator.pos_tagger import CaptionTagger, TaggerError
from mgpt.evaluator.words import WordFileError, WordVocabulary
from mgpt.motion.normalizer import Normalizer

EVALUATOR_FILE = "evaluator.json"
WEIGHTS_FILE = "evaluator.safetensors"
TAGGER_FILE = "tagger.json"
EXPORT_DIR = "evaluator"
EVALUATOR_FORMAT = "mgpt-evaluator/1"


class EvaluatorLoadError(ValueError):
    """An evaluator folder or checkpoint is missing files or does not fit its description."""


@dataclass
class LoadedEvaluator:
    """What the protocol needs to embed captions and motions."""

    model: EvaluatorModel
    vocab: WordVocabulary
    normalizer: Normalizer  # the statistics the evaluator was trained with
    tagger: CaptionTagger | None = None
    source: str = ""


def evaluator_description(cfg: EvaluatorConfig, vocab: WordVocabulary, normalizer: Normalizer) -> dict[str, Any]:
    return {
        "format": EVALUATOR_FORMAT,
        "config": asdict(cfg),
        "words": list(vocab.words),
        "frozen_word_vectors": vocab.vectors is not None,
        "normalizer": {"mean": normalizer.mean.tolist(), "std": normalizer.std.tolist(), "eps": normalizer.eps},
    }


def save_evaluator(
    folder: str | Path,
    model: EvaluatorModel,
    vocab: WordVocabulary,
    normalizer: Normalizer,
    tagger: CaptionTagger | None = None,
) -> Path:
    """Write an evaluator folder (see the module docstring)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / EVALUATOR_FILE).write_text(json.dumps(evaluator_description(model.cfg, vocab, normalizer)) + "\n")
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(folder / WEIGHTS_FILE), metadata={"format": "pt"})
    normalizer.save(folder)
    if tagger is not None:
        tagger.save(folder / TAGGER_FILE)
    return folder


def _read_description(folder: Path) -> dict[str, Any]:
    path = folder / EVALUATOR_FILE
    if not path.is_file():
        raise EvaluatorLoadError(
            f"{folder} is not an evaluator folder: {EVALUATOR_FILE} is missing "
            "(train one with `mgpt-train stage=evaluator`)"
        )
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise EvaluatorLoadError(f"{path} is not valid JSON: {err}") from None
    found = data.get("format") if isinstance(data, dict) else None
    if found != EVALUATOR_FORMAT:
        raise EvaluatorLoadError(
            f"{path} is not an evaluator description (format {found!r}, expected {EVALUATOR_FORMAT})"
        )
    return data


def _config(values: dict[str, Any]) -> EvaluatorConfig:
    known = {f.name for f in fields(EvaluatorConfig)}
    return EvaluatorConfig(**{k: v for k, v in values.items() if k in known})


def _build(
    description: dict[str, Any], state: dict[str, torch.Tensor], source: str
) -> tuple[EvaluatorModel, WordVocabulary, Normalizer]:
    cfg = _config(description["config"])
    try:
        vocab = WordVocabulary(list(description["words"]))
    except WordFileError as err:
        raise EvaluatorLoadError(f"{source}: {err}") from None
    vectors = state.get("word_embedding.weight")
    if vectors is None:
        raise EvaluatorLoadError(f"{source}: the weights lack word_embedding.weight")
    if description.get("frozen_word_vectors"):
        model = EvaluatorModel(cfg, word_vectors=vectors.float())
    else:
        model = EvaluatorModel(cfg, vocab_size=len(vocab))
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise EvaluatorLoadError(f"{source}: the weights do not fit the evaluator config: {err}") from None
    stats = description["normalizer"]
    normalizer = Normalizer(np.asarray(stats["mean"]), np.asarray(stats["std"]), float(stats.get("eps", 1e-8)))
    return model.eval(), vocab, normalizer


def _tagger(folder: Path) -> CaptionTagger | None:
    path = folder / TAGGER_FILE
    if not path.is_file():
        return None
    try:
        return CaptionTagger.load(path)
    except TaggerError as err:
        raise EvaluatorLoadError(str(err)) from None


def _load_folder(folder: Path) -> LoadedEvaluator:
    description = _read_description(folder)
    if not (folder / WEIGHTS_FILE).is_file():
        raise EvaluatorLoadError(f"{folder} lacks {WEIGHTS_FILE}")
    model, vocab, normalizer = _build(description, load_file(str(folder / WEIGHTS_FILE)), str(folder))
    return LoadedEvaluator(model, vocab, normalizer, _tagger(folder), str(folder))


def _load_checkpoint(checkpoint: Path) -> LoadedEvaluator:
    try:
        verify_checkpoint(checkpoint)
        description = _read_description(checkpoint)
        tensors = read_tensors(checkpoint, "model")
    except CheckpointError as err:
        raise EvaluatorLoadError(str(err)) from None
    if not tensors:
        raise EvaluatorLoadError(f"{checkpoint} holds no model tensors")
    prefix = "model."
    state = {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}
    model, vocab, normalizer = _build(description, state, str(checkpoint))
    return LoadedEvaluator(model, vocab, normalizer, _tagger(checkpoint), str(checkpoint))


def load_evaluator(path: str | Path) -> LoadedEvaluator:
    """An evaluator from an exported folder, a stage checkpoint or a run folder (see the module docstring)."""
    path = Path(path)
    if not path.exists():
        raise EvaluatorLoadError(f"evaluator {path} does not exist")
    if (path / WEIGHTS_FILE).is_file():
        return _load_folder(path)
    if is_complete(path):
        return _load_checkpoint(path)
    if (path / EXPORT_DIR / WEIGHTS_FILE).is_file():
        return _load_folder(path / EXPORT_DIR)
    latest = latest_checkpoint(path / "checkpoints")
    if latest is not None:
        return _load_checkpoint(latest)
    raise EvaluatorLoadError(
        f"{path} holds no evaluator: expected {WEIGHTS_FILE} + {EVALUATOR_FILE}, a complete "
        "checkpoint of stage=evaluator, or a run folder with evaluator/ or checkpoints/"
    )


def load_official_bundle(
    checkpoint: str | Path,
    glove_dir: str | Path,
    eval_meta: str | Path,
    vectors_name: str = "our_vab_data.npy",
    tagger: str | Path | None = None,
) -> LoadedEvaluator:
    """The official T2M evaluator with its own mean/std (`eval_meta/` holds mean.npy, std.npy)."""
    model, vocab = load_official_evaluator(checkpoint, glove_dir, vectors_name)
    try:
        normalizer = Normalizer.from_folder(eval_meta)
    except FileNotFoundError as err:
        raise EvaluatorLoadError(f"official evaluator statistics: {err}") from None
    loaded_tagger = CaptionTagger.load(tagger) if tagger is not None else None
    return LoadedEvaluator(model, vocab, normalizer, loaded_tagger, str(checkpoint))
