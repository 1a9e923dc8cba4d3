"""`MotionGPT`: the motion tokenizer, the language model, the vocabulary and the feature
statistics of one bundle, serving every task through `mgpt.lm.generate.MotionGenerator`.

Loading needs torch, transformers, safetensors and numpy only: nothing of the training stack
(Lightning, Hydra) is imported on this path (tests/test_bundle.py checks sys.modules).

Motions go in as features (T, D) or joints (T, J, 3) of the bundle's skeleton (un-normalised, as
the dataset stores them); they are normalised with the bundle's statistics and tokenised by the
VQ-VAE. Generated codes are decoded by the VQ-VAE and de-normalised. For prediction and
in-between the given and generated codes are decoded together as one sequence, so the output is
one continuous motion whose given frames are marked in `MotionOutput.given`.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from transformers import T5ForConditionalGeneration

from mgpt.bundle.card import write_model_card
from mgpt.bundle.errors import BundleError, MotionInputError, RequestError
from mgpt.bundle.hub import push_folder, resolve_bundle
from mgpt.bundle.motion_io import MotionInput, identify_motion, write_motion
from mgpt.bundle.spec import LM_DIR, STATS_FILE, VQ_FILE, BundleSpec, verify_manifest, write_manifest
from mgpt.devices import resolve_device
from mgpt.lm.config import TASK_DECODING_FIELDS, DecodingConfig, DecodingMode, TaskDecoding
from mgpt.lm.constraints import TaskConstraintProcessor
from mgpt.lm.generate import GenerationRequest, GenerationResult, MotionGenerator
from mgpt.lm.templates import PLACEHOLDERS, answer_kind, format_seconds, get_template, template_ids
from mgpt.lm.vocab import MASKED_CODE, MotionVocab, VocabError
from mgpt.motion import MotionError, features_to_joints, joints_to_features
from mgpt.motion.normalizer import Normalizer
from mgpt.motion.skeleton import HUMANML3D
from mgpt.progress import quiet_library_bars
from mgpt.vq import MotionVQVAE

# Stands for the given motion inside a free-form instruction (`ask`).
MOTION_PLACEHOLDER = "<motion>"
ANSWERS = ("auto", "motion", "text")
MAX_SAMPLES = 64


@dataclass
class MotionOutput(GenerationResult):
    """A generation result with what is needed to save it: skeleton, frame rate and, for
    prediction / in-between, the (T,) mask of frames that were given rather than generated."""

    skeleton: str = HUMANML3D.name
    fps: float = HUMANML3D.fps
    given: np.ndarray | None = None
    # What the motion shows, for titles of renders (the user's description for text-to-motion).
    label: str | None = None

    @property
    def has_motion(self) -> bool:
        return self.features is not None

    @property
    def num_frames(self) -> int:
        return 0 if self.features is None else int(self.features.shape[0])

    @property
    def seconds(self) -> float:
        return self.num_frames / self.fps

    def save(self, path: str | Path) -> Path:
        """Write the motion by suffix: .gif, .mp4, .png, .bvh, .joints.npy or .npy (features)."""
        return write_motion(
            path,
            self.skeleton,
            self.fps,
            self.features,
            self.joints,
            caption=self.label or self.text or None,
            given=self.given,
        )


class MotionGPT:
    """Text-to-motion, captioning, prediction, in-between and free-form instructions."""

    def __init__(
        self,
        vq: MotionVQVAE,
        lm: T5ForConditionalGeneration,
        vocab: MotionVocab,
        normalizer: Normalizer,
        spec: BundleSpec,
        compile_decoder: bool = False,
    ):
        spec.check()
        if vq.codebook_size != spec.codebook_size or vocab.codebook_size != spec.codebook_size:
            raise BundleError(
                f"codebook sizes differ: bundle {spec.codebook_size}, tokenizer {vq.codebook_size}, "
                f"vocabulary {vocab.codebook_size}"
            )
        if lm.config.vocab_size < len(vocab):
            raise BundleError(
                f"the language model has {lm.config.vocab_size} embeddings for a vocabulary of {len(vocab)}"
            )
        if normalizer.dim != spec.feature_dim:
            raise BundleError(
                f"feature statistics have {normalizer.dim} dims, the bundle's features {spec.feature_dim}"
            )
        self.vq, self.lm, self.vocab, self.normalizer, self.spec = vq.eval(), lm.eval(), vocab, normalizer, spec
        self.generator = MotionGenerator(
            lm,
            vocab,
            decode_codes=self.decode_codes,
            skeleton=spec.skeleton,
            frames_per_code=spec.frames_per_code,
            max_source_len=spec.lm.max_source_len,
            completion=spec.lm.completion,
            compile_decoder=compile_decoder,
        )

    # ---- loading and saving ---------------------------------------------------------------------

    @classmethod
    def from_pretrained(
        cls,
        repo_id_or_path: str | Path,
        device: str | torch.device = "auto",
        verify: bool = True,
        revision: str | None = None,
        cache_dir: str | Path | None = None,
        local_files_only: bool = False,
        compile_decoder: bool = False,
    ) -> MotionGPT:
        """Load a bundle folder (see mgpt/bundle/spec.py) or a Hugging Face Hub repo id ('owner/name',
        at `revision`, through `cache_dir`; the local Hub cache serves it offline). `verify` checks
        every file against the sha256 of manifest.json first. `device`: "auto" (CUDA when
        available), "cpu", "cuda:0"... `compile_decoder`: torch.compile the lean decoder's step
        (pays over hundreds of answers, e.g. an evaluation; see MotionGenerator)."""
        device = resolve_device(device)  # a bad --device fails before anything is loaded
        quiet_library_bars()
        folder = resolve_bundle(
            repo_id_or_path, revision=revision, cache_dir=cache_dir, local_files_only=local_files_only
        )
        if not folder.is_dir():
            raise BundleError(f"no model bundle at {folder} (make one with `mgpt export CHECKPOINT_DIR -o {folder}`)")
        spec = BundleSpec.load(folder)
        if verify:
            verify_manifest(folder)
        vq = MotionVQVAE(spec.vq)
        try:
            vq.load_state_dict(load_file(str(folder / VQ_FILE)), strict=True)
        except (OSError, RuntimeError) as err:
            raise BundleError(f"cannot load the motion tokenizer from {folder / VQ_FILE}: {err}") from None
        try:
            vocab = MotionVocab.from_pretrained(folder / LM_DIR)
            lm = T5ForConditionalGeneration.from_pretrained(str(folder / LM_DIR))
        except (OSError, VocabError) as err:
            raise BundleError(f"cannot load the language model from {folder / LM_DIR}: {err}") from None
        try:
            normalizer = Normalizer.from_file(folder / STATS_FILE)
        except (OSError, MotionError) as err:
            raise BundleError(f"cannot load the feature statistics {folder / STATS_FILE}: {err}") from None
        return cls(vq, lm, vocab, normalizer, spec, compile_decoder=compile_decoder).to(device)

    def save_pretrained(
        self,
        folder: str | Path,
        overwrite: bool = False,
        sources: list[dict[str, Any]] | None = None,
        producer: str = "MotionGPT.save_pretrained",
    ) -> Path:
        """Write the bundle atomically (into `<folder>.partial`, then renamed)."""
        quiet_library_bars()
        target = Path(folder)
        if target.exists() and (not target.is_dir() or any(target.iterdir())) and not overwrite:
            raise BundleError(f"{target} exists and is not empty (pass overwrite=True / --force to replace it)")
        partial = target.with_name(target.name + ".partial")
        if partial.exists():
            shutil.rmtree(partial)
        partial.mkdir(parents=True)
        self.spec.save(partial)
        state = {k: v.detach().cpu().contiguous() for k, v in self.vq.state_dict().items()}
        save_file(state, str(partial / VQ_FILE), metadata={"format": "pt"})
        self.lm.save_pretrained(str(partial / LM_DIR))
        self.vocab.save_pretrained(partial / LM_DIR)
        self.normalizer.save(partial / STATS_FILE)
        write_manifest(partial, producer, list(sources or []))
        write_model_card(partial, self.spec, name=target.resolve().name)  # after the manifest: not hashed
        if target.exists():
            shutil.rmtree(target) if target.is_dir() else target.unlink()
        partial.rename(target)
        return target

    def push_to_hub(
        self,
        repo_id: str,
        *,
        private: bool | None = None,
        token: str | None = None,
        revision: str | None = None,
        commit_message: str = "Upload mgpt bundle",
        api: Any = None,
    ) -> str:
        """Upload this model as a bundle (with its model card) to the Hub repo `repo_id`, one commit;
        returns the commit URL. `api`: a huggingface_hub.HfApi to use instead of a new one."""
        with tempfile.TemporaryDirectory() as tmp:
            folder = self.save_pretrained(Path(tmp) / repo_id.split("/")[-1])
            return push_folder(
                folder, repo_id, private=private, token=token, revision=revision, commit_message=commit_message, api=api
            )

    def to(self, device: str | torch.device) -> MotionGPT:
        device = resolve_device(device)
        self.vq.to(device)
        self.lm.to(device)
        return self

    @property
    def device(self) -> torch.device:
        return next(self.lm.parameters()).device

    # ---- motions <-> codes ------------------------------------------------------------------------

    def as_features(self, motion: Any, skeleton: str | None = None) -> np.ndarray:
        """A checked (T, D) feature array of this bundle's skeleton from features or joints."""
        m = motion if isinstance(motion, MotionInput) else identify_motion(motion, skeleton)
        if m.skeleton != self.spec.skeleton:
            raise MotionInputError(f"{m.source}: a {m.skeleton} motion; this model reads {self.spec.skeleton} motions")
        if m.kind == "features":
            return m.array
        if m.num_frames < 2:
            raise MotionInputError(f"{m.source}: joints need at least 2 frames to give features")
        try:
            return np.asarray(joints_to_features(m.array, skeleton=m.skeleton), dtype=np.float32)
        except MotionError as err:
            raise MotionInputError(f"{m.source}: cannot compute features from these joints: {err}") from None

    def encode_motion(self, motion: Any, skeleton: str | None = None) -> list[int]:
        """Features or joints -> the motion codes the language model reads."""
        features = self.as_features(motion, skeleton)
        frames, fpc = features.shape[0], self.spec.frames_per_code
        if frames < fpc:
            raise MotionInputError(f"the motion has {frames} frames; at least {fpc} are needed for one motion code")
        if frames > self.spec.max_frames + 1:
            raise MotionInputError(
                f"the motion has {frames} frames ({frames / self.spec.fps:.1f} s); this model reads at most "
                f"{self.spec.max_frames} frames ({self.spec.max_seconds:g} s)"
            )
        x = torch.as_tensor(self.normalizer.normalize(features), dtype=torch.float32, device=self.device)
        with torch.no_grad():
            codes, lengths = self.vq.encode(x[None])
        return codes[0, : int(lengths[0])].tolist()

    def decode_codes(self, sequences: list[torch.Tensor]) -> list[np.ndarray]:
        """Code sequences -> un-normalised (len * frames_per_code, D) float32 features."""
        fpc = self.spec.frames_per_code
        with torch.no_grad():
            batch = self.vq.decode([torch.as_tensor(s, dtype=torch.long, device=self.device) for s in sequences])
        out = []
        for codes, feats in zip(sequences, batch):
            normalised = feats[: len(codes) * fpc].float().cpu().numpy()
            out.append(np.asarray(self.normalizer.denormalize(normalised), dtype=np.float32))
        return out

    # ---- requests -----------------------------------------------------------------------------------

    def _decoding(self, task: str, answer: str, overrides: dict[str, Any], samples: int = 1) -> DecodingConfig:
        """The bundle's decoding for `task` (its per-task settings) with the call's overrides, pinned
        so that any request of the call decodes that way."""
        known = {f.name for f in fields(DecodingConfig)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise RequestError(f"unknown decoding options {unknown}; known: {sorted(known)}")
        cfg = replace(self.spec.lm.decoding, **overrides)
        settings = cfg.for_task(task, answer)
        if samples > 1 and "mode" not in overrides and settings.mode == DecodingMode.greedy:
            settings = replace(settings, mode=DecodingMode.sample)  # n identical greedy answers would be useless
        return replace(cfg, **{name: getattr(settings, name) for name in TASK_DECODING_FIELDS})

    def task_decoding(self, task: str) -> TaskDecoding:
        """How this bundle decodes `task` by default (its config's per-task settings)."""
        return self.spec.lm.decoding.for_task(task, answer_kind(task))

    def frames_for(self, seconds: Any, what: str = "seconds") -> int:
        """Seconds -> frames at the bundle's fps; RequestError outside (0, max_seconds]."""
        return self.spec.frames_for(seconds, what)

    @staticmethod
    def _text(text: Any, what: str) -> str:
        if not isinstance(text, str) or not text.strip():
            raise RequestError(f"the {what} is empty")
        return text.strip()

    def _output(
        self,
        result: GenerationResult,
        task: str | None = None,
        features: np.ndarray | None = None,
        given: np.ndarray | None = None,
    ) -> MotionOutput:
        values = {f.name: getattr(result, f.name) for f in fields(GenerationResult)}
        out = MotionOutput(**values, skeleton=self.spec.skeleton, fps=self.spec.fps, given=given)
        out.task = task or result.task
        if features is not None:
            out.features = features
            out.joints = np.asarray(features_to_joints(features, skeleton=self.spec.skeleton), dtype=np.float32)
        return out

    def _prompt_with_motion(self, task: str, codes: list[int], template_id: int) -> str:
        """A template's prompt showing exactly `codes` (the templates module would cut them the
        way the evaluation protocol does: 20% for prediction, its own 25% for in-between)."""
        frames = len(codes) * self.spec.frames_per_code
        values = {
            **dict.fromkeys(PLACEHOLDERS, ""),
            "motion": self.vocab.motion_to_string(codes),
            "frames": str(frames),
            "seconds": format_seconds(frames, self.spec.fps),
        }
        return get_template(task, template_id).input.format(**values)

    def _answer(self, prompt: str, motion: bool, bounds: tuple[int, int], cfg: DecodingConfig) -> GenerationResult:
        if motion:
            cfg = replace(cfg, min_motion_codes=bounds[0], max_motion_codes=bounds[1])
        # With an explicit prompt the task only chooses the answer grammar (motion or text).
        request = GenerationRequest("t2m" if motion else "m2t", prompt=prompt, fps=self.spec.fps)
        return self.generator.generate([request], cfg)[0]

    @staticmethod
    def _template(task: str, kind: str | None, template_id: Any) -> int:
        """The id of the `template_id`-th template of `task` making a length request of `kind`."""
        ids = template_ids(task, kind)
        if not isinstance(template_id, int) or not 0 <= template_id < len(ids):
            raise RequestError(
                f"template_id must be an integer in 0..{len(ids) - 1} for {task} with "
                f"{kind or 'no length'} phrasings, got {template_id!r}"
            )
        return ids[template_id]

    def _range_frames(self, min_seconds: Any, max_seconds: Any) -> dict[str, int]:
        """Frame bounds of a requested range: the answer has at least ceil(min * fps) and at most
        floor(max * fps) frames, so it never breaks the stated bound."""
        bounds = {}
        if min_seconds is not None:
            self.frames_for(min_seconds, "min_seconds")
            bounds["min_frames"] = math.ceil(float(min_seconds) * self.spec.fps - 1e-6)
        if max_seconds is not None:
            self.frames_for(max_seconds, "max_seconds")
            bounds["max_frames"] = math.floor(float(max_seconds) * self.spec.fps + 1e-6)
        if len(bounds) == 2 and bounds["min_frames"] > bounds["max_frames"]:
            raise RequestError(f"min_seconds={min_seconds} is above max_seconds={max_seconds}")
        return bounds

    @property
    def max_codes(self) -> int:
        return self.spec.max_frames // self.spec.frames_per_code

    # ---- tasks ----------------------------------------------------------------------------------------

    def generate(
        self,
        text: str,
        seconds: float | None = None,
        n: int = 1,
        template_id: int = 0,
        min_seconds: float | None = None,
        max_seconds: float | None = None,
        **decoding: Any,
    ) -> list[MotionOutput]:
        """`n` motions for a description, `seconds` long, or between `min_seconds` and
        `max_seconds` (either may be left out); default: the model's choice. The prompt is the
        `template_id`-th phrasing of that kind of request. Decoding options (mode, temperature,
        top_k, top_p, num_beams, seed) override the bundle's settings for text-to-motion; n > 1
        samples unless a mode is given."""
        caption = self._text(text, "prompt")
        if not isinstance(n, int) or not 1 <= n <= MAX_SAMPLES:
            raise RequestError(f"n must be an integer in 1..{MAX_SAMPLES}, got {n!r}")
        ranged = min_seconds is not None or max_seconds is not None
        if seconds is not None and ranged:
            raise RequestError("give either seconds or a range (min_seconds / max_seconds), not both")
        task = "t2m" if seconds is None and not ranged else "t2m_seconds"
        cfg = self._decoding(task, "motion", decoding, samples=n)
        lengths: dict[str, int] = {}
        if seconds is not None:
            lengths["num_frames"] = self.frames_for(seconds)
            kind = "exact"
        elif ranged:
            lengths = self._range_frames(min_seconds, max_seconds)
            kind = "at_most" if min_seconds is None else "at_least" if max_seconds is None else "between"
        else:
            cfg = replace(cfg, max_motion_codes=min(cfg.max_motion_codes, self.max_codes))
            kind = None
        request = GenerationRequest(
            task, caption=caption, fps=self.spec.fps, template_id=self._template(task, kind, template_id), **lengths
        )
        results = [self._output(r) for r in self.generator.generate([request] * n, cfg)]
        for result in results:
            result.label = caption
        return results

    def caption(self, motion: Any, skeleton: str | None = None, template_id: int = 0, **decoding: Any) -> MotionOutput:
        """Describe a motion (features or joints); the caption is `.text`."""
        codes = self.encode_motion(motion, skeleton)
        request = GenerationRequest(
            "m2t",
            codes=codes,
            num_frames=len(codes) * self.spec.frames_per_code,
            fps=self.spec.fps,
            template_id=template_id,
        )
        return self._output(self.generator.generate([request], self._decoding("m2t", "text", decoding))[0])

    def predict(
        self,
        motion: Any,
        seconds: float | None = None,
        skeleton: str | None = None,
        template_id: int = 0,
        **decoding: Any,
    ) -> MotionOutput:
        """Continue a motion by `seconds` (default: the model's choice, up to the longest motion).
        The output holds the given motion (re-decoded) followed by the continuation."""
        given = self.encode_motion(motion, skeleton)
        fpc = self.spec.frames_per_code
        if seconds is not None:
            codes = max(1, round(self.frames_for(seconds) / fpc))
            bounds = (codes, codes)
        else:
            room = self.max_codes - len(given)
            if room < 1:
                raise RequestError(
                    f"the motion already lasts {len(given) * fpc / self.spec.fps:g} s, the longest "
                    "this model makes; give the continuation's length in seconds"
                )
            bounds = (1, room)
        prompt = self._prompt_with_motion("prediction", given, template_id)
        result = self._answer(prompt, True, bounds, self._decoding("prediction", "motion", decoding))
        full = given + result.codes.tolist()
        features = self.decode_codes([torch.tensor(full)])[0]
        mask = np.arange(features.shape[0]) < len(given) * fpc
        return self._output(result, "prediction", features, mask)

    def inbetween(
        self, motion: Any, keep: float | None = None, skeleton: str | None = None, template_id: int = 0, **decoding: Any
    ) -> MotionOutput:
        """Keep the first and last `keep` of a motion (default: the bundle's
        completion.inbetween_kept, 25 %) and generate the part between them."""
        keep = self.spec.lm.completion.inbetween_kept if keep is None else keep
        if not isinstance(keep, (int, float)) or not 0 < keep < 0.5:
            raise RequestError(f"keep must be a fraction in (0, 0.5) of the motion kept at each end, got {keep!r}")
        codes = self.encode_motion(motion, skeleton)
        n, fpc = len(codes), self.spec.frames_per_code
        kept = max(1, round(keep * n))
        middle = n - 2 * kept
        if middle < 1:
            raise MotionInputError(
                f"the motion has {n} codes ({n * fpc} frames): too short to keep {keep:g} of it "
                "at each end and still have a gap to fill"
            )
        shown = codes[:kept] + [MASKED_CODE] * middle + codes[n - kept :]
        prompt = self._prompt_with_motion("inbetween", shown, template_id)
        result = self._answer(prompt, True, (middle, middle), self._decoding("inbetween", "motion", decoding))
        full = codes[:kept] + result.codes.tolist() + codes[n - kept :]
        features = self.decode_codes([torch.tensor(full)])[0]
        frame = np.arange(features.shape[0])
        mask = (frame < kept * fpc) | (frame >= features.shape[0] - kept * fpc)
        return self._output(result, "inbetween", features, mask)

    def ask(
        self, instruction: str, motion: Any = None, answer: str = "auto", skeleton: str | None = None, **decoding: Any
    ) -> MotionOutput:
        """A free-form instruction; `<motion>` in it stands for `motion` (appended when absent).
        answer: "motion", "text", or "auto" (the model's own preference at the first token)."""
        prompt = self._text(instruction, "instruction")
        if answer not in ANSWERS:
            raise RequestError(f"answer must be one of {ANSWERS}, got {answer!r}")
        count = prompt.count(MOTION_PLACEHOLDER)
        if motion is None and count:
            raise RequestError(f"the instruction mentions {MOTION_PLACEHOLDER} but no motion was given")
        if motion is not None:
            if count > 1:
                raise RequestError(
                    f"the instruction holds {count} {MOTION_PLACEHOLDER} placeholders; one motion fits one"
                )
            if count == 0:
                prompt = f"{prompt} {MOTION_PLACEHOLDER}"
            shown = self.vocab.motion_to_string(self.encode_motion(motion, skeleton))
            prompt = prompt.replace(MOTION_PLACEHOLDER, shown)
        wants_motion = self._prefers_motion(prompt) if answer == "auto" else answer == "motion"
        cfg = self._decoding("ask", "motion" if wants_motion else "text", decoding)
        bounds = (max(1, cfg.min_motion_codes), min(cfg.max_motion_codes, self.max_codes))
        return self._output(self._answer(prompt, wants_motion, bounds, cfg), "ask")

    def _prefers_motion(self, prompt: str) -> bool:
        """True when <motion_start> outscores every token a text answer may start with."""
        batch = self.vocab.tokenizer([prompt], return_tensors="pt").to(self.device)
        if batch.input_ids.shape[1] > self.spec.lm.max_source_len:
            raise RequestError(
                f"the instruction has {batch.input_ids.shape[1]} tokens, more than the model's "
                f"{self.spec.lm.max_source_len}"
            )
        start = torch.full((1, 1), self.lm.config.decoder_start_token_id, device=self.device)
        with torch.no_grad():
            logits = self.lm(**batch, decoder_input_ids=start).logits[0, -1]
        size = logits.shape[0]
        rules = TaskConstraintProcessor(self.vocab, size, torch.tensor([False]), torch.tensor([0]), torch.tensor([1]))
        text_first = rules.table[TaskConstraintProcessor.TEXT_FIRST].to(logits.device)
        return bool(logits[self.vocab.motion_start_id] > logits[text_first].max())
