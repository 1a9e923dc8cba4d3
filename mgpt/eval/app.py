"""`mgpt-eval`: a model (bundle and/or tokenizer) + a motion shard set + an evaluator -> metrics.

    mgpt-eval --shards data/humanml3d/shards --evaluator runs/evaluator/2026-.../ \\
        --bundle bundles/motiongpt-base --replications 20 --protocol paper --out results/base

--protocol paper (the default) evaluates as the paper does: text-to-motion prompted with the
caption only, answers sampled (top-k 50, temperature 1; captions greedy), generated motions cut
to the ground-truth length. --protocol length states the true length in the prompt instead
(--length gt) or lets the model choose it (--length predicted), decoded greedily: an
easier task whose numbers are not comparable with the paper. Every table's caption names the
protocol and the decoding; metrics.json records both.

Writes `<out>/metrics.json` (every metric of every replication, with mean and 95% interval) and
`<out>/tables.md` (Table 2 of the paper: text-to-motion, motion-to-text, prediction, in-between
with the Real row first; one table per task; Table 8 for the tokenizer). The same inputs and
`--seed` give the same files. Without --bundle only the Real rows are computed (a check of the
evaluator on the data); --tokenizer (a stage=vqvae checkpoint) or the bundle's tokenizer gives
Table 8, which `--tasks reconstruction` computes without an evaluator too (FID and Diversity then
"-"). Exit code 2 with a one-line reason for unusable inputs.
"""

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
from mgpt.eval.generators import BundleGenerator, GeneratorError
from mgpt.eval.metrics import BERTScore
from mgpt.eval.protocol import GENERATION_TASKS, LENGTH_MODES, TASKS, ProtocolConfig, run_protocol
from mgpt.eval.protocol_data import ProtocolInputError, load_split
from mgpt.eval.protocols import PROTOCOLS
from mgpt.eval.reconstruction import Reconstructor
from mgpt.eval.tables import caption, generation_summary, render_report, table8
from mgpt.evaluator.checkpoint import EvaluatorLoadError, load_evaluator, load_official_bundle
from mgpt.evaluator.default_tagger import default_tagger
from mgpt.evaluator.embedding import Embedder, EmbeddingError
from mgpt.evaluator.official import OfficialCheckpointError
from mgpt.evaluator.pos_tagger import CaptionTagger, TaggerError
from mgpt.evaluator.words import WordFileError
from mgpt.lm.config import DecodingMode
from mgpt.motion.errors import MotionError
from mgpt.vq.checkpoint import TokenizerLoadError, load_tokenizer


class EvalInputError(ValueError):
    """A command-line input that cannot be used (missing file, wrong combination)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mgpt-eval", description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--shards", required=True, help="motion shard set (folder with manifest.json)")
    p.add_argument("--evaluator", help="evaluator folder, stage=evaluator checkpoint or run folder")
    p.add_argument("--official-evaluator", help="the official T2M evaluator (text_mot_match/model/finest.tar)")
    p.add_argument("--glove", help="GloVe word folder of the official evaluator (our_vab_words.pkl + vectors)")
    p.add_argument("--glove-vectors", default="our_vab_data.npy", help="vector file name inside --glove")
    p.add_argument("--eval-meta", help="folder with the official evaluator's mean.npy / std.npy")
    p.add_argument("--bundle", help="MotionGPT bundle folder (mgpt export): rows for the generation tasks")
    p.add_argument("--tokenizer", help="stage=vqvae checkpoint or run folder: Table 8")
    p.add_argument("--name", default="MotionGPT", help="row label of the model (default: MotionGPT)")
    p.add_argument(
        "--compile-decoder",
        action="store_true",
        help="torch.compile the lean decoder's step: a compile (tens of seconds on CPU) per batch size and "
        "answer budget, then faster steps (benchmarks/bench_generate.py)",
    )
    p.add_argument(
        "--tasks",
        default=None,
        help=f"comma-separated subset of {','.join(TASKS)} "
        "(default: the generation tasks, plus reconstruction when a tokenizer is available)",
    )
    p.add_argument("--replications", type=int, default=ProtocolConfig.replications)
    p.add_argument(
        "--protocol",
        choices=PROTOCOLS,
        default=ProtocolConfig.protocol,
        help="paper: caption-only prompt, sampled, cut to the ground-truth length (default); length: the "
        "length in the prompt, greedy decoding (not comparable with the paper)",
    )
    p.add_argument(
        "--length",
        choices=LENGTH_MODES,
        default=None,
        help="with --protocol length: text-to-motion gets the ground-truth length (default) or chooses its own",
    )
    p.add_argument("--split", default="test")
    p.add_argument("--batch-size", type=int, default=32, help="generation and embedding batch")
    p.add_argument("--seed", type=int, default=ProtocolConfig.seed)
    p.add_argument("--out", default="eval-results", help="output folder (metrics.json, tables.md)")
    p.add_argument("--tagger", help="caption tagger JSON (default: the evaluator's, else fitted on the train split)")
    p.add_argument("--bertscore-model", help="local transformers model folder for BERTScore (skipped without)")
    p.add_argument("--group-size", type=int, default=ProtocolConfig.group_size, help="R-Precision group (%(default)s)")
    p.add_argument("--diversity-pairs", type=int, default=ProtocolConfig.diversity_pairs)
    p.add_argument(
        "--mm-captions", type=int, default=ProtocolConfig.mm_captions, help="MultiModality captions, 0: none"
    )
    p.add_argument("--mm-generations", type=int, default=ProtocolConfig.mm_generations)
    p.add_argument("--mm-pairs", type=int, default=ProtocolConfig.mm_pairs, help="MultiModality pairs per caption")
    p.add_argument(
        "--decoding",
        choices=[m.value for m in DecodingMode],
        default=None,
        help="decoding of every task's answers (default: the protocol's; under --protocol length the "
        "bundle's own; MultiModality always samples)",
    )
    p.add_argument("--max-frames", type=int, default=ProtocolConfig.max_frames)
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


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


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        report = evaluate(args)
    except INPUT_ERRORS as err:
        print(f"mgpt-eval: error: {err}", file=sys.stderr)
        return 2

    results = report["results"]
    if generation_summary(report):
        print(generation_summary(report) + "\n")
    if "reconstruction" in results:
        print(table8(report) + "\n\n" + caption(report, ["reconstruction"]) + "\n")
    print(f"wrote {Path(args.out) / 'metrics.json'} and {Path(args.out) / 'tables.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
