"""Tar shard I/O: a byte-deterministic writer and a fast sequential reader.

Writer: the stdlib ``tarfile`` rather than webdataset's ``TarWriter`` because the random-access
index needs each member's data offset and every header field must be fixed (TarWriter stamps
``time.time()`` unless told otherwise and hides the offsets). GNU format, mtime 0, uid/gid 0, empty
user/group names and mode 0o444 make two runs on the same input byte-identical.

Reader: parses the 512-byte headers itself, reads the stream in large chunks and returns each
member as a zero-copy view into its chunk. That is several times cheaper per member than
``tarfile``'s object-per-member iteration (the loader reads three members per sample). URLs other than local paths are opened with
webdataset's ``gopen`` (``pipe:``, ``http(s)://``, ...), so shards can live in an object store.
"""

from __future__ import annotations

import hashlib
import io
import mmap
import os
import tarfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from mgpt.data.integrity import ShardSetError, check_count, read_verified, verify_once

BLOCK = 512
_ZERO_BLOCK = bytes(BLOCK)


class ShardFormatError(ValueError):
    """A shard is truncated or is not a tar file the reader understands."""


def write_tar(path: Path, samples: Iterator[dict[str, Any]]) -> int:
    """Write samples ({'__key__': str, member: bytes, ...}) in the given order; returns the count.

    Members of a sample are written in sorted name order so the bytes depend only on the input.
    Two samples with one key would be read back as one (ids differing only in characters a key
    cannot carry, e.g. `a~1` and `a_1`): refused.
    """
    keys: set[str] = set()
    with open(path, "wb") as raw, tarfile.open(fileobj=raw, mode="w", format=tarfile.GNU_FORMAT) as tar:
        for sample in samples:
            key = sample["__key__"]
            if key in keys:
                raise ShardFormatError(
                    f"{path}: two samples have the tar key {key!r}; their ids must differ in more than '_'"
                )
            keys.add(key)
            for name in sorted(k for k in sample if k != "__key__"):
                data = sample[name]
                info = tarfile.TarInfo(f"{key}.{name}")
                info.size = len(data)
                info.mtime = 0
                info.mode = 0o444
                info.uid = info.gid = 0
                info.uname = info.gname = ""
                tar.addfile(info, io.BytesIO(data))
    return len(keys)


def member_offsets(path: str | Path) -> list[tuple[str, int, int]]:
    """(member name, data offset, size) of every regular member, in file order."""
    with tarfile.open(path, mode="r:") as tar:
        return [(m.name, m.offset_data, m.size) for m in tar.getmembers() if m.isfile()]


def index_samples(path: str | Path, digests: bool = False) -> list[list[Any]]:
    """[[key, {member: [data offset, size]}], ...] in file order: the random-access index.

    digests=True appends to each row the SHA-256 of the sample's bytes (`sample_span`), so a
    random-access reader can check the one sample it reads instead of hashing the whole shard
    before its first read."""
    rows: list[list[Any]] = []
    for name, offset, size in member_offsets(path):
        key, member = split_member_name(name)
        if not rows or rows[-1][0] != key:
            rows.append([key, {}])
        rows[-1][1][member] = [offset, size]
    if digests:
        data = Path(path).read_bytes()
        for row in rows:
            first, last = sample_span(row[1])
            row.append(hashlib.sha256(data[first:last]).hexdigest())
    return rows


def sample_span(members: dict[str, list[int]]) -> tuple[int, int]:
    """[first, last) byte range of a sample's members in its shard (they are contiguous)."""
    return min(off for off, _ in members.values()), max(off + size for off, size in members.values())


def _parse_octal(field: bytes) -> int:
    if field and field[0] & 0x80:  # GNU base-256 for sizes above 8 GiB
        return int.from_bytes(bytes([field[0] & 0x7F]) + field[1:], "big")
    text = field.rstrip(b"\0 ").strip()
    return int(text, 8) if text else 0


def _read_exact(stream: IO[bytes], size: int, what: str) -> bytes:
    data = stream.read(size)
    if len(data) != size:
        raise ShardFormatError(f"truncated tar: wanted {size} bytes of {what}, got {len(data)}")
    return data


