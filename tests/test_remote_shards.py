"""Shard sets given as URLs (`pipe:cat .../{}`): the tokenizer stage trains from them through the
streaming reader with the same number of batches on 2 ranks and the stream's position resumes
exactly; the LM and evaluator stages read each shard whole and train as from the folder, and a
damaged remote shard is named."""

from __future__ import annotations

import itertools
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import lightning as L
import pytest
import torch
from vq_testing import SMALL_VQ, procedural_shards

from mgpt.data.integrity import ShardSetError
from mgpt.data.loader import ShardSet, make_loader
from mgpt.data.motion_batch import ExampleSpec
from mgpt.data.random_access import ShardIndexDataset
from mgpt.data.remote import RemoteShardError, member_url

TESTS = Path(__file__).resolve().parent


class BatchCounter(L.Callback):
    """Writes <folder>/rank-<r>.json: how many training batches this rank got, and their sizes."""

    def __init__(self, folder: str) -> None:
        self.folder, self.sizes = Path(folder), []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.sizes.append(int(batch["features"].shape[0]))

    def on_train_end(self, trainer, pl_module) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / f"rank-{trainer.global_rank}.json").write_text(json.dumps({"sizes": self.sizes}))


class StopAt(L.Callback):
    """Ends training after optimizer step `step`, as a preempted job would (the schedule stays that of max_steps)."""

    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if trainer.global_step >= self.step:
            trainer.should_stop = True


@pytest.fixture(scope="module")
def motion_shards(tmp_path_factory) -> Path:
    # 22 procedural motions, 3 shards per split: uneven train shards (7, 8, 8 motions).
    return procedural_shards(tmp_path_factory.mktemp("motions"), 22, shards_per_split=3)


def _pipe(shards: Path) -> str:
    return f"pipe:cat {shards}/{{}}"


def test_a_url_shard_set_reads_like_the_folder(motion_shards):
    remote, local = ShardSet(_pipe(motion_shards)), ShardSet(motion_shards)
    assert remote.remote and remote.manifest == local.manifest
    assert next(e.url for e in remote.shards("train")) == f"cat {motion_shards}/train/shard-000000.tar".join(
        ["pipe:", ""]
    )
    assert torch.equal(torch.from_numpy(remote.normalizer().mean), torch.from_numpy(local.normalizer().mean))
    batches = [b["ids"] for b in make_loader(remote, "train", batch_size=4, window=16, seed=3)]
    assert batches == [b["ids"] for b in make_loader(local, "train", batch_size=4, window=16, seed=3)]
    with pytest.raises(RemoteShardError, match=r"needs \{\}"):
        member_url("pipe:cat /data/shards", "manifest.json")
    # The map-style view reads each shard of a URL whole: the same items in the same order.
    held, indexed = ShardIndexDataset(remote, "train", ExampleSpec()), ShardIndexDataset(local, "train", ExampleSpec())
    assert len(held) == len(indexed) == 23
    assert all(
        {k: bytes(v) for k, v in held.raw(i).items() if k != "__key__"}
        == {k: bytes(v) for k, v in indexed.raw(i).items() if k != "__key__"}
        for i in range(len(held))
    )


def test_a_resumed_stream_continues_with_the_next_batch(motion_shards):
    def loader():
        return make_loader(ShardSet(_pipe(motion_shards)), "train", batch_size=3, window=16, seed=1)

    first = loader()
    straight = [b["features"] for b in first]
    stopped = loader()
    for count, _ in enumerate(stopped, start=1):
        stopped.advance(1)
        if count == 4:
            break
    state = stopped.state_dict()
    assert state == {"epoch": 0, "batches": 4}
    resumed = loader()
    resumed.load_state_dict(state)
    rest = [b["features"] for b in resumed]
    assert len(rest) == len(straight) - 4
    assert all(torch.equal(a, b) for a, b in zip(rest, straight[4:], strict=True))


