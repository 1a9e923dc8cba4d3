"""Sharded checkpoints as torch.distributed.checkpoint (DCP) folders: write, verify, read, never execute.

DCP's `FileSystemReader.read_metadata` unpickles `.metadata` with `pickle.load`, and its
`DefaultLoadPlanner.load_bytes` loads every non-tensor entry with `torch.load(weights_only=False)`:
either runs whatever a crafted file asks for. Here:

- `SafeFileSystemReader` is DCP's reader with `read_metadata` replaced by a restricted unpickler
  that resolves only the classes DCP's metadata is made of (`ALLOWED_GLOBALS`, plus torch dtypes
  by name); anything else is refused with a CheckpointError before DCP sees the file. Storage
  paths must stay inside the checkpoint folder.
- `WeightsOnlyLoadPlanner` is DCP's default planner with `load_bytes` using
  `torch.load(weights_only=True)` (tensors, numbers, strings, lists, dicts: what optimizers keep).
  Tensors themselves DCP already reads with `weights_only=True`.
- `RecordingWriter` is DCP's writer that remembers which files this rank wrote (for the digests).

Everything else is DCP's own code: planning, resharding N -> M ranks, reading the tensor files.

Writing (`save_sharded`) is atomic: every rank writes into `step-XXXXXXXX.partial/` and hashes the
files it wrote; the digests are gathered to rank 0, which writes COMPLETE and renames the folder.
A crash before the rename leaves only a `.partial` folder, which `latest_checkpoint` ignores and
the next save of that step replaces. Loading (`load_sharded`, `load_model_weights`) verifies every
file against COMPLETE first (size always, SHA-256 unless turned off), then reads through the safe
reader. DCP stores global tensor layouts, so a checkpoint written on N ranks loads on M.
"""

from __future__ import annotations

import contextlib
import io
import pickle
import shutil
import warnings
from collections.abc import Iterator
from pathlib import Path, PurePosixPath
from typing import Any

import torch
import torch.distributed as dist
import torch.distributed.checkpoint as tdcp
from torch.distributed.checkpoint import FileSystemReader, FileSystemWriter

# DCP's planner puts non-tensor values back with this helper; private in torch, so the safe
# planner below uses the one the default planner uses rather than a copy of it.
from torch.distributed.checkpoint._traverse import set_element
from torch.distributed.checkpoint.api import CheckpointException
from torch.distributed.checkpoint.default_planner import DefaultLoadPlanner
from torch.distributed.checkpoint.metadata import Metadata, StorageMeta, TensorStorageMetadata
from torch.distributed.checkpoint.state_dict import (
    StateDictOptions,
    get_model_state_dict,
    get_optimizer_state_dict,
    set_model_state_dict,
    set_optimizer_state_dict,
)

from mgpt.checkpoint.digests import file_digests, gather_digests, verify_checkpoint, write_complete
from mgpt.checkpoint.folders import (
    COMPLETE_MARKER,
    METADATA_FILE,
    TRAINER_STATE,
    CheckpointError,
    is_complete,
    list_checkpoints,
)
from mgpt.checkpoint.torch_file import load_weights_only
from mgpt.devices import rank_world

_META = "torch.distributed.checkpoint.metadata"
# What the `.metadata` pickle of a DCP checkpoint references (torch 2.4 .. 2.13, single process,
# DDP and FSDP2 saves): the metadata dataclasses, the file-system storage record, torch.Size, the
# layout lookup and the path the save was given. torch dtypes are stored as `torch.<name>`
# lookups and are allowed by name as long as the name is a dtype.
ALLOWED_GLOBALS = frozenset(
    {
        (_META, "Metadata"),
        (_META, "TensorStorageMetadata"),
        (_META, "BytesStorageMetadata"),
        (_META, "ChunkStorageMetadata"),
        (_META, "TensorProperties"),
        (_META, "MetadataIndex"),
        (_META, "StorageMeta"),
        (_META, "_MEM_FORMAT_ENCODING"),
        ("torch.distributed.checkpoint.filesystem", "_StorageInfo"),
        ("torch", "Size"),
        ("torch.serialization", "_get_layout"),
        ("pathlib", "PosixPath"),
        ("pathlib._local", "PosixPath"),  # Python 3.13 pickles name the class's new home
    }
)


