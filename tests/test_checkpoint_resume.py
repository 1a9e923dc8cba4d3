"""Sharded checkpoints and exact resume, on a toy model over the project's strategies (gloo, CPU)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch.distributed.checkpoint.format_utils import dcp_to_torch_save

from mgpt.checkpoint import dcp as ckpt_mod
from mgpt.checkpoint.dcp import load_sharded, save_sharded
from mgpt.checkpoint.folders import CheckpointError, latest_checkpoint

SCRIPT = Path(__file__).parent / "scripts" / "toy_train.py"


def _train(out: Path, devices: int, strategy: str, *extra: str, check: bool = True) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("MASTER_PORT", "LOCAL_RANK", "RANK", "WORLD_SIZE")}
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), str(out), str(devices), strategy, *extra],
        capture_output=True,
        text=True,
        env=env,
        timeout=240,
    )
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def _weights(path: Path, tmp: Path) -> dict[str, torch.Tensor]:
    dcp_to_torch_save(str(path), str(tmp / "w.pt"))
    return torch.load(tmp / "w.pt", weights_only=True)["model"]


def _assert_equal_weights(a: Path, b: Path, tmp: Path) -> None:
    wa, wb = _weights(a, tmp), _weights(b, tmp)
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ref")
    _train(out, 2, "ddp")
    return out


def test_ddp_checkpoint_resumes_under_fsdp_exactly(uninterrupted, tmp_path):
    # SIGKILL + resume and N -> M ranks on the real tokenizer and LM are in test_scaleout.py.
    fsdp = tmp_path / "fsdp"
    (fsdp / "ckpt").mkdir(parents=True)
    shutil.copytree(uninterrupted / "ckpt" / "step-00000020", fsdp / "ckpt" / "step-00000020")
    _train(fsdp, 2, "fsdp")
    # Same world size and data stream as the reference: the last steps reproduce it exactly.
    _assert_equal_weights(uninterrupted / "ckpt" / "step-00000024", fsdp / "ckpt" / "step-00000024", tmp_path)


def test_crash_during_save_leaves_previous_checkpoint_loadable(tmp_path, monkeypatch):
    model = torch.nn.Linear(4, 2)
    opt = torch.optim.AdamW(model.parameters())
    model(torch.randn(3, 4)).sum().backward()
    opt.step()
    save_sharded(tmp_path / "step-00000001", model, [opt], {"global_step": 1})
    before = {k: v.clone() for k, v in model.state_dict().items()}

    def crash(*args, **kwargs):
        partial = Path(kwargs["checkpoint_id"])
        partial.mkdir(parents=True, exist_ok=True)
        (partial / "__0_0.distcp").write_bytes(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(ckpt_mod.tdcp, "save", crash)
    with torch.no_grad():
        model.weight.add_(1.0)
    with pytest.raises(OSError):
        save_sharded(tmp_path / "step-00000002", model, [opt], {"global_step": 2})
    monkeypatch.undo()
    assert latest_checkpoint(tmp_path).name == "step-00000001"
    with pytest.raises(CheckpointError):
        load_sharded(tmp_path / "step-00000002.partial", model, [opt])
    state = load_sharded(tmp_path / "step-00000001", model, [opt])
    assert state["global_step"] == 1
    for k, v in model.state_dict().items():
        assert torch.equal(v, before[k])