class _ChunkedStream:
    """Reads a stream in large chunks and hands out zero-copy memoryview slices of them.

    One read per chunk instead of three per member, and no per-member allocation: a member's
    bytes are a view into its chunk (an immutable ``bytes``, so views stay valid as long as they
    live). Only a member that straddles two chunks is copied into its own buffer.
    """

    def __init__(self, stream: IO[bytes], chunk_bytes: int) -> None:
        self.stream, self.chunk_bytes = stream, chunk_bytes
        self.buf, self.pos = memoryview(b""), 0

    def _read(self, size: int) -> bytes:
        """Up to `size` bytes, fewer only at the end of the stream (short reads are retried)."""
        data = self.stream.read(size)
        if len(data) == size or not data:
            return data
        parts = [data]
        got = len(data)
        while got < size:
            more = self.stream.read(size - got)
            if not more:
                break
            parts.append(more)
            got += len(more)
        return b"".join(parts)

    def take(self, size: int) -> memoryview:
        end = self.pos + size
        if end <= len(self.buf):
            view = self.buf[self.pos : end]
            self.pos = end
            return view
        rest = self.buf[self.pos :]
        if len(rest) == 0 and size <= self.chunk_bytes:
            self.buf, self.pos = memoryview(self._read(self.chunk_bytes)), 0
            return self.take(min(size, len(self.buf)))
        data = bytes(rest) + self._read(size - len(rest))
        self.buf, self.pos = memoryview(b""), 0
        return memoryview(data)


class _WholeBuffer:
    """A shard already in memory (or memory-mapped): members are slices, nothing is copied."""

    def __init__(self, data: memoryview) -> None:
        self.buf, self.pos = data, 0

    def take(self, size: int) -> memoryview:
        view = self.buf[self.pos : self.pos + size]
        self.pos += len(view)
        return view


def iter_members(stream: IO[bytes] | memoryview, chunk_bytes: int = 1 << 20) -> Iterator[tuple[str, memoryview]]:
    """(name, data view) of each regular member of an uncompressed tar stream or buffer.

    Streams are read in chunks; 1 MiB measured fastest here: bigger reads into fresh
    (page-faulting) buffers cost more than the few members that straddle two chunks and get copied.
    """
    reader = _WholeBuffer(stream) if isinstance(stream, memoryview) else _ChunkedStream(stream, chunk_bytes)
    long_name: str | None = None
    while True:
        header = bytes(reader.take(BLOCK))
        if len(header) == 0 or (header[0] == 0 and header == _ZERO_BLOCK):
            return
        if len(header) != BLOCK:
            raise ShardFormatError("truncated tar header")
        size = _parse_octal(header[124:136])
        kind = header[156:157]
        padded = (size + BLOCK - 1) // BLOCK * BLOCK
        body = reader.take(padded)
        if len(body) != padded:
            raise ShardFormatError(f"truncated tar: member needs {padded} bytes, {len(body)} left")
        if kind in (b"L", b"x"):
            payload = bytes(body[:size])
            if kind == b"L":
                long_name = payload.rstrip(b"\0").decode("utf-8")
            else:
                for record in payload.decode("utf-8").split("\n"):
                    _, _, kv = record.partition(" ")
                    if kv.startswith("path="):
                        long_name = kv[5:]
            continue
        if kind not in (b"0", b"\0"):  # directories, links, global headers: nothing to load
            long_name = None
            continue
        if long_name is not None:
            name, long_name = long_name, None
        else:
            name = header[0:100].rstrip(b"\0").decode("utf-8")
            # Only POSIX ustar headers have a name prefix there; GNU headers keep times in it.
            prefix = header[345:500].rstrip(b"\0") if header[257:263] == b"ustar\0" else b""
            if prefix:
                name = prefix.decode("utf-8") + "/" + name
        yield name, body[:size]


def split_member_name(name: str) -> tuple[str, str]:
    """('dir/key', 'member.ext') the way webdataset groups members: at the base name's first dot."""
    slash = name.rfind("/") + 1
    dot = name.find(".", slash)
    if dot < 0:
        return name, ""
    return name[:dot], name[dot + 1 :]


def iter_samples(stream: IO[bytes] | memoryview) -> Iterator[dict[str, Any]]:
    """Group consecutive members sharing a key into {'__key__': key, member: memoryview, ...}."""
    current: dict[str, Any] | None = None
    for name, data in iter_members(stream):
        key, member = split_member_name(name)
        if current is None or current["__key__"] != key:
            if current is not None:
                yield current
            current = {"__key__": key}
        current[member] = data
    if current is not None:
        yield current


