"""What `mgpt-eval` does once its options are parsed (mgpt/eval/app.py): load the evaluator, the
bundle and tokenizer and the split, run the protocol, write metrics.json, tables.md and the model
card. Apart from the parser so that `mgpt-eval --help` does not import torch and the models."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import torch

from mgpt.bundle import MotionGPT
from mgpt.bundle.card import write_model_card
from mgpt.bundle.errors import BundleError
from mgpt.checkpoint.folders import CheckpointError
from mgpt.data.loader import ShardSet, ShardSetError
from mgpt.data.schema import SchemaError
from mgpt.devices import DeviceError, resolve_device
from mgpt.eval.errors import ProtocolInputError
from mgpt.eval.generators import BundleGenerator, GeneratorError
from mgpt.eval.metrics import BERTScore
from mgpt.eval.protocol import run_protocol
from mgpt.eval.protocol_config import GENERATION_TASKS, TASKS, ProtocolConfig
from mgpt.eval.protocol_data import load_split
from mgpt.eval.reconstruction import Reconstructor
from mgpt.eval.tables import generation_summary, render_report
from mgpt.evaluator.checkpoint import EvaluatorLoadError, load_evaluator, load_official_bundle
from mgpt.evaluator.default_tagger import default_tagger
from mgpt.evaluator.embedding import Embedder, EmbeddingError
from mgpt.evaluator.official import OfficialCheckpointError
from mgpt.evaluator.pos_tagger import CaptionTagger, TaggerError
from mgpt.evaluator.words import WordFileError
from mgpt.motion.errors import MotionError
from mgpt.vq.checkpoint import TokenizerLoadError, load_tokenizer


class EvalInputError(ValueError):
    """A command-line input that cannot be used (missing file, wrong combination)."""


def _existing(path: str | None, what: str) -> Path | None:
    if path is None:
        return None
    p = Path(path)
    if not p.exists():
        raise EvalInputError(f"{what} {p} does not exist")
    return p


def _tasks(args: argparse.Namespace, has_tokenizer: bool) -> list[str]:
    if args.tasks is None:
        return [*GENERATION_TASKS, "reconstruction"] if has_tokenizer else list(GENERATION_TASKS)
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    unknown = sorted(set(tasks) - set(TASKS))
    if unknown or not tasks:
        raise EvalInputError(f"--tasks: unknown or no tasks {unknown or tasks}; choose from {', '.join(TASKS)}")
    if "reconstruction" in tasks and not has_tokenizer:
        raise EvalInputError("--tasks reconstruction needs a tokenizer: pass --tokenizer or --bundle")
    return list(dict.fromkeys(tasks))


def _without_evaluator(args: argparse.Namespace, tasks: list[str]) -> bool:
    """Reconstruction alone runs without an evaluator (MPJPE, PA-MPJPE, ACCL and code usage need none)."""
    return tasks == ["reconstruction"] and not (args.evaluator or args.official_evaluator)


def _load_evaluator(args: argparse.Namespace):
    if args.official_evaluator:
        official = _existing(args.official_evaluator, "--official-evaluator")
        if not args.glove or not args.eval_meta:
            raise EvalInputError("--official-evaluator also needs --glove (word files) and --eval-meta (its mean/std)")
        return load_official_bundle(
            official, _existing(args.glove, "--glove"), _existing(args.eval_meta, "--eval-meta"), args.glove_vectors
        )
    if not args.evaluator:
        raise EvalInputError("give --evaluator (trained with `mgpt-train stage=evaluator`) or --official-evaluator")
    return load_evaluator(_existing(args.evaluator, "--evaluator"))


def _tagger(args: argparse.Namespace, evaluator: Any, shards: Path, needs_tagger: bool):
    if args.tagger:
        return CaptionTagger.load(_existing(args.tagger, "--tagger"))
    if evaluator.tagger is not None or not needs_tagger:
        return evaluator.tagger
    entries, _ = load_split(shards, "train", keep_features=False)
    tagged = [(c.text, c.tokens) for e in entries for c in e.captions if c.tokens]
    if not tagged:  # nothing to fit a dataset tagger on: the one shipped with mgpt
        return default_tagger()
    return CaptionTagger.fit(tagged, seed=args.seed)[0]


def evaluate(args: argparse.Namespace) -> dict[str, Any]:
    """Everything the command does, returning the report (also written to --out)."""
    shards = _existing(args.shards, "--shards")
    bundle_path, tokenizer_path = _existing(args.bundle, "--bundle"), _existing(args.tokenizer, "--tokenizer")
    if args.bertscore_model:
        _existing(args.bertscore_model, "--bertscore-model")
    tasks = _tasks(args, bundle_path is not None or tokenizer_path is not None)
    if args.protocol == "paper" and args.length == "predicted":
        raise EvalInputError(
            "--length predicted belongs to --protocol length; the paper protocol prompts with the "
            "caption only and cuts the motion to the ground-truth length"
        )
    resolve_device(args.device)  # a bad --device fails before anything is loaded
    torch.manual_seed(args.seed)
    shard_set = ShardSet(shards)
    needs_tagger = "m2t" in tasks
    evaluator, embedder = None, None
    if not _without_evaluator(args, tasks):
        evaluator = _load_evaluator(args)
        evaluator.tagger = _tagger(args, evaluator, shards, needs_tagger)
        embedder = Embedder(evaluator, batch_size=args.batch_size, device=args.device)
    entries, uncaptioned = load_split(shard_set, args.split)
    generators, tokenizers = {}, {}
    if bundle_path is not None:
        bundle = MotionGPT.from_pretrained(bundle_path, device=args.device, compile_decoder=args.compile_decoder)
        decoding = {"mode": args.decoding} if args.decoding else {}
        generators[args.name] = BundleGenerator(
            bundle, batch_size=args.batch_size, show_progress=not args.no_progress, protocol=args.protocol, **decoding
        )
        if tokenizer_path is None:
            tokenizers[args.name] = Reconstructor.from_bundle(bundle)
    if tokenizer_path is not None and "reconstruction" in tasks:
        tokenizers[args.name] = Reconstructor.from_tokenizer(load_tokenizer(tokenizer_path, args.device))
    bertscore = None
    if args.bertscore_model and needs_tagger:
        bertscore = BERTScore(args.bertscore_model)
    cfg = ProtocolConfig(
        replications=args.replications,
        seed=args.seed,
        protocol=args.protocol,
        length=args.length or ProtocolConfig.length,
        tasks=tasks,
        group_size=args.group_size,
        diversity_pairs=args.diversity_pairs,
        mm_captions=args.mm_captions,
        mm_generations=args.mm_generations,
        mm_pairs=args.mm_pairs,
        max_frames=args.max_frames,
        show_progress=not args.no_progress,
    )
    info = {
        "split": args.split,
        "shards": str(shards),
        "evaluator": evaluator.source if evaluator else None,
        "bundle": args.bundle,
        "tokenizer": args.tokenizer,
        "uncaptioned_motions": uncaptioned,
        "bertscore_model": args.bertscore_model,
    }
    report = run_protocol(
        cfg,
        embedder,
        entries,
        generators=generators,
        tokenizers=tokenizers,
        skeleton=shard_set.skeleton,
        bertscore=bertscore,
        info=info,
    )
    report["protocol"]["empty_motion_answers"] = {name: g.empty_motion_answers for name, g in generators.items()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(report, indent=1) + "\n")
    (out / "tables.md").write_text(render_report(report))
    if bundle_path is not None:
        _card_with_results(Path(bundle_path), bundle.spec, report, args.name)
    return report


def _card_with_results(folder: Path, spec: Any, report: dict[str, Any], row: str) -> None:
    """The bundle's model card gets this evaluation (its table and the Hub's model-index)."""
    try:
        path = write_model_card(folder, spec, report=report, row=row, evaluation=generation_summary(report))
    except OSError as err:  # a read-only bundle keeps its card; the results are in --out anyway
        print(f"mgpt-eval: model card of {folder} not updated: {err}", file=sys.stderr)
        return
    print(f"model card with these results: {path}")


# Every error type that means "bad input" (reported in one line, exit code 2).
INPUT_ERRORS = (
    EvalInputError,
    BundleError,
    ShardSetError,
    SchemaError,
    EmbeddingError,
    EvaluatorLoadError,
    GeneratorError,
    OfficialCheckpointError,
    TaggerError,
    ProtocolInputError,
    WordFileError,
    MotionError,
    TokenizerLoadError,
    CheckpointError,
    DeviceError,
    FileNotFoundError,
)
