"""Nothing in a checkpoint runs code, and nothing damaged loads: a crafted DCP `.metadata` (with
digests that match, as an attacker would write them) is refused by every entry point that reads a
checkpoint, the marker file its pickle would create never appears; a flipped byte or a missing file
is named before anything is loaded."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import warnings
from pathlib import Path

import lightning as L
import pytest
import torch
import torch.distributed.checkpoint as tdcp
from bundle_testing import TrainingModule, tiny_motiongpt, tiny_normalizer, tiny_vq, write_training_checkpoints
from lm_testing import tiny_model
from shard_fakes import build as build_shards
from shard_fakes import fake_records

from data_pipelines.build_token_shards import main as build_token_shards_main
from mgpt.bundle.consolidate import export_checkpoints
from mgpt.bundle.errors import BundleError
from mgpt.checkpoint.dcp import ALLOWED_GLOBALS, load_model_weights, load_sharded, load_state, save_sharded
from mgpt.checkpoint.digests import file_digests, read_digests, write_complete
from mgpt.checkpoint.folders import COMPLETE_MARKER, CheckpointError, latest_checkpoint
from mgpt.cli import main as mgpt_main
from mgpt.evaluator.checkpoint import EVALUATOR_FILE, EvaluatorLoadError, load_evaluator
from mgpt.lm.config import LMConfig
from mgpt.stages.lm_setup import init_model, init_vocab
from mgpt.train.environment import build_strategy
from mgpt.vq.checkpoint import TOKENIZER_FILE, tokenizer_description


class _RunsShell:
    """Unpickling this runs `touch <marker>`, as a crafted checkpoint would run any command."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _craft(checkpoint: Path, marker: Path) -> None:
    """Replace `.metadata` with the command-running pickle and rewrite COMPLETE to match it."""
    (checkpoint / ".metadata").write_bytes(pickle.dumps({"state_dict_metadata": _RunsShell(marker)}))
    names = [p.name for p in checkpoint.iterdir() if p.name != COMPLETE_MARKER]
    write_complete(checkpoint, [file_digests(checkpoint, names, 0)])


def _save(path: Path, module: torch.nn.Module, files: dict[str, str] | None = None) -> Path:
    save_sharded(path, module, [torch.optim.AdamW(module.parameters())], {"global_step": 1}, files)
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Genuine LM and tokenizer runs (mgpt.train's layout), and a stage=evaluator-like checkpoint."""
    root = tmp_path_factory.mktemp("ckpts")
    model = tiny_motiongpt()
    lm_run, vq_run = write_training_checkpoints(root, model)
    evaluator = _save(
        root / "evaluator" / "step-00000001",
        TrainingModule(torch.nn.Linear(3, 2)),
        {EVALUATOR_FILE: json.dumps({"format": "mgpt-evaluator/1"})},
    )
    return {"lm": lm_run, "vq": vq_run, "evaluator": evaluator, "model": model}


def _crafted_copy(run: Path, tmp_path: Path, marker: Path) -> Path:
    copy = Path(shutil.copytree(run, tmp_path / run.name))
    _craft(latest_checkpoint(copy / "checkpoints") or copy, marker)
    return copy


def test_the_crafted_metadata_runs_code_under_plain_pickle(tmp_path):
    """The control: what the tests below refuse would really have run the command."""
    marker = tmp_path / "ran"
    pickle.loads(pickle.dumps(_RunsShell(marker)))
    assert marker.exists()


def test_resume_through_the_trainer_refuses_crafted_metadata(tmp_path):
    class Tiny(L.LightningModule):
        def __init__(self) -> None:
            super().__init__()
            self.net = torch.nn.Linear(2, 1)
            self.steps = 0

        def training_step(self, batch, batch_idx):
            self.steps += 1
            return self.net(batch).sum()

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.1)

    checkpoint = _save(tmp_path / "step-00000001", Tiny())
    marker = tmp_path / "ran"
    _craft(checkpoint, marker)
    module = Tiny()
    trainer = L.Trainer(
        accelerator="cpu",
        devices=1,
        strategy=build_strategy("single", "cpu", []),
        max_steps=2,
        logger=False,
        enable_progress_bar=False,
        enable_checkpointing=False,
    )
    with pytest.raises(CheckpointError, match=r"posix\.system.*refusing"):
        trainer.fit(module, torch.utils.data.DataLoader(torch.randn(4, 2), batch_size=2), ckpt_path=str(checkpoint))
    assert module.steps == 0 and not marker.exists()


