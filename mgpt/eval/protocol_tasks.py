"""One replication of one task: the metric values of one row (mgpt/eval/protocol.py repeats them).

Every number comes from the metric classes of `mgpt.eval.metrics` on evaluator embeddings
(`Embedder`) or joint positions, for the Real row and for generated rows alike. Units: FID,
MM Dist, Diversity and MultiModality in embedding units; ADE / FDE in the skeleton's units
(metres for HumanML3D); MPJPE, PA-MPJPE and ACCL in millimetres; BLEU, ROUGE-L, CIDEr and
BERTScore x 100. "ade" / "fde" are the paper's (L2 norm of the flattened pose per frame);
"ade_per_joint" / "fde_per_joint" the mean joint distance (not comparable with the paper).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mgpt.eval.generators import Generator, GeneratorError
from mgpt.eval.metrics import (
    AverageDisplacementError,
    CIDErD,
    Diversity,
    FinalDisplacementError,
    FrechetDistance,
    MultimodalDistance,
    MultiModality,
    RougeL,
    RPrecision,
    bleu_score,
    normalize_caption,
)
from mgpt.eval.protocol_data import EvalSample, completion_window
from mgpt.eval.protocols import PAPER
from mgpt.evaluator.embedding import Embedder
from mgpt.motion import features_to_joints

Values = dict[str, float | None]


@dataclass
class TaskContext:
    """What every task needs besides the generator: settings, embedder, skeleton, seeds."""

    embedder: Embedder
    skeleton: str
    seed: int  # this replication's seed (groups of R-Precision, pair draws)
    group_size: int = 32
    diversity_pairs: int = 300
    mm_captions: int = 100
    mm_generations: int = 30
    mm_pairs: int = 10
    length: str = "gt"
    bertscore: Any = None  # a mgpt.eval.metrics.BERTScore, or None to skip it
    protocol: str = PAPER


def _observe(generator: Generator, samples: list[EvalSample]) -> None:
    hook = getattr(generator, "observe", None)
    if hook is not None:
        hook(samples)


def _checked(outputs: list[Any], count: int, what: str) -> list[Any]:
    if not isinstance(outputs, (list, tuple)) or len(outputs) != count:
        got = len(outputs) if isinstance(outputs, (list, tuple)) else type(outputs).__name__
        raise GeneratorError(f"{what}: expected {count} outputs, got {got}")
    return list(outputs)


def _retrieval(ctx: TaskContext, text: torch.Tensor, motion: torch.Tensor) -> Values:
    """R-Precision (each caption ranks the group's motions, as the reference code does) and MM Dist."""
    rp = RPrecision(top_k=3, group_size=ctx.group_size, seed=ctx.seed, query="text")
    rp.update(text, motion)
    top = rp.compute()
    mm = MultimodalDistance()
    mm.update(text, motion)
    out: Values = {f"r_precision_top{k + 1}": float(top[k]) for k in range(3)}
    out["mm_dist"] = float(mm.compute())
    return out


def distribution_metrics(ctx: TaskContext, real: torch.Tensor, generated: torch.Tensor) -> Values:
    fid = FrechetDistance()
    fid.update(real=real, generated=generated)
    div = Diversity(num_pairs=ctx.diversity_pairs, seed=ctx.seed)
    div.update(generated)
    return {"fid": float(fid.compute()), "diversity": float(div.compute())}


def _tokens(ctx: TaskContext, sample: EvalSample) -> list[str]:
    return sample.tokens or ctx.embedder.tag(sample.caption)


def _t2m_motions(ctx: TaskContext, generator: Generator, samples: list[EvalSample]) -> list[np.ndarray]:
    """The generated motions the evaluator scores, one per sample.

    paper: the generator gets no lengths (the plain t2m task) and its motion is cut to the
    sample's ground-truth length, or kept whole when shorter: the evaluator reads
    min(generated, ground truth) frames. length: the ground-truth lengths (or none, for
    "predicted") go to the generator and its motions are scored as they come.
    """
    captions = [s.caption for s in samples]
    _observe(generator, samples)
    if ctx.protocol == PAPER:
        motions = _checked(generator.t2m(captions, None), len(samples), "t2m")
        return [np.asarray(m)[: s.num_frames] for m, s in zip(motions, samples)]
    lengths = [s.num_frames for s in samples] if ctx.length == "gt" else None
    return _checked(generator.t2m(captions, lengths), len(samples), "t2m")


def text_to_motion(ctx: TaskContext, generator: Generator, samples: list[EvalSample], real_row: bool) -> Values:
    emb = ctx.embedder
    real = emb.motions([s.features for s in samples])
    text = emb.captions([_tokens(ctx, s) for s in samples])
    generated = emb.motions(_t2m_motions(ctx, generator, samples))
    out = _retrieval(ctx, text, generated)
    out.update(distribution_metrics(ctx, real, generated))
    # Real motions have one version per caption: the paper leaves their MultiModality empty.
    out["multimodality"] = None if real_row or ctx.mm_captions == 0 else _multimodality(ctx, generator, samples)
    return out


def _multimodality(ctx: TaskContext, generator: Generator, samples: list[EvalSample]) -> float:
    rng = np.random.default_rng([ctx.seed, 1])
    chosen = [samples[int(i)] for i in rng.permutation(len(samples))[: ctx.mm_captions]]
    # MultiModality measures how different repeated answers to one caption are: a generator that
    # decodes deterministically offers a sampling variant of itself for it (`multimodal` hook).
    hook = getattr(generator, "multimodal", None)
    sampler = hook() if hook is not None else generator
    rounds = [ctx.embedder.motions(_t2m_motions(ctx, sampler, chosen)) for _ in range(ctx.mm_generations)]
    metric = MultiModality(num_pairs=ctx.mm_pairs, seed=ctx.seed)
    metric.update(torch.stack(rounds, dim=1))
    return float(metric.compute())


def _lemmas(tokens: list[str]) -> str:
    return " ".join(t.rpartition("/")[0] if "/" in t else t for t in tokens).lower()


def _captioning_scores(ctx: TaskContext, preds: list[str], refs: list[list[str]], style: str) -> Values:
    out: Values = {}
    for n in (1, 4):
        bleu = bleu_score(n_gram=n)
        bleu.update(preds, refs)
        out[f"bleu{n}_{style}"] = 100.0 * float(bleu.compute())
    rouge = RougeL()
    rouge.update(preds, refs)
    out[f"rouge_l_{style}"] = 100.0 * float(rouge.compute()["rougeL_fmeasure"])
    cider = CIDErD()
    cider.update(preds, refs)
    out[f"cider_{style}"] = 100.0 * float(cider.compute())
    if ctx.bertscore is not None:
        ctx.bertscore.reset()
        # An empty caption has no token to embed; a lone period scores as (almost) nothing.
        ctx.bertscore.update([p or "." for p in preds], refs)
        out[f"bertscore_{style}"] = 100.0 * float(ctx.bertscore.compute()["f1"])
    return out


def motion_to_text(ctx: TaskContext, generator: Generator, samples: list[EvalSample], real_row: bool) -> Values:
    emb = ctx.embedder
    features = [s.features for s in samples]
    real = emb.motions(features)
    _observe(generator, samples)
    texts = [str(t) for t in _checked(generator.m2t(features), len(samples), "m2t")]
    tagged = [emb.tag(t) for t in texts]
    out = _retrieval(ctx, emb.captions(tagged), real)
    if real_row:  # a real caption scored against references that include itself says nothing
        names = ["bleu1", "bleu4", "rouge_l", "cider"] + (["bertscore"] if ctx.bertscore is not None else [])
        return {**out, **{f"{n}_{style}": None for style in ("raw", "tokens") for n in names}}
    raw_refs = [[normalize_caption(r.text) for r in s.references] for s in samples]
    out.update(_captioning_scores(ctx, [normalize_caption(t) for t in texts], raw_refs, "raw"))
    token_refs = [[_lemmas(r.tokens or emb.tag(r.text)) for r in s.references] for s in samples]
    out.update(_captioning_scores(ctx, [_lemmas(t) for t in tagged], token_refs, "tokens"))
    return out


def _fit_length(features: np.ndarray, frames: int) -> np.ndarray:
    """A generated motion cut or extended (last frame repeated) to `frames` frames."""
    feats = np.asarray(features, dtype=np.float32)[:frames]
    if feats.shape[0] == 0:
        raise GeneratorError("a completion came back without frames")
    if feats.shape[0] < frames:
        feats = np.concatenate([feats, np.repeat(feats[-1:], frames - feats.shape[0], 0)])
    return feats


def completion(ctx: TaskContext, generator: Generator, samples: list[EvalSample], task: str, keep: float) -> Values:
    """Prediction or in-between: FID / Diversity of the whole motions (each cut to its ground-truth
    length, as text-to-motion), ADE / FDE over the scored window (`completion_window`)."""
    emb = ctx.embedder
    features = [s.features for s in samples]
    _observe(generator, samples)
    call = generator.predict if task == "prediction" else generator.inbetween
    outputs = _checked(call(features, keep), len(samples), task)
    cut = [np.asarray(o)[: len(f)] for o, f in zip(outputs, features)]
    out = distribution_metrics(ctx, emb.motions(features), emb.motions(cut))
    metrics = {
        "ade": AverageDisplacementError(),
        "fde": FinalDisplacementError(),
        "ade_per_joint": AverageDisplacementError(per_joint=True),
        "fde_per_joint": FinalDisplacementError(per_joint=True),
    }
    for truth, generated in zip(features, outputs):
        first, stop = completion_window(truth.shape[0], task, keep)
        pred = features_to_joints(_fit_length(generated, truth.shape[0]), skeleton=ctx.skeleton)[first:stop]
        target = features_to_joints(truth, skeleton=ctx.skeleton)[first:stop]
        pred_t, target_t = torch.as_tensor(np.asarray(pred))[None], torch.as_tensor(np.asarray(target))[None]
        for metric in metrics.values():
            metric.update(pred_t, target_t)
    out.update({name: float(metric.compute()) for name, metric in metrics.items()})
    return out
