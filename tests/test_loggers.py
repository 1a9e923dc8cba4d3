"""Hyperparameters reach every logger (W&B config, CSV hparams.yaml), W&B follows WANDB_DIR /
WANDB_PROJECT, logger groups compose, enumerated settings fail at composition, and `callbacks:`
entries are instantiated and run."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import lightning as L
import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.errors import ConfigCompositionException
from vq_testing import SMALL_VQ, compose_vqvae, procedural_shards
from wandb_records import run_config, wait_until_complete

from mgpt.train.app import CONF_DIR
from mgpt.train.loggers import TENSORBOARD_MISSING, build_loggers
from mgpt.train.run import run

TINY_RUN = [
    *SMALL_VQ,
    "data.batch_size=8",
    "trainer.max_steps=2",
    "trainer.val_every_steps=2",
    "trainer.log_every_steps=1",
    "trainer.limit_val_batches=1",
]


@pytest.fixture(autouse=True)
def _fresh_hydra():
    GlobalHydra.instance().clear()
    yield
    GlobalHydra.instance().clear()


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return procedural_shards(tmp_path_factory.mktemp("procedural"), num_motions=40)


def _compose(*overrides: str):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


class MarkerCallback(L.Callback):
    """Writes `path` with the number of training batches it saw (a `callbacks:` entry of the test)."""

    def __init__(self, path: str, label: str) -> None:
        self.path, self.label, self.batches = Path(path), label, 0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.batches += 1

    def on_train_end(self, trainer, pl_module) -> None:
        self.path.write_text(json.dumps({"label": self.label, "batches": self.batches}))


def test_wandb_offline_run_and_csv_hold_the_resolved_config(shards, tmp_path, monkeypatch):
    wandb_dir = tmp_path / "wandb_home"
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_DIR", str(wandb_dir))
    monkeypatch.setenv("WANDB_PROJECT", "k-sweep")
    monkeypatch.setenv("WANDB_SILENT", "true")
    cfg = compose_vqvae(shards, [*TINY_RUN, "logger=wandb", "logger.also=[csv]", "logger.group=codebook-k"])
    run(cfg, tmp_path / "run")
    (log,) = wandb_dir.glob("wandb/offline-run-*/*.wandb")  # in WANDB_DIR, not in the run folder
    assert not (tmp_path / "run" / "wandb").exists()
    wait_until_complete(log)
    config = run_config(log)
    assert config["model.vq.codebook_size"] == 64 and config["trainer.strategy"] == "single"
    assert config["derived.global_batch"] == 8 and config["derived.world_size"] == 1
    assert config["derived.per_device_batch"] == 8 and config["derived.accumulate_grad_batches"] == 1
    assert "derived.git_revision" in config and config["logger.group"] == "codebook-k"
    hparams = yaml.safe_load((tmp_path / "run" / "logs" / "hparams.yaml").read_text())
    assert hparams["model"]["vq"]["codebook_size"] == 64 and hparams["derived"]["global_batch"] == 8
    assert hparams["logger"]["group"] == "codebook-k"


def test_csv_alone_writes_hparams_yaml_and_a_callbacks_entry_is_instantiated_and_runs(shards, tmp_path):
    # One run for both: the default logger (CSV alone) and a `callbacks:` entry of the command line.
    marker = tmp_path / "marker.json"
    entry = f"callbacks=[{{_target_:test_loggers.MarkerCallback,path:'{marker}',label:mine}}]"
    run(compose_vqvae(shards, [*TINY_RUN, entry]), tmp_path / "run")
    hparams = yaml.safe_load((tmp_path / "run" / "logs" / "hparams.yaml").read_text())
    assert hparams["stage"] == "vqvae" and hparams["model"]["vq"]["codebook_size"] == 64
    assert hparams["derived"]["world_size"] == 1
    assert json.loads(marker.read_text()) == {"label": "mine", "batches": 2}


def test_a_bad_callbacks_entry_is_one_clear_error(shards, tmp_path):
    cfg = compose_vqvae(shards, [*TINY_RUN, "callbacks=[{_target_:no_such_module.Thing}]"])
    with pytest.raises(ValueError, match=r"callbacks\[0\]"):
        run(cfg, tmp_path)


@pytest.mark.parametrize("group", ["csv", "tensorboard", "wandb"])
def test_logger_groups_compose(group):
    assert _compose(f"logger={group}").logger.kind == group


@pytest.mark.parametrize(
    "override,valid",
    [
        ("trainer.strategy=dpp", "single, ddp, fsdp, ddp_spawn"),
        ("logger.kind=wandbb", "csv, tensorboard, wandb"),
        ("trainer.accelerator=gpuu", "auto, cpu, gpu"),
    ],
)
def test_a_misspelled_choice_fails_at_composition_listing_the_valid_values(override, valid):
    with pytest.raises(ConfigCompositionException) as err:
        _compose(override)
    message = str(err.value) + str(err.value.__cause__)
    assert valid in message, message


def test_tensorboard_missing_is_one_line(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "tensorboard", None)
    monkeypatch.setitem(sys.modules, "tensorboardX", None)
    with pytest.raises(ValueError) as err:
        build_loggers(["tensorboard"], tmp_path, None, None, "run")
    assert str(err.value) == TENSORBOARD_MISSING and "\n" not in str(err.value)


def _csv_rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "logs" / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_a_resumed_run_keeps_its_csv_history_and_logs_each_step_once(shards, tmp_path):
    """Lightning's CSV logger deletes metrics.csv when its folder exists; a preempted run resumed in
    its own folder must keep the rows before the checkpoint and not repeat the retrained steps."""
    common = [*TINY_RUN, "trainer.max_steps=6", "trainer.val_every_steps=6", "trainer.checkpoint_every_steps=3"]
    straight, preempted = tmp_path / "straight", tmp_path / "preempted"
    run(compose_vqvae(shards, common), straight)
    # A preemption after step 5: the run folder holds the step-3 checkpoint and rows up to step 4.
    run(compose_vqvae(shards, [*common, "trainer.max_steps=5"]), preempted)
    before = _csv_rows(preempted)
    assert max(int(r["step"]) for r in before) == 4
    run(compose_vqvae(shards, [*common, "resume=auto"]), preempted)

    def train_steps(rows):
        return [int(r["step"]) for r in rows if r.get("train/loss")]

    rows = _csv_rows(preempted)
    assert train_steps(rows) == train_steps(_csv_rows(straight)) == sorted(set(train_steps(rows)))
    assert [r for r in rows if int(r["step"]) <= 3] == [r for r in before if int(r["step"]) <= 3]


def test_a_fresh_run_in_a_used_folder_starts_its_csv_over(tmp_path):
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "metrics.csv").write_text("step,old\n7,1.0\n")
    (logger,) = build_loggers(["csv"], tmp_path, None, None, "run")
    logger.log_metrics({"new": 2.0}, step=0)
    logger.save()
    assert _csv_rows(tmp_path) == [{"new": "2.0", "step": "0"}]


def test_secondary_training_metrics_are_logged_on_the_steps_lightning_writes(shards, tmp_path):
    run(compose_vqvae(shards, [*TINY_RUN, "trainer.max_steps=7", "trainer.log_every_steps=3"]), tmp_path)
    rows = _csv_rows(tmp_path)
    loss_steps = [int(r["step"]) for r in rows if r.get("train/loss")]
    assert loss_steps == [2, 5]
    for name in ("train/loss_features", "train/perplexity", "train/reset_codes"):
        assert [int(r["step"]) for r in rows if r.get(name)] == loss_steps, name
    # Each written row's parts are of the step that wrote it, not left over from an earlier step:
    # they add up to that row's total (VQConfig's default weights 1, 0.5, 0.02).
    for r in (r for r in rows if r.get("train/loss")):
        parts = float(r["train/loss_features"]) + 0.5 * float(r["train/loss_joints"])
        parts += 0.02 * float(r["train/loss_commit"])
        assert parts == pytest.approx(float(r["train/loss"]), rel=1e-5)