def test_init_from_refuses_crafted_metadata(runs, tmp_path):
    marker = tmp_path / "ran"
    crafted = _crafted_copy(runs["lm"], tmp_path, marker)
    vocab = init_vocab(str(crafted))
    with pytest.raises(CheckpointError, match="refusing"):
        init_model(str(crafted), TrainingModule(tiny_model(vocab)), LMConfig(preset="tiny"), vocab)
    assert not marker.exists()


@pytest.mark.parametrize("which", ["lm", "vq"])
def test_export_refuses_crafted_metadata(which, runs, tmp_path, capsys):
    marker = tmp_path / "ran"
    lm, vq = runs["lm"], runs["vq"]
    if which == "lm":
        lm = _crafted_copy(lm, tmp_path, marker)
    else:
        vq = _crafted_copy(vq, tmp_path, marker)
    with pytest.raises(BundleError, match="refusing"):
        export_checkpoints(lm, tmp_path / "bundle", vq_checkpoint=vq)
    assert mgpt_main(["export", str(lm), "--vq", str(vq), "-o", str(tmp_path / "bundle2")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "refusing" in err
    assert not marker.exists() and not (tmp_path / "bundle").exists()


def test_token_shard_building_refuses_a_crafted_tokenizer(runs, tmp_path, capsys):
    marker = tmp_path / "ran"
    vq = _crafted_copy(runs["vq"], tmp_path, marker)
    build_shards(tmp_path / "shards", fake_records(4, frames_of=lambda i: 16))
    args = ["--motion-shards", str(tmp_path / "shards"), "--tokenizer", str(vq), "--out", str(tmp_path / "t")]
    code = build_token_shards_main(args)
    err = capsys.readouterr().err
    assert code == 2 and "refusing" in err and not marker.exists()


def test_evaluator_loading_refuses_crafted_metadata(runs, tmp_path):
    marker = tmp_path / "ran"
    crafted = Path(shutil.copytree(runs["evaluator"], tmp_path / "step-00000001"))
    _craft(crafted, marker)
    with pytest.raises(EvaluatorLoadError, match="refusing"):
        load_evaluator(crafted)
    assert not marker.exists()


def test_non_tensor_entries_load_weights_only(tmp_path):
    """DCP's default planner unpickles non-tensor entries with weights_only=False; ours does not."""
    marker = tmp_path / "ran"
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="torch.distributed is disabled")
        tdcp.save({"lr": 0.1, "evil": _RunsShell(marker)}, checkpoint_id=str(tmp_path / "c"))
    with pytest.raises(CheckpointError, match="entry evil .*not plain data"):
        load_state({"lr": 0.0, "evil": 0}, tmp_path / "c")
    assert not marker.exists()
    plain = {"lr": 0.0}
    load_state(plain, tmp_path / "c")
    assert plain == {"lr": 0.1}


def test_storage_paths_must_stay_inside_the_checkpoint(tmp_path):
    checkpoint = _save(tmp_path / "step-00000001", torch.nn.Linear(2, 2))
    from mgpt.checkpoint.dcp import read_metadata

    metadata = read_metadata(checkpoint)
    for info in metadata.storage_data.values():
        info.relative_path = "../../elsewhere.distcp"
    (checkpoint / ".metadata").write_bytes(pickle.dumps(metadata))
    with pytest.raises(CheckpointError, match="outside its checkpoint folder"):
        read_metadata(checkpoint)


def test_allow_list_is_what_real_checkpoints_reference(runs):
    """Every class the genuine checkpoints' metadata references is allowed, and nothing runs code."""
    found = set()

    class Recorder(pickle.Unpickler):
        def find_class(self, module, name):
            found.add((module, name))
            return super().find_class(module, name)

    for run in (runs["lm"], runs["vq"]):
        with open(latest_checkpoint(run / "checkpoints") / ".metadata", "rb") as f:
            Recorder(f).load()
    dtypes = {(m, n) for m, n in found if m == "torch" and isinstance(getattr(torch, n), torch.dtype)}
    assert found - dtypes <= ALLOWED_GLOBALS and dtypes
    assert not {m for m, _ in ALLOWED_GLOBALS} & {"os", "posix", "builtins", "subprocess", "sys"}


def test_complete_records_every_file_with_size_and_sha256(runs):
    checkpoint = latest_checkpoint(runs["vq"] / "checkpoints")
    digests = read_digests(checkpoint)
    on_disk = {p.name for p in checkpoint.iterdir() if p.name != COMPLETE_MARKER}
    assert set(digests) == on_disk and {".metadata", "trainer_state.pt", "config.yaml", TOKENIZER_FILE} <= on_disk
    assert all(d["bytes"] == (checkpoint / n).stat().st_size and len(d["sha256"]) == 64 for n, d in digests.items())


def _flip_byte(path: Path, offset: int | None = None) -> None:
    data = bytearray(path.read_bytes())
    position = len(data) // 2 if offset is None else offset
    data[position] ^= 0x40
    path.write_bytes(bytes(data))


def _tokenizer_checkpoint(tmp_path: Path) -> tuple[Path, torch.nn.Module]:
    holder = TrainingModule(tiny_vq())
    description = tokenizer_description(holder.model, tiny_normalizer(), "humanml3d")
    return _save(tmp_path / "step-00000001", holder, {TOKENIZER_FILE: json.dumps(description)}), holder


def test_a_flipped_byte_or_a_missing_file_is_named(tmp_path):
    checkpoint, holder = _tokenizer_checkpoint(tmp_path)
    distcp = sorted(checkpoint.glob("*.distcp"))[0]
    _flip_byte(distcp)
    with pytest.raises(CheckpointError, match=rf"{distcp.name} does not match its SHA-256"):
        load_sharded(checkpoint, holder, [torch.optim.AdamW(holder.parameters())])
    # The size check stays on when the SHA-256 pass is skipped: a truncated file is still named.
    distcp.write_bytes(distcp.read_bytes()[:-10])
    with pytest.raises(CheckpointError, match=rf"{distcp.name} is \d+ bytes, COMPLETE records"):
        load_model_weights(checkpoint, holder, verify_sha256=False)
    (checkpoint / TOKENIZER_FILE).unlink()
    with pytest.raises(CheckpointError, match=f"{TOKENIZER_FILE} is missing"):
        load_model_weights(checkpoint, holder)


def test_export_names_the_damaged_file_and_can_skip_only_the_hash(runs, tmp_path, capsys):
    vq = Path(shutil.copytree(runs["vq"], tmp_path / "vq_run"))
    distcp = sorted(latest_checkpoint(vq / "checkpoints").glob("*.distcp"))[0]
    # A byte inside the tensor data (past the file's pickle header) keeps the file loadable.
    _flip_byte(distcp, distcp.stat().st_size - 1000)
    assert mgpt_main(["export", str(runs["lm"]), "--vq", str(vq), "-o", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert distcp.name in err and "damaged" in err and len(err.strip().splitlines()) == 1
    assert mgpt_main(["export", str(runs["lm"]), "--vq", str(vq), "-o", str(tmp_path / "b"), "--skip-sha256"]) == 0
    assert mgpt_main(["verify", str(latest_checkpoint(vq / "checkpoints"))]) == 2
    assert distcp.name in capsys.readouterr().err


def test_checkpoints_from_before_digests_load_with_a_warning(tmp_path):
    checkpoint, holder = _tokenizer_checkpoint(tmp_path)
    (checkpoint / COMPLETE_MARKER).write_text("ok\n")
    with pytest.warns(UserWarning, match="before checkpoints carried digests"):
        load_model_weights(checkpoint, holder)


def _two_rank_worker(rank: int, port: int, folder: str, damage: bool) -> None:
    import torch.distributed as dist

    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=2)
    try:
        torch.manual_seed(0)
        module = torch.nn.Linear(64, 64)
        optimizer = torch.optim.AdamW(module.parameters())
        checkpoint = Path(folder) / "step-00000001"
        if not damage:
            save_sharded(checkpoint, module, [optimizer], {"global_step": 1})
            return
        try:
            load_sharded(checkpoint, module, [optimizer])
        except CheckpointError as err:  # every rank must fail the same way, none wait for the other
            (Path(folder) / f"rank{rank}.err").write_text(str(err))
    finally:
        dist.destroy_process_group()


def test_each_rank_records_its_own_files_and_every_rank_names_a_damaged_one(tmp_path):
    import socket

    import torch.multiprocessing as mp

    def run(damage: bool) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        mp.start_processes(
            _two_rank_worker, args=(port, str(tmp_path), damage), nprocs=2, join=True, start_method="fork"
        )

    run(damage=False)
    checkpoint = tmp_path / "step-00000001"
    record = json.loads((checkpoint / COMPLETE_MARKER).read_text())
    files = record["files"]
    assert record["world_size"] == 2 and files["__0_0.distcp"]["rank"] == 0 and files["__1_0.distcp"]["rank"] == 1
    assert files[".metadata"]["rank"] == 0 and files["trainer_state.pt"]["rank"] == 0
    _flip_byte(checkpoint / "__1_0.distcp", (checkpoint / "__1_0.distcp").stat().st_size - 100)
    run(damage=True)
    errors = [(tmp_path / f"rank{r}.err").read_text() for r in range(2)]
    assert errors[0] == errors[1] and "__1_0.distcp does not match its SHA-256" in errors[0]
