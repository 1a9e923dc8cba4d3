"""Read an offline W&B run's `.wandb` file (what `wandb sync` uploads) in tests.

wandb >= 0.2x no longer writes config.yaml for offline runs and has no public reader of its
transaction log, so this reads it: a 7-byte header, then LevelDB-log framed records (32 KiB
blocks; each chunk a 4-byte CRC, 2-byte length, 1-byte type) holding protobuf `Record`s.
"""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path
from typing import Any

from wandb.proto import wandb_internal_pb2

HEADER, BLOCK, CHUNK_HEADER = 7, 32 * 1024, 7
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4


def _payloads(data: bytes):
    assert data[:4] == b":W&B", "not a W&B transaction log"
    pos, pending = HEADER, b""
    while pos + CHUNK_HEADER <= len(data):
        left_in_block = BLOCK - pos % BLOCK
        if left_in_block < CHUNK_HEADER:  # block trailer padding
            pos += left_in_block
            continue
        _, length, kind = struct.unpack("<IHB", data[pos : pos + CHUNK_HEADER])
        chunk = data[pos + CHUNK_HEADER : pos + CHUNK_HEADER + length]
        pos += CHUNK_HEADER + length
        if kind == FULL:
            yield chunk
        elif kind == FIRST:
            pending = chunk
        elif kind == MIDDLE:
            pending += chunk
        elif kind == LAST:
            yield pending + chunk
        elif kind == 0 and length == 0:  # zero padding at the end of a block
            pos += BLOCK - pos % BLOCK if pos % BLOCK else 0


def record_kinds(wandb_file: Path) -> list[str]:
    kinds = []
    for payload in _payloads(Path(wandb_file).read_bytes()):
        record = wandb_internal_pb2.Record()
        record.ParseFromString(payload)
        kinds.append(record.WhichOneof("record_type"))
    return kinds


def wait_until_complete(wandb_file: Path, timeout: float = 60.0) -> None:
    """wandb's writer is a separate process that can finish writing after `run.finish()` returns
    (seen on a loaded machine): wait for the run's closing `exit` record."""
    deadline = time.monotonic() + timeout
    while "exit" not in record_kinds(wandb_file):
        if time.monotonic() > deadline:
            raise AssertionError(f"{wandb_file} has no exit record after {timeout} s")
        time.sleep(0.2)


def run_config(wandb_file: Path) -> dict[str, Any]:
    """The run's config as the W&B server will get it: every config record's items merged."""
    config: dict[str, Any] = {}
    for payload in _payloads(Path(wandb_file).read_bytes()):
        record = wandb_internal_pb2.Record()
        record.ParseFromString(payload)
        kind = record.WhichOneof("record_type")
        items = record.run.config.update if kind == "run" else record.config.update if kind == "config" else []
        for item in items:
            key = item.key or "/".join(item.nested_key)
            config[key] = json.loads(item.value_json)
    return config
