"""The resumable sampler's global stream and the global-batch rule."""

from __future__ import annotations

import itertools

import pytest
import torch

from mgpt.data.sampler import ResumableDistributedSampler
from mgpt.train.batching import BatchSizeError, resolve_batching


def _take(sampler, n):
    return list(itertools.islice(iter(sampler), n))


def test_ranks_partition_each_epoch_exactly_once():
    world, n = 4, 24
    seen = [i for r in range(world) for i in _take(ResumableDistributedSampler(n, r, world, seed=3), n // world)]
    assert sorted(seen) == list(range(n))


def test_epochs_reshuffle_and_seed_fixes_order():
    a = _take(ResumableDistributedSampler(10, seed=1), 20)
    assert sorted(a[:10]) == sorted(a[10:]) == list(range(10))
    assert a[:10] != a[10:]
    assert a == _take(ResumableDistributedSampler(10, seed=1), 20)
    assert a != _take(ResumableDistributedSampler(10, seed=2), 20)


def test_resume_on_another_world_size_continues_the_global_stream():
    n, consumed = 30, 12
    stream = _take(ResumableDistributedSampler(n, 0, 1, seed=5), 60)
    # 2 ranks after 12 consumed samples: rank r reads global positions 12 + r, 14 + r, ...
    for rank in range(2):
        s = ResumableDistributedSampler(n, rank, 2, seed=5)
        s.load_state_dict({"consumed": consumed, "seed": 5, "num_samples": n})
        assert _take(s, 10) == stream[consumed + rank : consumed + rank + 20 : 2]


def test_state_from_other_dataset_is_refused():
    s = ResumableDistributedSampler(10, seed=0)
    with pytest.raises(ValueError, match="different dataset"):
        s.load_state_dict({"consumed": 3, "seed": 0, "num_samples": 11})


@pytest.mark.parametrize("world,cap,micro,accum", [(8, None, 32, 1), (64, None, 4, 1), (8, 16, 16, 2), (1, 64, 64, 4)])
def test_global_batch_stays_fixed(world, cap, micro, accum):
    b = resolve_batching(256, world, cap)
    assert (b.micro_batch, b.accumulate) == (micro, accum)
    assert b.micro_batch * b.world_size * b.accumulate == 256


def test_indivisible_global_batch_is_a_clear_error():
    with pytest.raises(BatchSizeError, match="multiple of 3"):
        resolve_batching(256, 3)


def test_validation_split_smaller_than_the_world_is_a_clear_error():
    from mgpt.data.sampler import StridedSampler

    assert [list(StridedSampler(5, r, 2)) for r in range(2)] == [[0, 2, 4], [1, 3]]
    with pytest.raises(ValueError, match="fewer than the 2 ranks"):
        StridedSampler(1, 1, 2)


def test_the_stage_datamodule_resumes_its_position_and_refuses_another_kind_of_position():
    from types import SimpleNamespace

    from mgpt.data.config import DataConfig
    from mgpt.data.datamodule import StageDataModule

    class Keys(torch.utils.data.Dataset):
        """Seven items, each its own key (index, epoch)."""

        def __len__(self):
            return 7

        def __getitem__(self, key):
            return key

    def module(val=None):
        return StageDataModule(DataConfig(batch_size=2, num_workers=0, seed=4), Keys(), val, list)

    first = module()
    loader = first.train_dataloader()
    batches = iter(loader)
    for _ in range(2):
        next(batches)
        loader.sampler.advance(2)
    expected = next(batches)
    resumed = module()
    resumed.load_state_dict(first.state_dict())
    assert next(iter(resumed.train_dataloader())) == expected  # (index, epoch) keys of the next batch
    streamed = module()
    streamed.load_state_dict({"epoch": 0, "batches": 3})  # a streamed (URL) run's position
    with pytest.raises(ValueError, match="kind \\(folder or URL\\) the run started with"):
        streamed.train_dataloader()
    # Every stage's validation split goes through StridedSampler and its clear error.
    tiny_val = module(val=[0])
    tiny_val.trainer = SimpleNamespace(global_rank=1, world_size=2, num_devices=2)
    with pytest.raises(ValueError, match="fewer than the 2 ranks"):
        tiny_val.val_dataloader()
