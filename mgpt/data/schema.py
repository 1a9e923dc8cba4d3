"""Shard sample schemas: the single source of truth for member names, dtypes and their encoding.

Every shard is a plain webdataset tar: the members of one sample share a key (``<key>.<member>``).
Three kinds of shard exist, one per stage of the pipeline (see docs/architecture.md):

motion shard sample (``data_pipelines/build_motion_shards.py``)
    ``features.npy``  float32 (T, D) un-normalised features (263 humanml3d, 251 kit)
    ``captions.json`` list of {text, tokens, start, end} (start == end == 0: whole motion)
    ``meta.json``     {id, source, fps, skeleton, num_frames, split, mirror_of}

token shard sample (motion tokenised by a VQ-VAE)
    ``codes.npy``     int16 (T // 4,) codebook indices
    ``captions.json`` as above
    ``meta.json``     {id, source, fps, skeleton, num_frames, split, mirror_of, downsample}

instruction-pair sample
    ``pair.json``     {id, task, template_id, input, target, motion_id}

Decoding works on the raw member bytes: the .npy header is parsed with ``np.lib.format`` and the
array is a zero-copy ``np.frombuffer`` view (no pickle, ever). This is ~4x faster than
webdataset's generic decoder, which dominates loader time otherwise.
"""

from __future__ import annotations

import functools
import io
import json
import math
import re
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from mgpt.data.records import Caption

# Bump when a member is added, removed or changes meaning; readers refuse other versions.
SCHEMA_VERSION = 1

MOTION_MEMBERS = ("captions.json", "features.npy", "meta.json")
TOKEN_MEMBERS = ("captions.json", "codes.npy", "meta.json")
PAIR_MEMBERS = ("pair.json",)

MOTION_FEATURE_DTYPE = np.dtype("<f4")
TOKEN_CODE_DTYPE = np.dtype("<i2")

# webdataset splits "<key>.<member>" at the first dot of the base name, so a key must hold no dot,
# no slash and no whitespace; anything else is replaced and the true id stays in meta.json.
_UNSAFE_KEY_CHARS = re.compile(r"[^A-Za-z0-9_\-]")


class SchemaError(ValueError):
    """A shard sample does not follow the schema (missing member, wrong dtype or shape)."""


def shard_key(sample_id: str) -> str:
    """The tar key for a sample id: the id with every character webdataset cannot carry as '_'."""
    if not sample_id:
        raise SchemaError("a sample id must not be empty")
    return _UNSAFE_KEY_CHARS.sub("_", sample_id)


# --------------------------------------------------------------------------- raw encoders


def encode_npy(array: np.ndarray) -> bytes:
    """.npy bytes of a C-contiguous little-endian array (format 1.0, byte-deterministic)."""
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


@functools.lru_cache(maxsize=4096)
def _npy_header(prefix: bytes) -> tuple[tuple[int, ...], bool, np.dtype, int]:
    """(shape, fortran_order, dtype, data offset) of a .npy header; cached because a shard set
    holds few distinct headers (one per frame count) and parsing one costs more than the copy."""
    stream = io.BytesIO(prefix)
    try:
        version = np.lib.format.read_magic(stream)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(stream)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(stream)
        else:
            raise SchemaError(f"unsupported .npy format version {version}")
    except ValueError as exc:
        raise SchemaError(f"not a .npy member: {exc}") from exc
    return shape, fortran, dtype, stream.tell()


def _npy_header_length(view: memoryview) -> int:
    """Bytes of magic + header, read from the fixed-size length field (format 1.0: 2 bytes)."""
    if len(view) < 10 or bytes(view[:6]) != b"\x93NUMPY":
        raise SchemaError("not a .npy member: bad magic")
    if view[6] == 1:
        return 10 + int.from_bytes(view[8:10], "little")
    if len(view) < 12:
        raise SchemaError("not a .npy member: truncated header")
    return 12 + int.from_bytes(view[8:12], "little")


def decode_npy(data: bytes | memoryview) -> np.ndarray:
    """Read-only array viewing the bytes of a .npy member; refuses object arrays (pickle)."""
    view = memoryview(data)
    shape, fortran, dtype, offset = _npy_header(bytes(view[: _npy_header_length(view)]))
    if dtype.hasobject:
        raise SchemaError("object arrays are refused (they would need pickle)")
    count = math.prod(shape)
    if len(view) - offset != count * dtype.itemsize:
        raise SchemaError(f".npy member holds {len(view) - offset} data bytes, header says {count * dtype.itemsize}")
    flat = np.frombuffer(view, dtype=dtype, count=count, offset=offset)
    return flat.reshape(shape[::-1]).T if fortran else flat.reshape(shape)


def encode_json(obj: Any) -> bytes:
    """Canonical JSON bytes: sorted keys, no spaces, UTF-8 (byte-deterministic)."""
    return json.dumps(obj, sort_keys=True, ensure_ascii=False, separators=(",", ":"), allow_nan=False).encode("utf-8")


def decode_json(data: bytes | memoryview) -> Any:
    try:
        return json.loads(bytes(data))  # json reads UTF-8 bytes itself
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SchemaError(f"bad JSON member: {exc}") from exc


def _member(members: dict[str, Any], name: str, key: str) -> Any:
    if name not in members:
        raise SchemaError(f"sample {key!r} lacks member {name!r} (has {sorted(members)})")
    return members[name]


def _captions_to_json(captions: list[Caption]) -> list[dict[str, Any]]:
    return [c.to_dict() for c in captions]


def _captions_from_json(obj: Any, key: str) -> list[Caption]:
    if not isinstance(obj, list):
        raise SchemaError(f"sample {key!r}: captions.json must be a list")
    return [Caption.from_dict(d) for d in obj]


