"""One generation API for every task: prompts from the templates, batched decoding in greedy,
sampling or beam mode under the task constraints of `constraints.py`, and results that always
parse. Greedy and sampling run the lean decode loop of `lean_decode.py` (same tokens as
transformers' `generate()`, 1.6x to 1.8x as fast at batch 1 on CPU, about 2x with `compile_decoder`:
benchmarks/bench_generate.py); beam search runs `generate()`.

Each task is decoded with its own settings (`DecodingConfig.for_task`: by default motion answers
sampled, text answers greedy, as the paper); requests of one call that decode differently are
generated in separate batches and returned in request order.

Motion answers can be turned into features and joints: pass `decode_codes`, a callable taking a
list of 1-D LongTensors of codes and returning un-normalised (T, D) feature arrays (the VQ-VAE
decoder followed by de-normalisation), and `skeleton` ("humanml3d" | "kit") for joints.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields

import numpy as np
import torch
from transformers import GenerationConfig, LogitsProcessorList, T5ForConditionalGeneration

from mgpt.lm.config import CompletionConfig, DecodingConfig, DecodingMode, LMConfig, TaskDecoding
from mgpt.lm.constraints import TaskConstraintProcessor
from mgpt.lm.lean_decode import LeanDecoder, Sampling
from mgpt.lm.templates import TemplateSample, answer_kind, fill_input, split_for_task
from mgpt.lm.vocab import MASKED_CODE, MotionVocab
from mgpt.motion import features_to_joints

DecodeCodes = Callable[[list[torch.LongTensor]], list[np.ndarray]]
# Tasks whose motion answer has the requested duration: exactly num_frames, or within
# [min_frames, max_frames] for the range phrasings ("at least", "at most", "between").
LENGTH_TASKS = frozenset({"t2m_frames", "t2m_seconds", "frames2m", "seconds2m"})
MODES = tuple(m.value for m in DecodingMode)
# How greedy and sampled answers are decoded: the lean loop, or transformers' generate() (the
# reference the lean loop is tested and benchmarked against).
DECODERS = ("lean", "generate")


class GenerationError(ValueError):
    """A request that cannot be served: unknown mode, missing input, prompt too long, ..."""


@dataclass
class GenerationRequest:
    """One query. `codes`: the input motion (m2t, m2length, prediction: the whole motion, of
    which the first 20% is shown; in-between: the whole motion, whose middle is masked).
    `num_frames`: the requested (or, for motion inputs, the true) length in frames at `fps`;
    a length in seconds is num_frames = seconds * fps. `min_frames` / `max_frames` (0: none)
    bound a motion answer of a length task, for the templates that state a range. `prompt`
    replaces the template's text."""

    task: str
    caption: str = ""
    codes: Sequence[int] = ()
    num_frames: int = 0
    fps: float = LMConfig.fps
    min_frames: int = 0
    max_frames: int = 0
    template_id: int = 0
    split: str = "train"
    prompt: str | None = None


@dataclass
class GenerationResult:
    task: str
    prompt: str
    text: str
    codes: torch.LongTensor  # (N,) motion codes; empty for a text answer
    token_ids: list[int]
    issues: list[str] = field(default_factory=list)  # parser repairs; empty when well formed
    features: np.ndarray | None = None  # (T, D) from decode_codes
    joints: np.ndarray | None = None  # (T, J, 3) from features_to_joints


