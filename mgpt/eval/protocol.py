"""The evaluation protocol of Guo et al. as MotionGPT reports it: repeated evaluations, mean and 95% interval.

    entries, _ = load_split("data/humanml3d/shards", "test")
    report = run_protocol(ProtocolConfig(replications=20, protocol="paper"), Embedder(load_evaluator(...)),
                          entries, generators={"MotionGPT": BundleGenerator(bundle)}, skeleton="humanml3d")

`ProtocolConfig.protocol` names how text-to-motion is asked and how answers are decoded:
"paper" (the default; the paper's numbers) or "length" (the true length in the prompt; not
comparable with the paper), see mgpt/eval/protocols.py. Generators learn it through their
`use_protocol` hook, and the report records it with each generator's decoding.

Replication r (of `replications`) draws one caption per test motion (seed (seed, r), see
protocol_data.py) and scores every row on those same pairs with the same per-replication seeds
(R-Precision groups, Diversity / MultiModality pairs, the generators' sampling seed). The "Real"
row is the `GroundTruthGenerator` run through exactly the same code, so a generator that returns
the ground truth reproduces it. Each metric is reported as mean and 95% interval
1.96 * std / sqrt(n) over the replications (population std, as the reference scripts compute it).

Tasks: t2m (R-Precision Top-1/2/3, FID, MM Dist, Diversity, MultiModality), m2t (R-Precision /
MM Dist of the generated captions, tagged by the caption tagger, and BLEU@1/4, ROUGE-L, CIDEr,
BERTScore against raw and against lemmatised references), prediction and inbetween (FID,
Diversity, ADE, FDE) and reconstruction (Table 8: MPJPE, PA-MPJPE, ACCL, FID, Diversity,
perplexity, used codes).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict
from typing import Any

import numpy as np

from mgpt.eval.errors import ProtocolInputError
from mgpt.eval.generators import Generator, GroundTruthGenerator
from mgpt.eval.protocol_config import ProtocolConfig
from mgpt.eval.protocol_data import MotionEntry, draw_samples
from mgpt.eval.protocol_tasks import TaskContext, Values, completion, motion_to_text, text_to_motion
from mgpt.eval.reconstruction import Reconstructor, reconstruction
from mgpt.evaluator.embedding import Embedder
from mgpt.progress import progress

REAL_ROW = "Real"


def interval(values: list[float]) -> dict[str, Any]:
    """Mean and 95% interval half-width 1.96 * std / sqrt(n) (population std) of replication values."""
    arr = np.asarray(values, dtype=np.float64)
    return {
        "mean": float(arr.mean()),
        "ci95": float(1.96 * arr.std() / math.sqrt(arr.size)),
        "n": int(arr.size),
        "values": [float(v) for v in arr],
    }


def summarize(rows: list[Values]) -> dict[str, dict[str, Any] | None]:
    """Per metric: the interval over the replications, or None where the row leaves the metric empty."""
    names = list(dict.fromkeys(k for row in rows for k in row))
    out: dict[str, dict[str, Any] | None] = {}
    for name in names:
        values = [row.get(name) for row in rows]
        present = [v for v in values if v is not None]
        out[name] = interval(present) if present else None
    return out


def replication_seed(seed: int, replication: int) -> int:
    """The seed of replication r: metric draws and the generators' sampling."""
    return int(np.random.default_rng([seed, replication, 7]).integers(0, 2**31 - 1))


def _score(
    task: str,
    ctx: TaskContext,
    cfg: ProtocolConfig,
    generator: Generator | None,
    tokenizer: Reconstructor | None,
    samples: list,
    real_row: bool,
) -> Values:
    if task == "t2m":
        return text_to_motion(ctx, generator, samples, real_row)
    if task == "m2t":
        return motion_to_text(ctx, generator, samples, real_row)
    if task == "prediction":
        return completion(ctx, generator, samples, "prediction", cfg.prediction_keep)
    if task == "inbetween":
        return completion(ctx, generator, samples, "inbetween", cfg.inbetween_keep)
    return reconstruction(ctx, tokenizer, samples)


def run_protocol(
    cfg: ProtocolConfig,
    embedder: Embedder | None,
    entries: list[MotionEntry],
    *,
    generators: Mapping[str, Generator] | None = None,
    tokenizers: Mapping[str, Reconstructor] | None = None,
    skeleton: str = "humanml3d",
    bertscore: Any = None,
    info: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Every task of `cfg.tasks` for the Real row and each named generator (tokenizers: Table 8).

    Returns {"protocol": settings and counts, "results": {task: {row: {metric: interval | None}}}}.
    Without an embedder (no evaluator) only reconstruction can run: its FID and Diversity are left
    empty and there is no Real row (it would hold nothing else).
    """
    generators = dict(generators or {})
    tokenizers = dict(tokenizers or {})
    if REAL_ROW in generators or REAL_ROW in tokenizers:
        raise ProtocolInputError(f"{REAL_ROW!r} is the name of the ground-truth row; name the model otherwise")
    if embedder is None and cfg.tasks != ["reconstruction"]:
        raise ProtocolInputError(f"tasks {cfg.tasks} need an evaluator; without one only reconstruction runs")
    # Without an evaluator, clips are cut to whole tokenizer codes instead of whole evaluator units.
    unit = embedder.unit if embedder is not None else max([4, *(t.model.frames_per_code for t in tokenizers.values())])
    first = draw_samples(entries, cfg.seed, 0, cfg.max_frames, unit)
    cfg.validate(len(first), with_evaluator=embedder is not None)
    real = GroundTruthGenerator()
    for model in generators.values():
        if hasattr(model, "use_protocol"):
            model.use_protocol(cfg.protocol)
    rows: dict[str, dict[str, list[Values]]] = {t: {} for t in cfg.tasks}
    replications = progress(range(cfg.replications), desc="replications", disable=not cfg.show_progress)
    for r in replications:
        samples = first if r == 0 else draw_samples(entries, cfg.seed, r, cfg.max_frames, unit)
        seed = replication_seed(cfg.seed, r)
        ctx = TaskContext(
            embedder,
            skeleton,
            seed,
            cfg.group_size,
            cfg.diversity_pairs,
            cfg.mm_captions,
            cfg.mm_generations,
            cfg.mm_pairs,
            cfg.length,
            bertscore,
            cfg.protocol,
        )
        for task in cfg.tasks:
            replications.set_postfix(task=task)
            named: dict[str, Any] = tokenizers if task == "reconstruction" else generators
            candidates = [(REAL_ROW, None if task == "reconstruction" else real, True)] if embedder is not None else []
            candidates += [(name, model, False) for name, model in named.items()]
            for name, model, is_real in candidates:
                if task != "reconstruction" and hasattr(model, "set_seed"):
                    model.set_seed(seed)
                generator = model if task != "reconstruction" else None
                tokenizer = model if task == "reconstruction" else None
                values = _score(task, ctx, cfg, generator, tokenizer, samples, is_real)
                rows[task].setdefault(name, []).append(values)
    results = {task: {name: summarize(values) for name, values in by_row.items()} for task, by_row in rows.items()}
    decoding = {
        name: model.decoding_report(cfg.tasks)
        for name, model in generators.items()
        if hasattr(model, "decoding_report")
    }
    protocol = {
        **asdict(cfg),
        "num_samples": len(first),
        "num_motions": len(entries),
        "skeleton": skeleton,
        "short_generated_motions": embedder.short_motions if embedder is not None else 0,
        "with_evaluator": embedder is not None,
        "decoding": decoding,
        **dict(info or {}),
    }
    protocol.pop("show_progress")
    return {"protocol": protocol, "results": results}