# --------------------------------------------------------------------------- motion shards


@dataclass
class MotionMeta:
    id: str
    source: str
    fps: float
    skeleton: str
    num_frames: int
    split: str
    mirror_of: str | None = None
    # Windowed imports: the take a window was cut from and the window's [start, end) frames in it.
    parent: str | None = None
    clip_frames: list[int] | None = None
    # Name of the source in a build from several sources (build_motion_shards --source, repeated).
    origin: str | None = None


@dataclass
class MotionSample:
    meta: MotionMeta
    features: np.ndarray  # (T, D) float32, un-normalised
    captions: list[Caption] = field(default_factory=list)

    @property
    def id(self) -> str:
        return self.meta.id


def encode_motion_sample(sample: MotionSample) -> dict[str, bytes]:
    """Member name -> bytes, plus '__key__' (str); validates dtype, rank and frame count."""
    feats = np.asarray(sample.features)
    if feats.ndim != 2:
        raise SchemaError(f"{sample.id}: features must be (T, D), got shape {feats.shape}")
    if feats.shape[0] != sample.meta.num_frames:
        raise SchemaError(f"{sample.id}: meta.num_frames={sample.meta.num_frames} but features have {feats.shape[0]}")
    return {
        "__key__": shard_key(sample.id),
        "captions.json": encode_json(_captions_to_json(sample.captions)),
        "features.npy": encode_npy(feats.astype(MOTION_FEATURE_DTYPE, copy=False)),
        "meta.json": encode_json(asdict(sample.meta)),
    }


def decode_motion_meta(data: bytes | memoryview, key: str = "?") -> MotionMeta:
    obj = decode_json(data)
    try:
        return MotionMeta(**obj)
    except TypeError as exc:
        raise SchemaError(f"sample {key!r}: bad meta.json: {exc}") from exc


def decode_motion_sample(members: dict[str, Any], captions: bool = True) -> MotionSample:
    """Inverse of encode_motion_sample, from raw member bytes (keys as written by the shard writer).

    captions=False skips parsing them (random windows need none) and leaves the list empty.
    """
    key = str(members.get("__key__", "?"))
    meta = decode_motion_meta(_member(members, "meta.json", key), key)
    feats = decode_npy(_member(members, "features.npy", key))
    if feats.dtype != MOTION_FEATURE_DTYPE or feats.ndim != 2 or feats.shape[0] != meta.num_frames:
        raise SchemaError(f"sample {key!r}: features {feats.dtype}{feats.shape} disagree with the schema/meta")
    caps = _captions_from_json(decode_json(_member(members, "captions.json", key)), key) if captions else []
    return MotionSample(meta=meta, features=feats, captions=caps)


# --------------------------------------------------------------------------- token shards


@dataclass
class TokenMeta:
    id: str
    source: str
    fps: float
    skeleton: str
    num_frames: int  # frames of the motion the codes were computed from
    split: str
    mirror_of: str | None = None
    downsample: int = 4  # frames per code
    # A copy of sample `shift_of` encoded from its frame `shift_frames` on (build_token_shards
    # --shifted-copies: the same motion seen by the encoder at another phase of its code grid).
    shift_of: str | None = None
    shift_frames: int = 0


@dataclass
class TokenSample:
    meta: TokenMeta
    codes: np.ndarray  # (num_frames // downsample,) int16
    captions: list[Caption] = field(default_factory=list)

    @property
    def id(self) -> str:
        return self.meta.id


def encode_token_sample(sample: TokenSample) -> dict[str, bytes]:
    codes = np.asarray(sample.codes)
    if codes.ndim != 1:
        raise SchemaError(f"{sample.id}: codes must be 1-D, got shape {codes.shape}")
    if codes.size and (codes.min() < 0 or codes.max() > np.iinfo(TOKEN_CODE_DTYPE).max):
        raise SchemaError(f"{sample.id}: codes out of the int16 range")
    return {
        "__key__": shard_key(sample.id),
        "captions.json": encode_json(_captions_to_json(sample.captions)),
        "codes.npy": encode_npy(codes.astype(TOKEN_CODE_DTYPE)),
        "meta.json": encode_json(asdict(sample.meta)),
    }


def decode_token_sample(members: dict[str, Any]) -> TokenSample:
    key = str(members.get("__key__", "?"))
    try:
        meta = TokenMeta(**decode_json(_member(members, "meta.json", key)))
    except TypeError as exc:
        raise SchemaError(f"sample {key!r}: bad token meta.json: {exc}") from exc
    codes = decode_npy(_member(members, "codes.npy", key))
    if codes.dtype != TOKEN_CODE_DTYPE or codes.ndim != 1:
        raise SchemaError(f"sample {key!r}: codes {codes.dtype}{codes.shape} are not int16 (N,)")
    captions = _captions_from_json(decode_json(_member(members, "captions.json", key)), key)
    return TokenSample(meta=meta, codes=codes, captions=captions)


# --------------------------------------------------------------------------- instruction pairs


@dataclass
class PairSample:
    id: str
    task: str
    template_id: str
    input: str  # the rendered prompt (motion tokens inline as text)
    target: str
    motion_id: str | None = None  # the motion the pair was built from, for split hygiene


def encode_pair_sample(sample: PairSample) -> dict[str, bytes]:
    return {"__key__": shard_key(sample.id), "pair.json": encode_json(asdict(sample))}


def decode_pair_sample(members: dict[str, Any]) -> PairSample:
    key = str(members.get("__key__", "?"))
    try:
        return PairSample(**decode_json(_member(members, "pair.json", key)))
    except TypeError as exc:
        raise SchemaError(f"sample {key!r}: bad pair.json: {exc}") from exc
