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
import sys
from pathlib import Path

from mgpt.eval.protocol_config import LENGTH_MODES, TASKS, ProtocolConfig
from mgpt.eval.protocols import PROTOCOLS
from mgpt.lm.config import DecodingMode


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


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from mgpt.eval.command import INPUT_ERRORS, evaluate  # the models and data readers, after --help
    from mgpt.eval.tables import caption, generation_summary, table8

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