class MotionGenerator:
    """Serves GenerationRequests with one model and one vocabulary."""

    def __init__(
        self,
        model: T5ForConditionalGeneration,
        vocab: MotionVocab,
        decode_codes: DecodeCodes | None = None,
        skeleton: str | None = None,
        frames_per_code: int = LMConfig.frames_per_code,
        max_source_len: int = LMConfig.max_source_len,
        completion: CompletionConfig | None = None,
        decoder: str = "lean",
        compile_decoder: bool = False,
    ):
        if decoder not in DECODERS:
            raise GenerationError(f"decoder must be one of {DECODERS}, got {decoder!r}")
        self.model, self.vocab, self.decoder = model, vocab, decoder
        # torch.compile the lean loop's decoder step (lean_decode.py). Off by default: on CPU a
        # compile costs tens of seconds per (batch size, answer budget bucket), which pays only
        # over hundreds of answers (benchmarks/bench_generate.py, docs/performance.md).
        self.compile_decoder = compile_decoder
        self._lean: LeanDecoder | None = None  # made on first use, so its compiled graphs are kept
        self.decode_codes, self.skeleton = decode_codes, skeleton
        self.frames_per_code, self.max_source_len = frames_per_code, max_source_len
        self.completion = completion or CompletionConfig()
        if skeleton is not None and decode_codes is None:
            raise GenerationError("joints need features: give decode_codes together with skeleton")

    # ---- prompts and bounds ----------------------------------------------------------------

    def prompt_for(self, request: GenerationRequest) -> str:
        if request.prompt is not None:
            return request.prompt
        sample = TemplateSample(
            request.caption,
            request.codes,
            request.num_frames,
            request.fps,
            request.min_frames,
            request.max_frames,
            self.frames_per_code,
        )
        return fill_input(request.task, request.template_id, sample, self.vocab, request.split, self.completion)

    def code_bounds(self, request: GenerationRequest, cfg: DecodingConfig) -> tuple[int, int]:
        """[min, max] codes of a motion answer."""
        if request.task == "inbetween":
            n = len(split_for_task("inbetween", request.codes, self.completion)[1])
            return n, n
        if request.task in LENGTH_TASKS and (request.min_frames > 0 or request.max_frames > 0):
            return self._range_bounds(request, cfg)
        frames = request.num_frames
        if request.task == "prediction":
            if frames <= 0:
                return cfg.min_motion_codes, cfg.max_motion_codes
            given = len(split_for_task("prediction", request.codes, self.completion)[0])
            frames -= given * self.frames_per_code
        elif request.task not in LENGTH_TASKS or frames <= 0:
            return cfg.min_motion_codes, cfg.max_motion_codes
        exact = frames / self.frames_per_code
        low = max(1, math.floor(exact) - cfg.length_slack_codes)
        return low, max(low, math.ceil(exact) + cfg.length_slack_codes)

    def _range_bounds(self, request: GenerationRequest, cfg: DecodingConfig) -> tuple[int, int]:
        """Codes whose frames lie inside [min_frames, max_frames]: never more frames than
        max_frames, never fewer than min_frames (whole codes of frames_per_code frames)."""
        fpc = self.frames_per_code
        low = math.ceil(request.min_frames / fpc) if request.min_frames > 0 else cfg.min_motion_codes
        high = request.max_frames // fpc if request.max_frames > 0 else max(low, cfg.max_motion_codes)
        if high < max(low, 1):
            raise GenerationError(
                f"no whole number of motion codes ({fpc} frames each) lies between {request.min_frames or 0} and "
                f"{request.max_frames or 'any number of'} frames"
            )
        return max(low, 1), high

    # ---- decoding ----------------------------------------------------------------------------

    def task_decoding(self, request: GenerationRequest, cfg: DecodingConfig) -> TaskDecoding:
        """The settings the request's task is decoded with under `cfg`."""
        return cfg.for_task(request.task, answer_kind(request.task))

    def generation_config(self, cfg: TaskDecoding, max_new_tokens: int) -> GenerationConfig:
        if cfg.mode not in MODES:
            raise GenerationError(f"decoding mode must be one of {MODES}, got {cfg.mode!r}")
        common = dict(
            max_new_tokens=max_new_tokens,
            pad_token_id=self.vocab.pad_id,
            eos_token_id=self.vocab.eos_id,
            decoder_start_token_id=self.model.config.decoder_start_token_id,
            use_cache=True,
        )
        if cfg.mode == "greedy":
            return GenerationConfig(do_sample=False, num_beams=1, **common)
        if cfg.mode == "beam":
            if cfg.num_beams < 2:
                raise GenerationError(f"beam search needs num_beams >= 2, got {cfg.num_beams}")
            return GenerationConfig(do_sample=False, num_beams=cfg.num_beams, early_stopping=True, **common)
        if cfg.temperature <= 0 or not 0 < cfg.top_p <= 1 or cfg.top_k < 0:
            raise GenerationError(f"sampling needs temperature > 0, 0 < top_p <= 1, top_k >= 0; got {cfg}")
        return GenerationConfig(do_sample=True, temperature=cfg.temperature, top_k=cfg.top_k, top_p=cfg.top_p, **common)

    @torch.no_grad()
    def generate(
        self, requests: Sequence[GenerationRequest], cfg: DecodingConfig | None = None, batch_size: int = 32
    ) -> list[GenerationResult]:
        cfg = cfg or DecodingConfig()
        if cfg.seed is not None:
            torch.manual_seed(cfg.seed)
        groups: dict[tuple, tuple[TaskDecoding, list[int]]] = {}
        for i, request in enumerate(requests):
            decoding = self.task_decoding(request, cfg)
            key = tuple(getattr(decoding, f.name) for f in fields(TaskDecoding))
            groups.setdefault(key, (decoding, []))[1].append(i)
        results: list[GenerationResult | None] = [None] * len(requests)
        for decoding, rows in groups.values():
            for start in range(0, len(rows), batch_size):
                chunk = rows[start : start + batch_size]
                answers = self._generate_batch([requests[i] for i in chunk], cfg, decoding)
                for i, answer in zip(chunk, answers):
                    results[i] = answer
        done = [r for r in results if r is not None]
        self._decode_motion(done)
        return done

    def _generate_batch(
        self, requests: list[GenerationRequest], cfg: DecodingConfig, decoding: TaskDecoding
    ) -> list[GenerationResult]:
        prompts = [self.prompt_for(r) for r in requests]
        is_motion = [answer_kind(r.task) == "motion" for r in requests]
        bounds = [self.code_bounds(r, cfg) if m else (0, 1) for r, m in zip(requests, is_motion)]
        # som + codes + eom + eos; text answers get the configured budget.
        budget = max(max_c + 3 if m else cfg.max_new_tokens for (_, max_c), m in zip(bounds, is_motion))
        batch = self.vocab.tokenizer(prompts, padding=True, return_tensors="pt")
        if batch.input_ids.shape[1] > self.max_source_len:
            raise GenerationError(
                f"a prompt has {batch.input_ids.shape[1]} tokens, more than max_source_len={self.max_source_len}"
            )
        device = next(self.model.parameters()).device
        processor = TaskConstraintProcessor(
            self.vocab,
            self.model.config.vocab_size,
            torch.tensor(is_motion),
            torch.tensor([b[0] for b in bounds]),
            torch.tensor([b[1] for b in bounds]),
        )
        config = self.generation_config(decoding, budget)  # also checks the settings
        input_ids, attention_mask = batch.input_ids.to(device), batch.attention_mask.to(device)
        if self.decoder == "lean" and decoding.mode != "beam":
            sampling = None
            if decoding.mode == "sample":
                sampling = Sampling(decoding.temperature, decoding.top_k, decoding.top_p)
            if self._lean is None:
                self._lean = LeanDecoder(self.model, compile=self.compile_decoder)
            out = self._lean.decode(input_ids, attention_mask, processor, budget, sampling)
        else:
            out = self.model.generate(
                input_ids=input_ids,
                attention_mask=attention_mask,
                generation_config=config,
                logits_processor=LogitsProcessorList([processor]),
            )
        results = []
        for request, prompt, ids, motion in zip(requests, prompts, out.cpu().tolist(), is_motion):
            parsed = self.vocab.parse(ids)
            issues = list(parsed.issues)
            codes = [c for c in parsed.codes if c != MASKED_CODE]
            if len(codes) != len(parsed.codes):
                issues.append("mask tokens in the answer left out of the codes")
            if motion and not parsed.has_motion:
                issues.append("no motion in a motion answer")
            if not motion and parsed.has_motion:
                issues.append("motion in a text answer")
            results.append(
                GenerationResult(
                    task=request.task,
                    prompt=prompt,
                    text=parsed.text,
                    codes=torch.tensor(codes if motion else [], dtype=torch.long),
                    token_ids=ids,
                    issues=issues,
                )
            )
        return results

    def _decode_motion(self, results: list[GenerationResult]) -> None:
        if self.decode_codes is None:
            return
        with_motion = [r for r in results if len(r.codes) > 0]
        if not with_motion:
            return
        features = self.decode_codes([r.codes for r in with_motion])
        if len(features) != len(with_motion):
            raise GenerationError(f"decode_codes returned {len(features)} arrays for {len(with_motion)} motions")
        for result, feats in zip(with_motion, features):
            result.features = np.asarray(feats)
        if self.skeleton is not None:
            for result in with_motion:
                result.joints = np.asarray(features_to_joints(result.features, skeleton=self.skeleton))
