"""Captioning metrics (motion-to-text): BLEU@1/@4, ROUGE-L, CIDEr-D (BERTScore: `bertscore.py`).

BLEU is torchmetrics' own (sum states); ROUGE-L uses torchmetrics' scorer under sum states of its own (see `RougeL`); BLEU's
tie between equally close reference lengths is resolved as the BLEU definition says (see
`_ShortestTieBLEU`). torchmetrics has no CIDEr: `CIDErD` below computes CIDEr-D as the COCO caption
evaluation does (n-grams 1..4, tf-idf with document frequencies over the evaluated references,
clipped hypothesis counts, Gaussian length penalty sigma 6, x10). Every metric here splits on
whitespace; pass captions through `normalize_caption` first so they all see the same words.
Scores depend on the reference style (raw vs tokenised captions): report which was used.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Sequence

import torch
from torchmetrics import Metric
from torchmetrics.functional.text import rouge_score
from torchmetrics.text import BLEUScore
from torchmetrics.utilities import dim_zero_cat

from mgpt.eval.metrics.ordering import MetricInputError
from mgpt.eval.metrics.strings import decode_samples, encode_samples

_NON_WORD = re.compile(r"[^a-z0-9' ]+")


def normalize_caption(text: str) -> str:
    """Lower case, punctuation to spaces, single spaces: 'A man walks, then runs.' -> 'a man walks then runs'."""
    return " ".join(_NON_WORD.sub(" ", text.lower()).split())


class _ShortestTieBLEU(BLEUScore):
    """torchmetrics BLEU, with equally close reference lengths resolved to the shorter one.

    BLEU's brevity penalty uses the reference length closest to the hypothesis, the shorter on a
    tie (Papineni et al.; NLTK and multi-bleu do so). torchmetrics 1.9 takes the first listed, so
    the references are passed shortest first.
    """

    def update(self, preds: Sequence[str], target: Sequence[Sequence[str]]) -> None:
        super().update(preds, [sorted(refs, key=lambda r: len(r.split())) for refs in target])


def bleu_score(n_gram: int = 4, **kwargs: object) -> BLEUScore:
    """Corpus BLEU@n (n=1 or 4 in the protocol); update(preds: list[str], targets: list[list[str]])."""
    return _ShortestTieBLEU(n_gram=n_gram, **kwargs)


class RougeL(Metric):
    """ROUGE-L (best over each sample's references), averaged over samples, DDP-safe.

    The scores come from torchmetrics' `rouge_score`; the state is their sums. torchmetrics'
    `ROUGEScore` keeps one list entry per sample with no reduction, which all-gathers entry by
    entry: with unequal sample counts per rank it crashes or gives wrong means (measured with
    torchmetrics 1.9, gloo, 3 vs 2 samples). Only the rougeL key: the default set includes
    rougeLsum, which needs nltk data downloads.
    """

    full_state_update = False
    higher_is_better = True
    _SCORES = ("fmeasure", "precision", "recall")

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)
        for score in self._SCORES:
            self.add_state(score, torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, preds: Sequence[str], target: Sequence[Sequence[str]]) -> None:
        if isinstance(preds, str) or len(preds) != len(target):
            raise MetricInputError("ROUGE-L update takes a list of predictions and one list of references for each")
        if len(preds) == 0:
            return
        means = rouge_score(list(preds), [list(t) for t in target], accumulate="best", rouge_keys="rougeL")
        for score in self._SCORES:
            setattr(self, score, getattr(self, score) + means[f"rougeL_{score}"].double().to(self.device) * len(preds))
        self.count += len(preds)

    def compute(self) -> dict[str, torch.Tensor]:
        if int(self.count) == 0:
            raise MetricInputError("ROUGE-L has no captions")
        return {f"rougeL_{score}": (getattr(self, score) / self.count).float() for score in self._SCORES}


def rouge_l(**kwargs: object) -> RougeL:
    """ROUGE-L metric; compute() -> {"rougeL_fmeasure", "rougeL_precision", "rougeL_recall"}."""
    return RougeL(**kwargs)


def _ngrams(words: Sequence[str], max_n: int) -> Counter[tuple[str, ...]]:
    return Counter(tuple(words[i : i + n]) for n in range(1, max_n + 1) for i in range(len(words) - n + 1))


def cider_d(preds: Sequence[str], targets: Sequence[Sequence[str]], max_n: int = 4, sigma: float = 6.0) -> float:
    """Corpus CIDEr-D of whitespace-tokenised captions: mean over samples of the per-sample score."""
    if len(preds) != len(targets) or not preds:
        raise MetricInputError(
            f"CIDEr needs one list of references per prediction, got {len(preds)} and {len(targets)}"
        )
    if any(not refs for refs in targets):
        raise MetricInputError("every prediction needs at least one reference caption")
    pred_counts = [_ngrams(p.split(), max_n) for p in preds]
    ref_counts = [[_ngrams(r.split(), max_n) for r in refs] for refs in targets]
    # Document frequency: in how many samples' reference sets an n-gram occurs.
    doc_freq: Counter[tuple[str, ...]] = Counter()
    for refs in ref_counts:
        doc_freq.update(set().union(*refs))
    log_docs = math.log(float(len(targets)))

    def tfidf(counts: Counter[tuple[str, ...]]) -> tuple[list[dict], list[float], int]:
        vec: list[dict] = [{} for _ in range(max_n)]
        for gram, tf in counts.items():
            vec[len(gram) - 1][gram] = tf * (log_docs - math.log(max(1.0, doc_freq[gram])))
        norms = [math.sqrt(sum(v * v for v in order.values())) for order in vec]
        # The reference scorer measures caption length as its number of bigrams; kept for parity.
        length = sum(counts[g] for g in counts if len(g) == 2)
        return vec, norms, length

    total = 0.0
    for hyp, refs in zip(pred_counts, ref_counts):
        h_vec, h_norm, h_len = tfidf(hyp)
        score = 0.0
        for ref in refs:
            r_vec, r_norm, r_len = tfidf(ref)
            penalty = math.exp(-((h_len - r_len) ** 2) / (2.0 * sigma**2))
            for n in range(max_n):
                dot = sum(min(v, r_vec[n].get(g, 0.0)) * r_vec[n].get(g, 0.0) for g, v in h_vec[n].items())
                if h_norm[n] != 0 and r_norm[n] != 0:
                    dot /= h_norm[n] * r_norm[n]
                score += dot * penalty
        total += score / max_n / len(refs) * 10.0
    return total / len(preds)


class CIDErD(Metric):
    """CIDEr-D over all captions seen (document frequencies need the whole corpus, so the
    captions themselves are the state, gathered across ranks as bytes)."""

    full_state_update = False
    higher_is_better = True

    def __init__(self, max_n: int = 4, sigma: float = 6.0, **kwargs: object) -> None:
        super().__init__(**kwargs)
        self.max_n, self.sigma = max_n, sigma
        self.add_state("samples", [], dist_reduce_fx="cat")

    def update(self, preds: Sequence[str], targets: Sequence[Sequence[str]]) -> None:
        if isinstance(preds, str) or len(preds) != len(targets):
            raise MetricInputError("CIDEr update takes a list of predictions and one list of references for each")
        self.samples.append(encode_samples(preds, targets).to(self.device))

    def compute(self) -> torch.Tensor:
        preds, targets = decode_samples(dim_zero_cat(self.samples)) if len(self.samples) else ([], [])
        if not preds:
            raise MetricInputError("CIDEr has no captions")
        return torch.tensor(cider_d(preds, targets, self.max_n, self.sigma), dtype=torch.float32)
