"""Captions and motions into the evaluator's embedding space, in batches, without gradients.

Motions arrive un-normalised (as the shards store them) and are normalised here with the
statistics the evaluator was trained with. A generated motion shorter than one evaluator unit
(4 frames) is extended by repeating its last frame, so it can still be scored; `short_motions`
counts how often that happened. Motion embeddings are remembered by the bytes of the motion
(`cache_size` of them), so the real motions of a replication are embedded once for all rows and
tasks; the evaluator's output does not depend on the batch a motion is in, so this changes no
number.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Sequence

import numpy as np
import torch

from mgpt.evaluator.checkpoint import LoadedEvaluator
from mgpt.evaluator.words import encode_captions


class EmbeddingError(ValueError):
    """A caption or motion that cannot be embedded (no tagger for raw text, wrong feature size)."""


class Embedder:
    def __init__(
        self,
        evaluator: LoadedEvaluator,
        batch_size: int = 64,
        device: str | torch.device = "cpu",
        cache_size: int = 20_000,
    ) -> None:
        self.evaluator = evaluator
        self.cache_size = cache_size
        self._cache: OrderedDict[bytes, torch.Tensor] = OrderedDict()
        self.model = evaluator.model.to(device).eval()
        self.batch_size, self.device = batch_size, torch.device(device)
        self.unit = self.model.cfg.unit_length
        self.short_motions = 0

    @property
    def tagger(self):
        return self.evaluator.tagger

    def tag(self, text: str) -> list[str]:
        """ "lemma/POS" tokens of a raw caption (generated captions have no dataset tokens)."""
        if self.tagger is None:
            raise EmbeddingError(
                "scoring raw captions needs a caption tagger: the evaluator folder has no tagger.json; "
                "pass one (--tagger) or shards whose train captions carry word/POS tokens"
            )
        return self.tagger.tag(text)

    @torch.no_grad()
    def captions(self, token_lists: Sequence[Sequence[str]]) -> torch.Tensor:
        """(N, E) embeddings of captions given as "lemma/POS" tokens."""
        out = []
        for start in range(0, len(token_lists), self.batch_size):
            chunk = [list(t) for t in token_lists[start : start + self.batch_size]]
            enc = encode_captions(chunk, self.evaluator.vocab, self.model.cfg.max_words)
            out.append(
                self.model.encode_text(
                    enc.pos_onehot.to(self.device), enc.lengths.to(self.device), word_ids=enc.word_ids.to(self.device)
                )
                .double()
                .cpu()
            )
        return torch.cat(out) if out else torch.zeros(0, self.model.cfg.embed_dim, dtype=torch.float64)

    def texts(self, texts: Sequence[str]) -> torch.Tensor:
        """(N, E) embeddings of raw caption strings (tagged first)."""
        return self.captions([self.tag(t) for t in texts])

    def _prepare(self, features: np.ndarray) -> np.ndarray:
        feats = np.asarray(features, dtype=np.float32)
        if feats.ndim != 2 or feats.shape[1] != self.model.cfg.feature_dim:
            raise EmbeddingError(
                f"a motion of shape {feats.shape} cannot be scored: the evaluator reads "
                f"(T, {self.model.cfg.feature_dim}) features"
            )
        if feats.shape[0] == 0:
            raise EmbeddingError("a motion has no frames")
        if feats.shape[0] < self.unit:
            self.short_motions += 1
            feats = np.concatenate([feats, np.repeat(feats[-1:], self.unit - feats.shape[0], 0)])
        return np.asarray(self.evaluator.normalizer.normalize(feats), dtype=np.float32)

    @staticmethod
    def _key(motion: np.ndarray) -> bytes:
        arr = np.ascontiguousarray(motion)
        return hashlib.sha1(str((arr.shape, arr.dtype.str)).encode() + arr.tobytes()).digest()

    def motions(self, motions: Sequence[np.ndarray]) -> torch.Tensor:
        """(N, E) embeddings of un-normalised (T, D) motions."""
        keys = [self._key(m) for m in motions]
        todo = list(dict.fromkeys(k for k in keys if k not in self._cache))
        first = {k: i for i, k in reversed(list(enumerate(keys)))}
        fresh = self._embed([motions[first[k]] for k in todo])
        for key, row in zip(todo, fresh):
            self._cache[key] = row
        rows = []
        for key in keys:
            self._cache.move_to_end(key)
            rows.append(self._cache[key])
        while len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return torch.stack(rows) if rows else torch.zeros(0, self.model.cfg.embed_dim, dtype=torch.float64)

    @torch.no_grad()
    def _embed(self, motions: Sequence[np.ndarray]) -> list[torch.Tensor]:
        out: list[torch.Tensor] = []
        for start in range(0, len(motions), self.batch_size):
            chunk = [self._prepare(m) for m in motions[start : start + self.batch_size]]
            lengths = torch.tensor([len(m) for m in chunk], dtype=torch.long)
            batch = torch.zeros(len(chunk), int(lengths.max()), chunk[0].shape[1])
            for i, m in enumerate(chunk):
                batch[i, : len(m)] = torch.from_numpy(m)
            out.extend(self.model.encode_motion(batch.to(self.device), lengths.to(self.device)).double().cpu())
        return out
