"""What the protocol evaluates: anything that implements `Generator`.

Motions cross this interface as un-normalised (T, D) feature arrays, as the shards store them.

- `t2m(captions, lengths)`: one motion per caption; `lengths` holds the ground-truth frame
  counts, or is None when the model is to choose the length itself (the paper protocol does so
  and cuts each answer to the ground-truth length before scoring it).
- `m2t(features)`: one caption per motion.
- `predict(features, keep)`: each motion continued from its first `keep` fraction; returns the
  whole motion (the given frames followed by the generated ones).
- `inbetween(features, keep)`: the first and last `keep` of each motion kept, the middle
  generated; returns the whole motion.

Optional hooks: `use_protocol(name)` (called once by the protocol with "paper" or "length", see
`mgpt.eval.protocols`; a model picks its decoding from it), `decoding_report(tasks)` (the
decoding of each task, recorded in metrics.json and the table captions), `set_seed(seed)`
(called at the start of every replication, so sampling models are reproducible), `multimodal()`
(the generator MultiModality draws its repeated answers from: a deterministic decoder would
score 0 by construction) and `observe(samples)` (called before every request with the
`EvalSample`s the request is about: oracles use it; a real model must not).
`GroundTruthGenerator` is the oracle that gives the Real row; `NoiseGenerator` is a floor;
`BundleGenerator` serves a `MotionGPT`.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
import torch

from mgpt.eval.errors import ProtocolInputError
from mgpt.eval.protocol_data import EvalSample, completion_window
from mgpt.eval.protocols import (
    LENGTH_DECODING,
    MULTIMODALITY_SAMPLING,
    PAPER,
    PAPER_DECODING,
    PAPER_SAMPLING,
    check_protocol,
)
from mgpt.lm.generate import GenerationRequest
from mgpt.lm.templates import INBETWEEN_KEPT, PREDICTION_GIVEN, split_for_task
from mgpt.lm.vocab import MASKED_CODE
from mgpt.motion.normalizer import Normalizer
from mgpt.progress import progress

if TYPE_CHECKING:
    from mgpt.lm.config import DecodingConfig


@runtime_checkable
class Generator(Protocol):
    def t2m(self, captions: list[str], lengths: list[int] | None) -> list[np.ndarray]: ...

    def m2t(self, features: list[np.ndarray]) -> list[str]: ...

    def predict(self, features: list[np.ndarray], keep: float) -> list[np.ndarray]: ...

    def inbetween(self, features: list[np.ndarray], keep: float) -> list[np.ndarray]: ...


class GeneratorError(RuntimeError):
    """A generator returned something the protocol cannot score (wrong count, shape, ...)."""


class GroundTruthGenerator:
    """Answers every request with the ground truth of the observed samples (the Real row)."""

    def __init__(self) -> None:
        self._samples: list[EvalSample] = []

    def observe(self, samples: Sequence[EvalSample]) -> None:
        self._samples = list(samples)

    def _check(self, count: int) -> list[EvalSample]:
        if count != len(self._samples):
            raise GeneratorError(f"GroundTruthGenerator observed {len(self._samples)} samples but got {count} requests")
        return self._samples

    def t2m(self, captions: list[str], lengths: list[int] | None) -> list[np.ndarray]:
        samples = self._check(len(captions))
        if any(s.caption != c for s, c in zip(samples, captions)):
            raise GeneratorError("GroundTruthGenerator got captions other than those it observed")
        return [s.features for s in samples]

    def m2t(self, features: list[np.ndarray]) -> list[str]:
        return [s.caption for s in self._check(len(features))]

    def predict(self, features: list[np.ndarray], keep: float) -> list[np.ndarray]:
        return [np.asarray(f) for f in features]

    def inbetween(self, features: list[np.ndarray], keep: float) -> list[np.ndarray]:
        return [np.asarray(f) for f in features]


class NoiseGenerator:
    """Gaussian noise in normalised space (de-normalised with `normalizer`), random-word captions."""

    WORDS = ("a", "person", "the", "walks", "moves", "arm", "left", "right", "jumps", "slowly", "turns", "and")

    def __init__(self, normalizer: Normalizer, seed: int = 0, default_frames: int = 60, scale: float = 1.0) -> None:
        self.normalizer, self.default_frames, self.scale = normalizer, default_frames, scale
        self.rng = np.random.default_rng(seed)

    def set_seed(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def _noise(self, frames: int) -> np.ndarray:
        z = self.rng.normal(0.0, self.scale, (frames, self.normalizer.dim))
        return np.asarray(self.normalizer.denormalize(z), dtype=np.float32)

    def t2m(self, captions: list[str], lengths: list[int] | None) -> list[np.ndarray]:
        frames = lengths if lengths is not None else [self.default_frames] * len(captions)
        return [self._noise(int(n)) for n in frames]

    def m2t(self, features: list[np.ndarray]) -> list[str]:
        return [" ".join(self.rng.choice(self.WORDS, size=6)) for _ in features]

    def _replace(self, features: list[np.ndarray], task: str, keep: float) -> list[np.ndarray]:
        out = []
        for f in features:
            first, stop = completion_window(len(f), task, keep)
            g = np.array(f, dtype=np.float32)
            g[first:stop] = self._noise(stop - first)
            out.append(g)
        return out

    def predict(self, features: list[np.ndarray], keep: float) -> list[np.ndarray]:
        return self._replace(features, "prediction", keep)

    def inbetween(self, features: list[np.ndarray], keep: float) -> list[np.ndarray]:
        return self._replace(features, "inbetween", keep)


class BundleGenerator:
    """A `MotionGPT` bundle through the one generation API (`mgpt.lm.generate`), batched.

    Lengths given to t2m use the "t2m_frames" task (the true length stated in frames); without
    lengths the plain "t2m" task lets the model choose. Prediction and in-between use the task
    templates, which fix the given fractions (20% / 25%); other `keep` values are refused.

    Decoding: under `protocol="paper"` each task decodes as the paper's evaluation does
    (`PAPER_DECODING`) and prediction is not told the motion's length; under "length" every task
    decodes greedily and prediction continues to the true length (the behaviour before named
    protocols). `decoding` keyword arguments (DecodingConfig fields, e.g.
    mode="greedy") override both for every task; under "paper", mode="sample" samples with the
    paper's settings.
    """

    def __init__(
        self, bundle: Any, batch_size: int = 32, show_progress: bool = False, protocol: str = PAPER, **decoding: Any
    ) -> None:
        self.bundle, self.batch_size, self.show_progress = bundle, batch_size, show_progress
        replace(bundle.spec.lm.decoding, **decoding)  # an unknown DecodingConfig field fails here, not mid-run
        self._overrides = dict(decoding)
        self._multimodal_overrides: dict[str, Any] = {}
        self.use_protocol(protocol)
        self.set_seed(self.decoding_for("t2m").seed or 0)
        self._counts = {"empty_motion_answers": 0}

    def use_protocol(self, protocol: str) -> None:
        check_protocol(protocol)
        self.protocol = protocol

    def decoding_for(self, task: str) -> DecodingConfig:
        """The DecodingConfig of `task`'s answers: the protocol's settings < overrides
        (under "paper", an override to mode="sample" samples with the paper's settings)."""
        per_task = dict((PAPER_DECODING if self.protocol == PAPER else LENGTH_DECODING).get(task, {}))
        if self.protocol == PAPER and self._overrides.get("mode") == "sample":
            per_task.update(PAPER_SAMPLING)
        return replace(self.bundle.spec.lm.decoding, **{**per_task, **self._overrides, **self._multimodal_overrides})

    def decoding_report(self, tasks: Sequence[str]) -> dict[str, dict[str, Any]]:
        """Per generation task (and "multimodality" with t2m): the decoding settings that matter."""
        report = {
            task: _decoding_summary(self.decoding_for(task), task)
            for task in tasks
            if task in ("t2m", "m2t", "prediction", "inbetween")
        }
        if "t2m" in tasks:
            report["multimodality"] = _decoding_summary(self.multimodal().decoding_for("t2m"), "t2m")
        return report

    def multimodal(self) -> BundleGenerator:
        """Itself when text-to-motion samples; else the same bundle sampling (the protocol's
        MultiModality settings: the paper's sampling, or temperature 1 without top-k under
        "length"), on this generator's seed stream."""
        if self.decoding_for("t2m").mode == "sample":
            return self
        variant = copy.copy(self)  # shares the bundle, the seed stream and the counters
        variant._multimodal_overrides = dict(MULTIMODALITY_SAMPLING[self.protocol])
        return variant

    @property
    def empty_motion_answers(self) -> int:
        """Motion answers that held no motion and were scored as a still pose (reported by mgpt-eval)."""
        return self._counts["empty_motion_answers"]

    def set_seed(self, seed: int) -> None:
        # `generate` reseeds torch with the decoding seed on every call: each call draws a new seed
        # from this stream, so repeated requests (MultiModality) get different samples, reproducibly.
        self._seeds = np.random.default_rng(int(seed))

    def _generate(self, requests: list[Any], task: str) -> list[Any]:
        """`requests` answered with the decoding of protocol task `task` (t2m, m2t, prediction, inbetween)."""
        results: list[Any] = []
        starts = range(0, len(requests), self.batch_size)
        for start in progress(
            starts, desc=f"generating ({task})", unit="batches", leave=False, disable=not self.show_progress
        ):
            chunk = requests[start : start + self.batch_size]
            decoding = replace(self.decoding_for(task), seed=int(self._seeds.integers(0, 2**31 - 1)))
            results.extend(self.bundle.generator.generate(chunk, decoding, batch_size=self.batch_size))
        return results

    def _features(self, results: list[Any], frames_if_empty: list[int]) -> list[np.ndarray]:
        out = []
        for result, frames in zip(results, frames_if_empty):
            if result.features is None:  # no motion in the answer: a still pose keeps the batch scorable
                self._counts["empty_motion_answers"] += 1
                out.append(np.repeat(self.bundle.normalizer.mean[None].astype(np.float32), max(4, frames), 0))
            else:
                out.append(np.asarray(result.features, dtype=np.float32))
        return out

    def t2m(self, captions: list[str], lengths: list[int] | None) -> list[np.ndarray]:
        fps = self.bundle.spec.fps
        if lengths is None:
            requests = [GenerationRequest("t2m", caption=c, fps=fps) for c in captions]
        else:
            requests = [
                GenerationRequest("t2m_frames", caption=c, num_frames=int(n), fps=fps)
                for c, n in zip(captions, lengths)
            ]
        return self._features(self._generate(requests, "t2m"), list(lengths or [4] * len(captions)))

    def m2t(self, features: list[np.ndarray]) -> list[str]:
        fpc, fps = self.bundle.spec.frames_per_code, self.bundle.spec.fps
        requests = []
        for f in features:
            codes = self.bundle.encode_motion(f)
            requests.append(GenerationRequest("m2t", codes=codes, num_frames=len(codes) * fpc, fps=fps))
        return [r.text for r in self._generate(requests, "m2t")]

    def _complete(self, task: str, features: list[np.ndarray], keep: float, expected: float) -> list[np.ndarray]:
        if abs(keep - expected) > 1e-9:
            raise ProtocolInputError(f"the LM's {task} templates keep {expected:g} of the motion; got keep={keep:g}")
        fpc, fps = self.bundle.spec.frames_per_code, self.bundle.spec.fps
        all_codes = [self.bundle.encode_motion(f) for f in features]
        # The paper's prediction is not told how long the motion is (the answer is then cut or
        # extended to it by the protocol); num_frames=0 leaves the answer's length free.
        told = task != "prediction" or self.protocol != PAPER
        requests = [
            GenerationRequest(task, codes=c, num_frames=len(c) * fpc if told else 0, fps=fps) for c in all_codes
        ]
        results = self._generate(requests, task)
        full = []
        for codes, result in zip(all_codes, results):
            source, _ = split_for_task(task, codes)
            generated = result.codes.tolist()
            if task == "prediction":
                full.append(list(source) + generated)
            else:
                kept = source.index(MASKED_CODE)
                full.append(codes[:kept] + generated + codes[len(codes) - kept :])
        return self.bundle.decode_codes([torch.tensor(c, dtype=torch.long) for c in full])

    def predict(self, features: list[np.ndarray], keep: float) -> list[np.ndarray]:
        return self._complete("prediction", features, keep, PREDICTION_GIVEN)

    def inbetween(self, features: list[np.ndarray], keep: float) -> list[np.ndarray]:
        return self._complete("inbetween", features, keep, INBETWEEN_KEPT)


def _decoding_summary(decoding: DecodingConfig, task: str) -> dict[str, Any]:
    """The settings that shape the answers of protocol task `task` (the call's overrides resolved
    against the task's own settings)."""
    text = task == "m2t"
    effective = decoding.for_task(task, "text" if text else "motion")
    out: dict[str, Any] = {"mode": str(effective.mode)}
    if effective.mode == "sample":
        out.update(temperature=effective.temperature, top_k=effective.top_k, top_p=effective.top_p)
    elif effective.mode == "beam":
        out["num_beams"] = effective.num_beams
    if text:
        out["max_new_tokens"] = decoding.max_new_tokens
    return out