@pytest.mark.slow
def test_the_tokenizer_trains_from_pipe_urls_with_equal_batches_on_2_ranks(motion_shards, tmp_path):
    counts = tmp_path / "counts"
    callback = f"callbacks=[{{_target_:test_remote_shards.BatchCounter,folder:'{counts}'}}]"
    env = {k: v for k, v in os.environ.items() if k not in ("MASTER_PORT", "LOCAL_RANK", "RANK", "WORLD_SIZE")}
    env.update(
        OMP_NUM_THREADS="1", WANDB_MODE="disabled", PYTHONPATH=os.pathsep.join([str(TESTS), env.get("PYTHONPATH", "")])
    )
    run_dir = tmp_path / "run"
    # 16 samples per rank and epoch (the larger two of the shards 7, 8, 8), 8 batches of 2: 10
    # steps cross an epoch boundary.
    args = [
        sys.executable,
        "-m",
        "mgpt.train.app",
        "stage=vqvae",
        *SMALL_VQ,
        f"data.shards='{_pipe(motion_shards)}'",
        "data.batch_size=4",
        "data.num_workers=0",
        "data.val_split=test",
        "trainer=ddp",
        "trainer.accelerator=cpu",
        "trainer.devices=2",
        "trainer.max_steps=10",
        "trainer.val_every_steps=5",
        "trainer.log_every_steps=5",
        "trainer.checkpoint_every_steps=0",
        "trainer.enable_progress_bar=false",
        callback,
        f"hydra.run.dir={run_dir}",
    ]
    done = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, (done.stdout + done.stderr)[-4000:]
    ranks = [json.loads((counts / f"rank-{r}.json").read_text())["sizes"] for r in (0, 1)]
    assert ranks[0] == ranks[1] == [2] * 10
    summary = json.loads((run_dir / "metrics.json").read_text())
    assert summary["steps"] == 10 and "val/mpjpe" in summary["metrics"]
    assert "data: pipe:cat" in done.stdout + done.stderr