def read_shard_samples(
    url: str | Path, sha256: str | None, samples: int, error: type[ValueError] = ShardSetError
) -> list[dict[str, Any]]:
    """Every sample of one shard, read whole (a URL through webdataset's gopen) and checked against
    the manifest's SHA-256 and sample count. The stages that pick samples by index read URL shard
    sets this way (token and pair shards, the evaluator's motion shards; local token shards too).
    Member values are views into the shard's bytes."""
    found = list(iter_samples(memoryview(read_verified(url, sha256, error))))
    check_count(url, len(found), samples, error)
    return found


def is_local(url: str) -> bool:
    return "://" not in url and not url.startswith("pipe:")


def open_shard(url: str) -> IO[bytes]:
    """A binary stream of a shard: local paths directly, other URLs through webdataset's gopen."""
    if is_local(url):
        return open(url, "rb", buffering=0)  # iter_members reads in large chunks itself
    from mgpt.data.remote import open_url  # remote -> integrity -> tario: imported late

    return open_url(url)


def map_shard(url: str, populate: bool = True) -> memoryview:
    """A local shard's bytes, memory-mapped read-only."""
    with open(url, "rb") as f:
        if os.fstat(f.fileno()).st_size == 0:
            raise ShardFormatError(f"{url} is empty")
        # MAP_POPULATE maps every page of the (page-cached) shard in one go: touching pages one by
        # one later costs a minor fault per 4 KiB, about a quarter of the per-sample read time of a
        # reader that goes through the whole shard. A random-access reader maps lazily
        # (populate=False): its first batch touches ~60 shards (mapping them whole cost ~75 ms
        # of a 10,000-motion set's first batch), and its first, hashed read of a sample faults
        # that sample's pages in anyway.
        flags = mmap.MAP_SHARED | (getattr(mmap, "MAP_POPULATE", 0) if populate else 0)
        return memoryview(mmap.mmap(f.fileno(), 0, flags=flags, prot=mmap.PROT_READ))


class _HashingStream:
    """A stream that hashes what is read through it (a remote shard is verified as it streams)."""

    def __init__(self, stream: IO[bytes]) -> None:
        self.stream, self.digest = stream, hashlib.sha256()

    def read(self, size: int = -1) -> bytes:
        data = self.stream.read(size)
        self.digest.update(data)
        return data


def iter_shard(
    url: str,
    index: list[list[Any]] | None = None,
    offset: int = 0,
    stride: int = 1,
    *,
    sha256: str | None = None,
    samples: int | None = None,
) -> Iterator[dict[str, Any]]:
    """Samples offset, offset + stride, ... of one shard.

    A local shard is memory-mapped, so member views point straight into the page cache (no copy
    at all; the map lives as long as any view of it). With its index (index_samples' rows) no
    header is parsed and skipped samples are not touched. Shards are immutable once written;
    rewriting one under a running reader is not supported.

    `sha256` (the manifest's) is checked before a local shard yields anything, once per process;
    a remote shard is hashed as it streams and checked at its end. Without an index, the number
    of samples is compared with `samples` at the end of the shard.
    """
    if not is_local(url):
        with open_shard(url) as raw:
            stream = _HashingStream(raw)
            count = 0
            for count, sample in enumerate(iter_samples(stream), start=1):
                if (count - 1) % stride == offset:
                    yield sample
            while stream.read(1 << 20):  # the tar's trailing blocks belong to the hash too
                pass
        if sha256 and stream.digest.hexdigest() != sha256:
            raise ShardSetError(f"{url} is damaged: its SHA-256 differs from the one in the manifest")
        if samples is not None:
            check_count(url, count, samples)
        return
    mapped = map_shard(url)
    verify_once(url, sha256, mapped)
    if index is None:
        count = 0
        for count, sample in enumerate(iter_samples(mapped), start=1):
            if (count - 1) % stride == offset:
                yield sample
        if samples is not None:
            check_count(url, count, samples)
        return
    for key, members, *_ in index[offset::stride]:
        sample: dict[str, Any] = {"__key__": key}
        for name, (start, size) in members.items():
            if start + size > len(mapped):
                raise ShardFormatError(f"{url}: index points past the end of the file (member {key}.{name})")
            sample[name] = mapped[start : start + size]
        yield sample


def read_range(url: str, offset: int, size: int) -> bytes:
    """Bytes [offset, offset+size) of a local shard (random access for the map-style view)."""
    with open(url, "rb", buffering=0) as f:
        f.seek(offset)
        return _read_exact(f, size, f"{url}@{offset}")
