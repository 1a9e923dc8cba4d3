"""data.num_workers: an explicit count always wins; null picks one from the CPUs the process may
use (none on 2 cores, where workers slowed every stage loader), and every loader of a stage,
the streamed one included, gets the same resolved count."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

import mgpt.train.app  # noqa: F401  (registers the structured base config)
from mgpt.data.config import MAX_AUTO_WORKERS, DataConfig, loader_workers, usable_cpus
from mgpt.data.datamodule import StageDataModule

CONF = Path(__file__).resolve().parents[1] / "mgpt" / "conf"


@pytest.mark.parametrize(
    ("cpus", "per_node", "expected"),
    [(1, 1, 0), (2, 1, 0), (3, 1, 1), (4, 1, 2), (8, 1, 4), (64, 1, MAX_AUTO_WORKERS), (16, 8, 0), (64, 8, 4)],
)
def test_the_automatic_count_follows_each_training_processs_share_of_the_cpus(cpus, per_node, expected):
    assert loader_workers(None, per_node, cpus=cpus) == expected


def test_an_explicit_count_always_wins_and_a_negative_one_is_refused():
    assert loader_workers(3, cpus=2) == 3
    assert loader_workers(0, 1, cpus=64) == 0
    assert loader_workers(6, 8, cpus=16) == 6
    with pytest.raises(ValueError, match="data.num_workers must be >= 0 or null"):
        loader_workers(-1)


def test_the_cpu_count_is_the_processs_affinity_not_the_machines(monkeypatch):
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: set(range(6)), raising=False)
    monkeypatch.setattr("os.cpu_count", lambda: 128)
    assert usable_cpus() == 6
    assert loader_workers(None) == 3


class Keys(torch.utils.data.Dataset):
    def __len__(self):
        return 8

    def __getitem__(self, key):
        return key


def test_every_loader_of_a_stage_gets_the_resolved_count(monkeypatch):
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: set(range(8)), raising=False)
    auto = StageDataModule(DataConfig(batch_size=2, num_workers=None), Keys(), Keys(), list)
    assert auto.train_dataloader().num_workers == auto.val_dataloader().num_workers == 4
    two_devices = StageDataModule(DataConfig(batch_size=2, num_workers=None), Keys(), Keys(), list)
    two_devices.trainer = SimpleNamespace(global_rank=0, world_size=2, num_devices=2, current_epoch=0)
    assert two_devices.val_dataloader().num_workers == 2  # 4 CPUs per training process
    explicit = StageDataModule(DataConfig(batch_size=2, num_workers=1), Keys(), None, list)
    assert explicit.train_dataloader().num_workers == 1
    # A streamed shard set's factory is handed the same count, which its ShardStream checks
    # against the workers it runs under.
    seen = {}

    def factory(**kwargs):
        seen.update(kwargs)
        return SimpleNamespace(state_dict=dict)

    StageDataModule(DataConfig(batch_size=2, num_workers=None), factory, None, list).train_dataloader()
    assert seen["num_workers"] == 4 and seen["batch_size"] == 2


def test_the_yaml_default_is_automatic_and_a_command_line_count_overrides_it():
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(CONF), version_base=None):
            assert compose("config").data.num_workers is None
            assert compose("config", overrides=["data.num_workers=4"]).data.num_workers == 4
            assert compose("config", overrides=["experiment=quickstart"]).data.num_workers == 0
            assert compose("config", overrides=["data.num_workers=null"]).data.num_workers is None
    finally:
        GlobalHydra.instance().clear()