@pytest.mark.parametrize("remote", [True, False], ids=["url", "folder"])
def test_a_run_resumes_exactly(motion_shards, tmp_path, remote):
    """Stopped after step 5 (mid-epoch: 23 samples, batches of 2) and resumed to 9 = 9 steps straight."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from mgpt.train.app import CONF_DIR
    from mgpt.train.run import run
    from mgpt.vq.checkpoint import load_tokenizer

    def cfg(steps: int, *extra: str):
        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            return compose(
                config_name="config",
                overrides=[
                    "stage=vqvae",
                    *SMALL_VQ,
                    f"data.shards='{_pipe(motion_shards) if remote else motion_shards}'",
                    "data.batch_size=2",
                    "data.num_workers=0",
                    "data.val_split=test",
                    "trainer.enable_progress_bar=false",
                    f"trainer.max_steps={steps}",
                    "trainer.val_every_steps=100",
                    "trainer.checkpoint_every_steps=5",
                    "optim.warmup_steps=1",
                    *extra,
                ],
            )

    run(cfg(9), tmp_path / "straight")
    run(cfg(9, "callbacks=[{_target_:test_remote_shards.StopAt,step:5}]"), tmp_path / "stopped")
    summary = run(cfg(9, "resume=auto"), tmp_path / "stopped")
    GlobalHydra.instance().clear()
    assert summary["resumed_from"].endswith("step-00000005")
    straight = load_tokenizer(tmp_path / "straight").model.state_dict()
    resumed = load_tokenizer(tmp_path / "stopped").model.state_dict()
    assert straight.keys() == resumed.keys()
    assert all(torch.equal(straight[k], resumed[k]) for k in straight)


def test_the_lm_stage_trains_from_token_shard_urls(tmp_path):
    """Token shards are small: the LM stages read each one whole through gopen, then sample as from a folder."""
    from lm_stage_fakes import tiny_token_set
    from test_lm_stages import _cfg

    from mgpt.train.run import run

    tokens = tiny_token_set(tmp_path / "tokens", train=4, val=2)
    steps = ["trainer.max_steps=2", "trainer.val_every_steps=2", "data.batch_size=4"]
    from_url = run(_cfg("pretrain", f"'pipe:cat {tokens}/{{}}'", *steps), run_dir=tmp_path / "url")
    from_folder = run(_cfg("pretrain", tokens, *steps), run_dir=tmp_path / "folder")
    assert from_url["steps"] == 2
    assert from_url["metrics"]["train/loss"] == from_folder["metrics"]["train/loss"]


def _evaluator_cfg(shards: str | Path, *extra: str):
    from test_evaluator_stage import _cfg

    return _cfg(
        shards,
        "data.batch_size=4",
        "data.val_split=test",
        "trainer.val_every_steps=100",
        "trainer.checkpoint_every_steps=2",
        *extra,
    )


def _evaluator_weights(run_dir: Path) -> dict[str, torch.Tensor]:
    from mgpt.evaluator.checkpoint import load_evaluator

    return load_evaluator(run_dir).model.state_dict()


def test_the_evaluator_stage_trains_and_resumes_from_motion_shard_urls(motion_shards, tmp_path):
    """Read whole like token shards, the evaluator's pairs are those of the folder: same loss, same
    weights, and a run stopped after step 2 and resumed from the URL ends as the straight run."""
    from mgpt.stages.evaluator_data import EvaluatorData
    from mgpt.train.run import run

    url = f"'{_pipe(motion_shards)}'"
    from_url = run(_evaluator_cfg(url, "trainer.max_steps=4"), run_dir=tmp_path / "url")
    from_folder = run(_evaluator_cfg(motion_shards, "trainer.max_steps=4"), run_dir=tmp_path / "folder")
    assert from_url["steps"] == from_folder["steps"] == 4
    assert from_url["metrics"]["train/loss"] == from_folder["metrics"]["train/loss"]
    straight = _evaluator_weights(tmp_path / "url")
    folder = _evaluator_weights(tmp_path / "folder")
    assert all(torch.equal(straight[k], folder[k]) for k in straight)

    run(
        _evaluator_cfg(url, "trainer.max_steps=4", "callbacks=[{_target_:test_remote_shards.StopAt,step:2}]"),
        run_dir=tmp_path / "stopped",
    )
    summary = run(_evaluator_cfg(url, "trainer.max_steps=4", "resume=auto"), run_dir=tmp_path / "stopped")
    assert summary["resumed_from"].endswith("step-00000002")
    resumed = _evaluator_weights(tmp_path / "stopped")
    assert all(torch.equal(straight[k], resumed[k]) for k in straight)

    # Two ranks: the same batches from the URL as from the folder, full-sized on both ranks.
    cfg = _evaluator_cfg(url)
    remote = EvaluatorData(cfg.data, cfg.model.evaluator).datamodule
    local = EvaluatorData(_evaluator_cfg(motion_shards).data, cfg.model.evaluator).datamodule
    for rank in (0, 1):
        batches = []
        for module in (remote, local):
            module.trainer = SimpleNamespace(global_rank=rank, world_size=2, num_devices=2, current_epoch=0)
            batches.append([b["ids"] for b in itertools.islice(module.train_dataloader(), 8)])
        assert batches[0] == batches[1]
        assert [len(ids) for ids in batches[0]] == [4] * 8


def test_a_damaged_remote_motion_shard_is_named(motion_shards, tmp_path):
    from mgpt.stages.evaluator_data import EvaluatorData

    copy = tmp_path / "shards"
    shutil.copytree(motion_shards, copy)
    damaged = copy / "train" / "shard-000001.tar"
    data = bytearray(damaged.read_bytes())
    data[600] ^= 0xFF  # inside the first member's data: same size, other bytes
    damaged.write_bytes(bytes(data))
    cfg = _evaluator_cfg(f"'{_pipe(copy)}'")
    with pytest.raises(ShardSetError, match=r"train/shard-000001\.tar is damaged"):
        EvaluatorData(cfg.data, cfg.model.evaluator)