class _MetadataUnpickler(pickle.Unpickler):
    def __init__(self, data: bytes, where: Path) -> None:
        super().__init__(io.BytesIO(data))
        self.where = where

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in ALLOWED_GLOBALS:
            return super().find_class(module, name)
        if module == "torch" and isinstance(getattr(torch, name, None), torch.dtype):
            return getattr(torch, name)
        raise CheckpointError(
            f"{self.where} references {module}.{name}, which DCP metadata never holds: refusing to "
            "load it (unpickling it could run code)"
        )


def _check_storage_paths(metadata: Metadata, where: Path) -> None:
    for info in (metadata.storage_data or {}).values():
        rel = getattr(info, "relative_path", None)
        if not isinstance(rel, str) or PurePosixPath(rel).is_absolute() or ".." in PurePosixPath(rel).parts:
            raise CheckpointError(f"{where} points outside its checkpoint folder ({rel!r})")


def read_metadata(folder: Path) -> Metadata:
    """The DCP metadata of `folder`, unpickled with the allow-list above."""
    path = Path(folder) / METADATA_FILE
    try:
        data = path.read_bytes()
    except OSError as err:
        raise CheckpointError(f"cannot read {path}: {err}") from None
    try:
        metadata = _MetadataUnpickler(data, path).load()
    except CheckpointError:
        raise
    except Exception as err:  # truncated or not a pickle: whatever pickle raised, it is damage
        raise CheckpointError(f"{path} is damaged: {type(err).__name__}: {err}") from None
    if not isinstance(metadata, Metadata) or not isinstance(metadata.state_dict_metadata, dict):
        raise CheckpointError(f"{path} does not hold DCP metadata (found a {type(metadata).__name__})")
    _check_storage_paths(metadata, path)
    return metadata


class SafeFileSystemReader(FileSystemReader):
    """DCP's file-system reader whose metadata comes from `read_metadata` above."""

    def __init__(self, path: str | Path) -> None:
        super().__init__(str(path))
        self._metadata: Metadata | None = None

    def read_metadata(self, *args: Any, **kwargs: Any) -> Metadata:
        if kwargs.get("rank") is not None:  # per-rank metadata files: mgpt checkpoints never have them
            raise CheckpointError(f"{self.path} has no per-rank metadata")
        if self._metadata is None:
            self._metadata = read_metadata(Path(self.path))
        if self._metadata.storage_meta is None:
            self._metadata.storage_meta = StorageMeta()
        self._metadata.storage_meta.load_id = self.load_id
        return self._metadata


class WeightsOnlyLoadPlanner(DefaultLoadPlanner):
    """DCP's default load planner, loading non-tensor entries with weights_only=True."""

    def load_bytes(self, read_item, value: io.BytesIO) -> None:
        fqn = read_item.dest_index.fqn
        try:
            obj = torch.load(value, weights_only=True)
        except pickle.UnpicklingError as err:
            raise CheckpointError(
                f"checkpoint entry {fqn} holds objects that are not plain data; refusing to load "
                f"it ({str(err).splitlines()[0]})"
            ) from None
        if self.flatten_state_dict:
            set_element(self.original_state_dict, self.mappings[fqn], obj)
        else:
            self.state_dict[fqn] = obj


def _as_checkpoint_error(err: CheckpointException, folder: Path) -> CheckpointError:
    """DCP wraps every rank's failure in one CheckpointException; report ours, or the first, in one line."""
    failures = [exc for exc, _ in err.failures.values()]
    ours = [exc for exc in failures if isinstance(exc, CheckpointError)]
    if ours:
        return ours[0]
    first = failures[0] if failures else err
    line = (str(first).strip().splitlines() or [type(first).__name__])[0]
    return CheckpointError(f"cannot load {folder}: {line}")


