"""The random-access view checks a sample's digest on its first read in a process only, and later
views just the frames asked for: the same frames as a full decode, damage still refused first."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
from shard_fakes import build, fake_records

from mgpt.data import random_access
from mgpt.data.integrity import ShardSetError
from mgpt.data.loader import ShardSet
from mgpt.data.motion_batch import ExampleSpec
from mgpt.data.random_access import ShardIndexDataset
from mgpt.data.schema import decode_motion_sample
from mgpt.stages.vqvae_data import WindowDataset, window_start

WINDOW = 8


@pytest.fixture()
def shards(tmp_path) -> Path:
    build(tmp_path / "s", fake_records(20, frames_of=lambda i: 10 + 3 * i), shards_per_split=2)
    return tmp_path / "s"


def _view(root: Path) -> ShardIndexDataset:
    return ShardIndexDataset(ShardSet(root), "train", ExampleSpec(), normalize=False)


def _whole(view: ShardIndexDataset, i: int) -> np.ndarray:
    return decode_motion_sample(view.raw(i), captions=False).features


def test_later_reads_skip_the_hash_and_give_the_frames_of_a_full_decode(shards, monkeypatch):
    view = _view(shards)
    hashed: list[str] = []
    check = random_access.verify_sample
    monkeypatch.setattr(
        random_access, "verify_sample", lambda path, key, *a: hashed.append(key) or check(path, key, *a)
    )
    windows = WindowDataset(view, WINDOW, seed=3)
    first = [windows[(i, 0)] for i in range(len(view))]
    assert len(hashed) == len(view)  # every sample checked before its first use
    again = [windows[(i, 1)] for i in range(len(view))]
    assert len(hashed) == len(view)  # and not again in this process
    for i, (a, b) in enumerate(zip(first, again)):
        whole = _whole(view, i)
        for epoch, example in ((0, a), (1, b)):
            start = window_start(3, epoch, i, whole.shape[0] - WINDOW + 1)
            np.testing.assert_array_equal(example["features"], whole[start : start + WINDOW])
        assert a["id"] == b["id"] == decode_motion_sample(view.raw(i)).meta.id
    # A spawned loader worker gets a pickled view: it maps the shards itself and reads the same.
    copy = WindowDataset(pickle.loads(pickle.dumps(view)), WINDOW, seed=3)
    np.testing.assert_array_equal(copy[(5, 1)]["features"], again[5]["features"])


def test_a_damaged_sample_is_refused_on_its_first_read_and_never_remembered(shards):
    entry = json.loads((shards / "manifest.json").read_text())["splits"]["train"]["shards"][0]
    offset, size = json.loads((shards / entry["index"]).read_text())[0][1]["features.npy"]
    path = shards / entry["path"]
    data = bytearray(path.read_bytes())
    data[offset + size - 3] ^= 0x7F
    path.write_bytes(bytes(data))
    windows = WindowDataset(_view(shards), WINDOW, seed=0)
    for epoch in (0, 1):  # refused every time, not only once
        with pytest.raises(ShardSetError, match=r"shard-000000\.tar is damaged: the SHA-256 of sample"):
            windows[(0, epoch)]
    assert windows[(1, 0)]["features"].shape == (WINDOW, 263)  # the other samples still read


def test_keyed_draws_and_window_starts_are_fixed_by_their_key_and_uniform():
    from mgpt.data.motion_batch import KeyedDraws

    a, b = KeyedDraws(0, 1, 2), KeyedDraws(0, 1, 2)
    assert [a.random() for _ in range(5)] == [b.random() for _ in range(5)]
    assert KeyedDraws(0, 1, 2).random() != KeyedDraws(0, 2, 1).random()
    draws = np.array([KeyedDraws(7, 0, i).random() for i in range(20_000)])
    assert draws.min() >= 0.0 and draws.max() < 1.0
    counts = np.bincount((draws * 10).astype(int), minlength=10)
    assert np.all(np.abs(counts - 2000) < 200)  # ~4.5 standard deviations
    starts = np.bincount([window_start(3, 1, i, 5) for i in range(20_000)], minlength=5)
    assert np.all(np.abs(starts - 4000) < 300)
