"""Resuming a checkpoint without the DataModule's position says so instead of restarting silently."""

import warnings
from types import SimpleNamespace

import pytest

from mgpt.data.datamodule import StageDataModule
from mgpt.train.callbacks import DataPosition


def _trainer() -> SimpleNamespace:
    datamodule = StageDataModule.__new__(StageDataModule)  # only its class name matters here
    return SimpleNamespace(datamodule=datamodule)


def test_a_checkpoint_without_the_data_position_warns():
    with pytest.warns(UserWarning, match="no data position for StageDataModule"):
        DataPosition().on_load_checkpoint(_trainer(), None, {"global_step": 10})


def test_a_checkpoint_with_the_data_position_is_quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        DataPosition().on_load_checkpoint(_trainer(), None, {"StageDataModule": {"epoch": 0, "index": 4}})
