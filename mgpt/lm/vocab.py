"""The unified text + motion vocabulary.

Layout: the text tokenizer's ids (T5: pad 0, eos 1, unk 2, pieces, sentinels <extra_id_N>), then
K motion tokens <motion_id_0> .. <motion_id_{K-1}> on contiguous ids, then the boundary tokens
<motion_start> / <motion_end> and the in-between mask <motion_mask>. Code c has id
`motion_offset + c`; `codes_to_ids` / `ids_to_codes` are the only conversions and refuse
anything out of range (the reference implementation clamped silently).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from transformers import PreTrainedTokenizerBase, T5Tokenizer

from mgpt.lm.text_tokenizer import load_text_tokenizer, train_sentencepiece_tokenizer

MOTION_START = "<motion_start>"
MOTION_END = "<motion_end>"
MOTION_MASK = "<motion_mask>"
# A motion string as motion_to_string writes it.
_MOTION_SPAN = re.compile(r"<motion_start>(?:<motion_id_\d+>|<motion_mask>)*<motion_end>")
# A masked position (in-between input) in a parsed code list.
MASKED_CODE = -1
VOCAB_FILE = "motion_vocab.json"
VOCAB_FORMAT_VERSION = 1


def motion_token(code: int) -> str:
    return f"<motion_id_{code}>"


def sentinel_token(index: int) -> str:
    return f"<extra_id_{index}>"


class VocabError(ValueError):
    """An id or code outside the vocabulary, or a vocabulary folder that does not describe one."""


@dataclass
class ParsedOutput:
    """An id sequence split into its text and its (first) motion segment.

    `codes` holds MASKED_CODE where the segment has mask tokens. `issues` names every repair the
    parser made (missing end token, text inside the motion, a second motion, ...); it is empty
    for a well-formed sequence.
    """

    text: str
    codes: list[int]
    has_motion: bool
    issues: list[str] = field(default_factory=list)

    @property
    def well_formed(self) -> bool:
        return not self.issues


class MotionVocab:
    """A T5 tokenizer extended with motion codes, boundary tokens, a mask and sentinels."""

    def __init__(self, tokenizer: PreTrainedTokenizerBase, codebook_size: int, num_sentinels: int = 100):
        if codebook_size < 1:
            raise VocabError(f"codebook_size must be positive, got {codebook_size}")
        self.tokenizer = tokenizer
        self.codebook_size = int(codebook_size)
        self._ensure_sentinels(num_sentinels)
        self.sentinel_ids = [tokenizer.convert_tokens_to_ids(sentinel_token(i)) for i in range(num_sentinels)]
        self._ensure_motion_tokens()
        self.motion_offset = tokenizer.convert_tokens_to_ids(motion_token(0))
        self.motion_start_id = tokenizer.convert_tokens_to_ids(MOTION_START)
        self.motion_end_id = tokenizer.convert_tokens_to_ids(MOTION_END)
        self.mask_id = tokenizer.convert_tokens_to_ids(MOTION_MASK)
        self.pad_id = int(tokenizer.pad_token_id)
        self.eos_id = int(tokenizer.eos_token_id)
        self._check_layout()
        self._motion_names = [motion_token(c) for c in range(self.codebook_size)]
        # Each token of a motion string without its closing ">", to its id (encode's fast path).
        self._motion_part_ids = {name[:-1]: self.motion_offset + c for c, name in enumerate(self._motion_names)}
        for token, token_id in ((MOTION_START, self.motion_start_id), (MOTION_END, self.motion_end_id)):
            self._motion_part_ids[token[:-1]] = token_id
        self._motion_part_ids[MOTION_MASK[:-1]] = self.mask_id

    # ---- building -------------------------------------------------------------------------

    def _ensure_sentinels(self, num_sentinels: int) -> None:
        unk = self.tokenizer.unk_token_id
        missing = [sentinel_token(i) for i in range(num_sentinels) if self._id_or_none(sentinel_token(i), unk) is None]
        if missing:
            self.tokenizer.add_special_tokens({"extra_special_tokens": missing}, replace_extra_special_tokens=False)

    def _ensure_motion_tokens(self) -> None:
        unk = self.tokenizer.unk_token_id
        motion = [motion_token(c) for c in range(self.codebook_size)]
        present = [t for t in motion if self._id_or_none(t, unk) is not None]
        if not present:
            # Plain (non-special) added tokens: matched whole inside any text, on consecutive ids.
            self.tokenizer.add_tokens(motion)
        elif len(present) != len(motion):
            raise VocabError(
                f"the tokenizer holds {len(present)} of the {len(motion)} motion tokens: "
                "it was extended for another codebook size"
            )
        extra = [t for t in (MOTION_START, MOTION_END, MOTION_MASK) if self._id_or_none(t, unk) is None]
        if extra:
            self.tokenizer.add_special_tokens({"extra_special_tokens": extra}, replace_extra_special_tokens=False)

    def _id_or_none(self, token: str, unk: int | None) -> int | None:
        tid = self.tokenizer.convert_tokens_to_ids(token)
        return None if tid is None or tid == unk else int(tid)

    def _check_layout(self) -> None:
        ids = self.tokenizer.convert_tokens_to_ids([motion_token(c) for c in range(self.codebook_size)])
        if list(ids) != list(range(self.motion_offset, self.motion_offset + self.codebook_size)):
            raise VocabError("motion tokens do not sit on contiguous ids; rebuild the vocabulary")
        specials = {self.motion_start_id, self.motion_end_id, self.mask_id, self.pad_id, self.eos_id}
        if len(specials) != 5 or len(set(self.sentinel_ids)) != len(self.sentinel_ids):
            raise VocabError("special, boundary, mask and sentinel ids must all differ")

    @classmethod
    def from_text_tokenizer(
        cls, tokenizer: PreTrainedTokenizerBase, codebook_size: int, num_sentinels: int = 100
    ) -> MotionVocab:
        return cls(tokenizer, codebook_size, num_sentinels)

    @classmethod
    def from_pretrained_t5(cls, pretrained: str | Path, codebook_size: int, num_sentinels: int = 100) -> MotionVocab:
        """Extend the tokenizer of a local T5 / Flan-T5 folder (resize the model with `model.py`)."""
        return cls(load_text_tokenizer(pretrained), codebook_size, num_sentinels)

    @classmethod
    def train(
        cls, texts: Iterable[str], codebook_size: int, text_vocab_size: int = 2000, num_sentinels: int = 100
    ) -> MotionVocab:
        """Train a SentencePiece text vocabulary on `texts` (captions + templates), then extend it."""
        tok = train_sentencepiece_tokenizer(texts, text_vocab_size, num_sentinels)
        return cls(tok, codebook_size, num_sentinels)

    def save_pretrained(self, folder: str | Path) -> None:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self.tokenizer.save_pretrained(str(folder))
        meta = {
            "format_version": VOCAB_FORMAT_VERSION,
            "codebook_size": self.codebook_size,
            "num_sentinels": len(self.sentinel_ids),
            "motion_offset": self.motion_offset,
            "motion_start_id": self.motion_start_id,
            "motion_end_id": self.motion_end_id,
            "mask_id": self.mask_id,
            "size": len(self),
        }
        (folder / VOCAB_FILE).write_text(json.dumps(meta, indent=2) + "\n")

    @classmethod
    def from_pretrained(cls, folder: str | Path) -> MotionVocab:
        folder = Path(folder)
        meta_path = folder / VOCAB_FILE
        if not meta_path.is_file():
            raise VocabError(f"{folder} has no {VOCAB_FILE}: not a saved MotionVocab")
        meta = json.loads(meta_path.read_text())
        if meta.get("format_version") != VOCAB_FORMAT_VERSION:
            raise VocabError(f"{meta_path}: format_version {meta.get('format_version')} is not {VOCAB_FORMAT_VERSION}")
        vocab = cls(T5Tokenizer.from_pretrained(str(folder)), meta["codebook_size"], meta["num_sentinels"])
        for key in ("motion_offset", "motion_start_id", "motion_end_id", "mask_id", "size"):
            got = len(vocab) if key == "size" else getattr(vocab, key)
            if got != meta[key]:
                raise VocabError(f"{meta_path}: {key} is {meta[key]} but the tokenizer gives {got}")
        return vocab

    # ---- sizes and id classes --------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.tokenizer)

    @property
    def motion_ids_end(self) -> int:
        """One past the last motion-code id."""
        return self.motion_offset + self.codebook_size

    def is_motion_id(self, ids: torch.Tensor) -> torch.Tensor:
        return (ids >= self.motion_offset) & (ids < self.motion_ids_end)

    @property
    def motion_special_ids(self) -> list[int]:
        """Ids that belong to the motion side but are not codes: boundaries and mask."""
        return [self.motion_start_id, self.motion_end_id, self.mask_id]

    # ---- codes <-> ids (the only two conversions) ---------------------------------------------

    def codes_to_ids(self, codes: Sequence[int] | np.ndarray | torch.Tensor) -> list[int]:
        """Motion codes (0..K-1) -> vocabulary ids. Raises VocabError on any code out of range."""
        arr = _as_int_array(codes, "codes")
        self._check_codes(arr)
        return (arr + self.motion_offset).tolist()

    def _check_codes(self, codes: np.ndarray) -> None:
        bad = (codes < 0) | (codes >= self.codebook_size)
        if bad.any():
            raise VocabError(
                f"motion code(s) {sorted(set(codes[bad].tolist()))[:8]} outside 0..{self.codebook_size - 1}"
            )

    def ids_to_codes(self, ids: Sequence[int] | np.ndarray | torch.Tensor) -> list[int]:
        """Vocabulary ids of motion tokens -> codes. Raises VocabError on any id that is not one."""
        arr = _as_int_array(ids, "ids")
        bad = (arr < self.motion_offset) | (arr >= self.motion_ids_end)
        if bad.any():
            raise VocabError(
                f"id(s) {sorted(set(arr[bad].tolist()))[:8]} are not motion tokens "
                f"(motion ids are {self.motion_offset}..{self.motion_ids_end - 1})"
            )
        return (arr - self.motion_offset).tolist()

    # ---- strings -----------------------------------------------------------------------------

    def motion_to_string(self, codes: Sequence[int] | np.ndarray | torch.Tensor) -> str:
        """`<motion_start><motion_id_a>...<motion_end>`; MASKED_CODE entries become the mask token."""
        arr = _as_int_array(codes, "codes")
        self._check_codes(arr[arr != MASKED_CODE])
        # The token names themselves: _check_layout made sure code c is `motion_token(c)` on id
        # motion_offset + c, so no lookup through the tokenizer is needed.
        names = self._motion_names
        body = "".join([MOTION_MASK if c == MASKED_CODE else names[c] for c in arr.tolist()])
        return f"{MOTION_START}{body}{MOTION_END}"

    def motion_ids(self, codes: Sequence[int] | np.ndarray | torch.Tensor) -> list[int]:
        """The ids `encode(motion_to_string(codes), add_eos=False)` gives (a string of added
        tokens only), without the tokenizer: boundary ids around the codes' ids."""
        return [self.motion_start_id, *self.codes_to_ids(codes), self.motion_end_id]

    def encode(self, text: str, add_eos: bool = True) -> list[int]:
        # The Rust tokenizer directly: the same ids as calling the transformers tokenizer (a test
        # checks), at half the time per call, which the LM stages pay for every example they build.
        backend = self.tokenizer.backend_tokenizer
        if MOTION_START in text:
            spliced = self._encode_around_motion(text)
            if spliced is not None:
                return spliced + [self.eos_id] if add_eos else spliced
        return backend.encode(text, add_special_tokens=add_eos).ids

    def _encode_around_motion(self, text: str) -> list[int] | None:
        """The ids of a text holding motion strings: the text between them through the tokenizer,
        the motion strings' ids written directly (None when a motion string names a code this
        vocabulary lacks: the tokenizer spells that as text). The tokenizer cuts a text at added
        tokens and treats each piece on its own, so the ids are the same (a test checks every
        template); matching a motion string's added tokens cost it more than the rest of a prompt."""
        backend = self.tokenizer.backend_tokenizer
        part_ids, ids, start = self._motion_part_ids, [], 0
        for span in _MOTION_SPAN.finditer(text):
            if span.start() > start:
                ids += backend.encode(text[start : span.start()], add_special_tokens=False).ids
            # "<motion_start><motion_id_4><motion_mask>...<motion_end>" cut at each ">".
            try:
                ids += [part_ids[part] for part in span.group().split(">")[:-1]]
            except KeyError:
                return None
            start = span.end()
        if start < len(text):
            ids += backend.encode(text[start:], add_special_tokens=False).ids
        return ids

    def decode_text(self, ids: Sequence[int]) -> str:
        """Text of ids that hold no motion tokens (sentinels and pad/eos are dropped)."""
        return self.tokenizer.decode(list(ids), skip_special_tokens=True).strip()

    def parse(self, ids: Sequence[int] | np.ndarray | torch.Tensor) -> ParsedOutput:
        """Split any id sequence into (text, codes) without raising; every repair is reported.

        Reading stops at the first eos; leading pads (the decoder start) and trailing pads are
        skipped. The first motion segment runs from <motion_start> to <motion_end>; text ids
        inside it are left out of the codes and reported, a segment without an end runs to the
        end of the sequence, codes outside any segment are kept as codes and reported, and later
        segments are reported and ignored.
        """
        arr = _as_int_array(ids, "ids").tolist()
        issues: list[str] = []
        if self.eos_id in arr:
            arr = arr[: arr.index(self.eos_id)]
        while arr and arr[0] == self.pad_id:
            arr = arr[1:]
        size = len(self)
        text_ids: list[int] = []
        codes: list[int] = []
        state = "before"  # before | inside | after (the first segment)
        for tid in arr:
            if tid < 0 or tid >= size:
                issues.append(f"id {tid} outside the vocabulary (size {size}) ignored")
            elif tid == self.motion_start_id:
                if state == "before":
                    state = "inside"
                else:
                    issues.append("extra <motion_start> ignored")
            elif tid == self.motion_end_id:
                if state == "inside":
                    state = "after"
                else:
                    issues.append("<motion_end> without an open motion ignored")
            elif self.motion_offset <= tid < self.motion_ids_end or tid == self.mask_id:
                code = MASKED_CODE if tid == self.mask_id else tid - self.motion_offset
                if state == "inside":
                    codes.append(code)
                elif state == "before":
                    issues.append("motion token before <motion_start> taken as motion")
                    codes.append(code)
                else:
                    issues.append("motion token after <motion_end> ignored")
            elif tid == self.pad_id:
                continue
            else:
                if state == "inside":
                    issues.append("text token inside the motion segment moved to the text")
                text_ids.append(tid)
        if state == "inside":
            issues.append("motion segment without <motion_end>")
        has_motion = state != "before" or bool(codes)
        return ParsedOutput(self.decode_text(text_ids), codes, has_motion, _dedupe(issues))


def _dedupe(items: list[str]) -> list[str]:
    return list(dict.fromkeys(items))


def _as_int_array(values: Sequence[int] | np.ndarray | torch.Tensor, what: str) -> np.ndarray:
    if isinstance(values, torch.Tensor):
        values = values.detach().cpu().numpy()
    arr = np.asarray(values)
    if arr.ndim != 1 and arr.size:
        raise VocabError(f"{what} must be one-dimensional, got shape {arr.shape}")
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if not np.issubdtype(arr.dtype, np.integer):
        raise VocabError(f"{what} must be integers, got dtype {arr.dtype}")
    return arr.astype(np.int64).reshape(-1)