@contextlib.contextmanager
def _single_process_quiet() -> Iterator[None]:
    """DCP warns at every save and load without torch.distributed that it assumes a single
    process, which is what such a run is: that warning is silenced, every other one kept."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="torch.distributed is disabled")
        yield


def load_state(state: dict[str, Any], folder: Path, reader: SafeFileSystemReader | None = None) -> None:
    """Collective under torch.distributed: fill `state` (nested dicts of tensors) in place from `folder`."""
    reader = reader or SafeFileSystemReader(folder)
    reader.read_metadata()  # a crafted index is refused here, before DCP plans anything
    try:
        with _single_process_quiet():
            tdcp.load(state, storage_reader=reader, planner=WeightsOnlyLoadPlanner())
    except CheckpointException as err:
        raise _as_checkpoint_error(err, Path(folder)) from None


def read_tensors(folder: Path, key: str = "model") -> dict[str, torch.Tensor]:
    """Every tensor saved under `key` (as plain CPU tensors, keys without the `key.` prefix), in
    one process, whatever the number of ranks that wrote them."""
    reader = SafeFileSystemReader(folder)
    prefix = key + "."
    state = {
        name[len(prefix) :]: torch.empty(meta.size, dtype=meta.properties.dtype)
        for name, meta in reader.read_metadata().state_dict_metadata.items()
        if name.startswith(prefix) and isinstance(meta, TensorStorageMetadata)
    }
    if state:
        load_state({key: state}, folder, reader)
    return state


class RecordingWriter(FileSystemWriter):
    """DCP's file-system writer that remembers the files this rank wrote (`written`)."""

    def __init__(self, path: str | Path) -> None:
        super().__init__(str(path))
        self.written: list[str] = []

    def write_data(self, plan, planner):
        future = super().write_data(plan, planner)
        self.written.extend(result.storage_data.relative_path for result in future.value())
        return future


def _barrier() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.barrier()


def save_sharded(
    path: Path,
    model: torch.nn.Module,
    optimizers: list[torch.optim.Optimizer],
    trainer_state: dict[str, Any],
    extra_files: dict[str, str] | None = None,
) -> None:
    """Collective: every rank calls this with the same `path`."""
    partial = path.with_name(path.name + ".partial")
    rank, _ = rank_world()
    if rank == 0 and partial.exists():
        shutil.rmtree(partial)
    _barrier()
    tensors: dict[str, Any] = {"model": get_model_state_dict(model)}
    for i, opt in enumerate(optimizers):
        tensors[f"optimizer_{i}"] = get_optimizer_state_dict(model, opt)
    writer = RecordingWriter(partial)
    with _single_process_quiet():
        tdcp.save(tensors, checkpoint_id=str(partial), storage_writer=writer)
    written = list(writer.written)
    if rank == 0:  # DCP's coordinator (rank 0) writes the metadata; the rest is ours
        torch.save(trainer_state, partial / TRAINER_STATE)
        for name, text in (extra_files or {}).items():
            (partial / name).write_text(text)
        written += [METADATA_FILE, TRAINER_STATE, *(extra_files or {})]
    per_rank = gather_digests(file_digests(partial, written, rank))
    if rank == 0:
        write_complete(partial, per_rank)
        if path.exists():
            shutil.rmtree(path)
        partial.rename(path)
    _barrier()


def _open(path: Path, verify_sha256: bool) -> None:
    if not is_complete(path):
        raise CheckpointError(f"{path} is not a complete checkpoint (no {COMPLETE_MARKER} marker)")
    verify_checkpoint(path, sha256=verify_sha256)


def load_sharded(
    path: Path,
    model: torch.nn.Module,
    optimizers: list[torch.optim.Optimizer],
    strict: bool = True,
    verify_sha256: bool = True,
) -> dict[str, Any]:
    """Collective: verify, load model/optimizer tensors in place (any world size); return the trainer state."""
    _open(path, verify_sha256)
    model_state = {"model": get_model_state_dict(model)}
    load_state(model_state, path)
    set_model_state_dict(model, model_state["model"], options=StateDictOptions(strict=strict))
    for i, opt in enumerate(optimizers):
        opt_state = {f"optimizer_{i}": get_optimizer_state_dict(model, opt)}
        load_state(opt_state, path)
        set_optimizer_state_dict(model, opt, optim_state_dict=opt_state[f"optimizer_{i}"])
    return load_weights_only(path / TRAINER_STATE)


def load_model_weights(path: Path, model: torch.nn.Module, strict: bool = True, verify_sha256: bool = True) -> None:
    """Verify, then load only the model tensors of a sharded checkpoint into an unwrapped model (one process)."""
    _open(path, verify_sha256)
    state = {"model": model.state_dict()}
    load_state(state, path)
    model.load_state_dict(state["model"], strict=strict)


def prune(folder: Path, keep_last: int) -> None:
    for old in list_checkpoints(folder)[:-keep_last] if keep_last > 0 else []:
        shutil.rmtree(old, ignore_errors=True)
