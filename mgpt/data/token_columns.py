"""One token split as columns: what the LM stages read of it, in one file beside its shards.

The LM stages use each motion's codes, length in frames, frame rate, frames per code and its
captions' texts and timings, and decide from lengths and captions alone which motion can serve
which task. Decoding every sample of the shards to learn that (about 190 us a sample: tar
members, .npy and JSON headers, dataclasses) kept the first batch waiting for seconds; the same
values as arrays load in one read. The captions' texts stay one JSON line per motion, parsed when
the motion is used. Caption POS tokens are not kept: only the evaluator uses them, and it reads
the motion shards.

File: `token_columns-<split>.tar` at the set's root, written by data_pipelines/build_token_shards.py
and listed in the manifest's extras with its size and SHA-256 (checked when read, and by `mgpt
verify`). A tar (mgpt.data.tario) with one sample, key "columns", whose members are:

    ids.json               the motions' ids, in shard order
    codes.npy              int16, every motion's codes one after the other
    code_offsets.npy       int64 (M + 1,): motion i's codes are codes[o[i]:o[i + 1]]
    num_frames.npy         int64 (M,)    fps.npy float64 (M,)    downsample.npy int64 (M,)
    caption_offsets.npy    int64 (M + 1,): motion i's captions are rows c[i]:c[i + 1] below
    caption_start.npy, caption_end.npy   float64 (C,), seconds (start == end == 0: whole motion)
    caption_has_text.npy   bool (C,): the text is not blank
    captions.jsonl         one line per motion: the JSON list of its caption texts
    line_offsets.npy       int64 (M + 1,): byte offsets of those lines
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mgpt.data.records import Caption
from mgpt.data.schema import TOKEN_CODE_DTYPE, SchemaError, TokenSample, decode_npy, encode_json, encode_npy
from mgpt.data.tario import iter_samples, write_tar

COLUMNS_KEY = "columns"
_ARRAYS = {
    "codes": TOKEN_CODE_DTYPE,
    "code_offsets": np.int64,
    "num_frames": np.int64,
    "fps": np.float64,
    "downsample": np.int64,
    "caption_offsets": np.int64,
    "caption_start": np.float64,
    "caption_end": np.float64,
    "caption_has_text": np.bool_,
    "line_offsets": np.int64,
}


def columns_file(split: str) -> str:
    """The columns file's name for a split (a plain file name at the set's root)."""
    return f"token_columns-{split}.tar"


@dataclass(frozen=True)
class TokenColumns:
    """Every motion of one token split as arrays (see the module docstring for the fields)."""

    ids: list[str]
    codes: np.ndarray
    code_offsets: np.ndarray
    num_frames: np.ndarray
    fps: np.ndarray
    downsample: np.ndarray
    caption_offsets: np.ndarray
    caption_start: np.ndarray
    caption_end: np.ndarray
    caption_has_text: np.ndarray
    captions_jsonl: bytes
    line_offsets: np.ndarray

    @classmethod
    def build(
        cls,
        ids: Sequence[str],
        codes: Sequence[np.ndarray],
        captions: Sequence[Sequence[Caption]],
        num_frames: Sequence[int],
        fps: Sequence[float],
        downsample: Sequence[int],
    ) -> TokenColumns:
        flat_captions = [c for caps in captions for c in caps]
        timings = np.array([(c.start, c.end) for c in flat_captions], dtype=np.float64).reshape(-1, 2)
        if not np.isfinite(timings).all():
            bad = next(
                i for i, caps in zip(ids, captions) if any(not np.isfinite((c.start, c.end)).all() for c in caps)
            )
            raise SchemaError(f"motion {bad!r}: a caption's start or end is not a finite number")
        lines = [encode_json([c.text for c in caps]) + b"\n" for caps in captions]
        return cls(
            ids=list(ids),
            codes=np.concatenate(
                [np.asarray(c, dtype=TOKEN_CODE_DTYPE) for c in codes] or [np.zeros(0, TOKEN_CODE_DTYPE)]
            ),
            code_offsets=_offsets(len(c) for c in codes),
            num_frames=np.asarray(num_frames, dtype=np.int64),
            fps=np.asarray(fps, dtype=np.float64),
            downsample=np.asarray(downsample, dtype=np.int64),
            caption_offsets=_offsets(len(caps) for caps in captions),
            caption_start=np.ascontiguousarray(timings[:, 0]),
            caption_end=np.ascontiguousarray(timings[:, 1]),
            caption_has_text=np.array([bool(c.text.strip()) for c in flat_captions], dtype=np.bool_),
            captions_jsonl=b"".join(lines),
            line_offsets=_offsets(len(line) for line in lines),
        )

    @classmethod
    def from_samples(cls, samples: Sequence[TokenSample]) -> TokenColumns:
        return cls.build(
            [s.meta.id for s in samples],
            [s.codes for s in samples],
            [s.captions for s in samples],
            [int(s.meta.num_frames) for s in samples],
            [float(s.meta.fps) for s in samples],
            [int(s.meta.downsample) for s in samples],
        )

    def __len__(self) -> int:
        return len(self.ids)

    def num_codes(self) -> np.ndarray:
        return np.diff(self.code_offsets)

    def codes_of(self, i: int) -> np.ndarray:
        return self.codes[self.code_offsets[i] : self.code_offsets[i + 1]]

    def caption_texts_of(self, i: int) -> list[str]:
        return json.loads(self.captions_jsonl[self.line_offsets[i] : self.line_offsets[i + 1]])

    def captions_of(self, i: int) -> list[Caption]:
        rows = range(self.caption_offsets[i], self.caption_offsets[i + 1])
        return [
            Caption(text, [], float(self.caption_start[r]), float(self.caption_end[r]))
            for text, r in zip(self.caption_texts_of(i), rows, strict=True)
        ]

    def all_caption_texts(self) -> list[str]:
        """Every caption's text, motion by motion (one parse of all the lines)."""
        lines = self.captions_jsonl.decode("utf-8").splitlines()
        return [text for line in json.loads("[" + ",".join(lines) + "]") for text in line]

    def encode(self) -> dict[str, bytes]:
        members = {"__key__": COLUMNS_KEY, "ids.json": encode_json(self.ids), "captions.jsonl": self.captions_jsonl}
        members.update(
            {f"{name}.npy": encode_npy(getattr(self, name).astype(dtype)) for name, dtype in _ARRAYS.items()}
        )
        return members

    def write(self, path: Path) -> None:
        write_tar(path, iter([self.encode()]))

    @classmethod
    def decode(cls, data: bytes | memoryview, where: str) -> TokenColumns:
        """The columns from a columns file's bytes; SchemaError when they are not a consistent set."""
        samples = list(iter_samples(memoryview(data)))
        if len(samples) != 1 or samples[0]["__key__"] != COLUMNS_KEY:
            raise SchemaError(f"{where} is not a token columns file (one sample {COLUMNS_KEY!r} expected)")
        members = samples[0]
        missing = sorted({"ids.json", "captions.jsonl", *(f"{n}.npy" for n in _ARRAYS)} - set(members))
        if missing:
            raise SchemaError(f"{where} lacks member(s) {missing}")
        arrays: dict[str, Any] = {}
        for name, dtype in _ARRAYS.items():
            array = decode_npy(members[f"{name}.npy"])
            if array.dtype != dtype or array.ndim != 1:
                raise SchemaError(f"{where}: {name} is {array.dtype}{array.shape}, expected 1-D {np.dtype(dtype)}")
            arrays[name] = array
        columns = cls(
            ids=json.loads(bytes(members["ids.json"])),
            captions_jsonl=bytes(members["captions.jsonl"]),
            **arrays,
        )
        columns._check(where)
        return columns

    def _check(self, where: str) -> None:
        m, c = len(self.ids), len(self.caption_start)
        sizes = {
            "code_offsets": (len(self.code_offsets), m + 1),
            "num_frames": (len(self.num_frames), m),
            "fps": (len(self.fps), m),
            "downsample": (len(self.downsample), m),
            "caption_offsets": (len(self.caption_offsets), m + 1),
            "caption_end": (len(self.caption_end), c),
            "caption_has_text": (len(self.caption_has_text), c),
            "line_offsets": (len(self.line_offsets), m + 1),
        }
        wrong = [f"{name} has {got} entries, expected {want}" for name, (got, want) in sizes.items() if got != want]
        ends = {
            "code_offsets": (self.code_offsets, len(self.codes)),
            "caption_offsets": (self.caption_offsets, c),
            "line_offsets": (self.line_offsets, len(self.captions_jsonl)),
        }
        for name, (offsets, total) in ends.items():
            if not wrong and (offsets[0] != 0 or offsets[-1] != total or (np.diff(offsets) < 0).any()):
                wrong.append(f"{name} do not cut 0..{total} in order")
        if wrong:
            raise SchemaError(f"{where} is inconsistent: {'; '.join(wrong)}")


def _offsets(lengths) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(np.fromiter(lengths, dtype=np.int64))]).astype(np.int64)
