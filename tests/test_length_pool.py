"""Length pools (mgpt.data.length_pool): every sample once, batches of similar lengths, exact
resume inside a pool, the same stream split over ranks, and the data module's checks."""

from __future__ import annotations

import itertools

import pytest
import torch

from mgpt.data.config import DataConfig
from mgpt.data.datamodule import StageDataModule
from mgpt.data.length_pool import LOSS_TOKENS, LengthPooledLoader, LengthPooling
from mgpt.data.sampler import EpochTaggedSampler, ResumableDistributedSampler
from mgpt.lm.examples import Seq2SeqExample, collate_with_tasks, length_key, target_tokens

N, MICRO, POOL = 23, 4, 3


class Lengths(torch.utils.data.Dataset):
    """Item = its key and a length that depends on the index only (as an LM example's)."""

    def __len__(self) -> int:
        return N

    def __getitem__(self, key):
        index, epoch = key
        return index, epoch, (index * 7) % 11 + 1


def third(item):
    return item[2]


def loader(rank: int = 0, world: int = 1, consumed: int = 0, seed: int = 3, workers: int = 0) -> LengthPooledLoader:
    sampler = EpochTaggedSampler(ResumableDistributedSampler(N, rank, world, seed=seed))
    sampler.advance(consumed)
    return LengthPooledLoader(Lengths(), sampler, MICRO, POOL, LengthPooling(third), list, seed, num_workers=workers)


def take(batches, n):
    return list(itertools.islice(iter(batches), n))


def test_a_pool_holds_its_stream_positions_once_sorted_into_batches_in_a_seeded_order():
    pooled = loader()
    batches = take(pooled, 4 * POOL)
    plain = list(itertools.islice(pooled.sampler.keys_from(0), 4 * POOL * MICRO))
    assert all(len(b) == MICRO for b in batches)
    for p in range(4):
        pool = batches[p * POOL : (p + 1) * POOL]
        # The pool is exactly the stream's next POOL * MICRO samples, each once ...
        assert sorted((i, e) for b in pool for i, e, _ in b) == sorted(plain[p * POOL * MICRO : (p + 1) * POOL * MICRO])
        # ... cut by length: the batches' ranges of lengths do not interleave.
        spans = sorted((min(x[2] for x in b), max(x[2] for x in b)) for b in pool)
        assert all(hi <= lo for (_, hi), (lo, _) in itertools.pairwise(spans))
        # Handed out in the pool's own seeded order (not always shortest first).
        order = list(pooled.batch_order(p))
        assert [spans.index((min(x[2] for x in b), max(x[2] for x in b))) for b in pool] == order
    orders = [list(pooled.batch_order(p)) for p in range(8)]
    assert any(order != sorted(order) for order in orders)
    assert [list(loader(seed=4).batch_order(p)) for p in range(8)] != orders


def test_pools_pad_less_than_the_stream_order():
    def padding(batches):
        return sum(max(x[2] for x in b) * len(b) - sum(x[2] for x in b) for b in batches)

    stream = Lengths()
    keys = list(itertools.islice(EpochTaggedSampler(ResumableDistributedSampler(N, seed=3)).keys_from(0), 12 * MICRO))
    plain = [[stream[k] for k in keys[i : i + MICRO]] for i in range(0, len(keys), MICRO)]
    assert padding(take(loader(), 12)) < padding(plain) / 2


@pytest.mark.parametrize("into", [0, 1, 2, POOL, POOL + 2])
def test_a_resume_inside_a_pool_continues_with_the_uninterrupted_batches(into):
    uninterrupted = take(loader(), 3 * POOL)
    resumed = take(loader(consumed=into * MICRO), 3 * POOL - into)
    assert resumed == uninterrupted[into:]


def test_loader_workers_build_the_same_pools():
    assert take(loader(workers=2), 2 * POOL) == take(loader(), 2 * POOL)


def test_ranks_split_each_pool_of_the_global_stream():
    world = 2
    ranks = [take(loader(rank=r, world=world), 2 * POOL) for r in range(world)]
    stream = list(itertools.islice(ResumableDistributedSampler(N, 0, 1, seed=3).keys(), 2 * POOL * MICRO * world))
    for p in range(2):
        seen = [(i, e) for r in range(world) for b in ranks[r][p * POOL : (p + 1) * POOL] for i, e, _ in b]
        assert sorted(seen) == sorted(stream[p * POOL * MICRO * world : (p + 1) * POOL * MICRO * world])
    # Resuming one rank inside a pool (both ranks at the same global position) continues it exactly.
    assert take(loader(rank=1, world=world, consumed=2 * MICRO * world), POOL) == ranks[1][2 : 2 + POOL]


def test_the_data_module_pools_lm_examples_and_refuses_what_cannot_be_pooled():
    class Examples(torch.utils.data.Dataset):
        def __len__(self) -> int:
            return 40

        def __getitem__(self, key):
            i, _ = key
            return Seq2SeqExample(list(range(1, 2 + i % 9)), list(range(1, 2 + (i * 5) % 13)), "t2m")

    collate = lambda rows: collate_with_tasks(rows, pad_id=0)  # noqa: E731
    config = DataConfig(batch_size=8, num_workers=0, length_pool_batches=4)
    module = StageDataModule(
        config, Examples(), None, collate, pooling=LengthPooling(length_key, loss_tokens=target_tokens)
    )
    train = module.train_dataloader()
    assert isinstance(train, LengthPooledLoader)
    batches = take(train, 8)
    assert all(b["input_ids"].shape[0] == 8 and len(b["task"]) == 8 for b in batches)
    # Loss weights: a pool's batches share its mean target tokens per batch, so a batch's tokens
    # weigh 1 / LOSS_TOKENS each whatever the batch, and a pool's weights add up to its batches.
    for pool in (batches[:4], batches[4:]):
        assert len({float(b[LOSS_TOKENS]) for b in pool}) == 1
        assert sum(int((b["labels"] != -100).sum()) / float(b[LOSS_TOKENS]) for b in pool) == pytest.approx(4)
    # Position: the sampler the DataPosition callback advances, saved and restored by the module.
    train.sampler.advance(3 * 8)
    resumed = StageDataModule(
        config, Examples(), None, collate, pooling=LengthPooling(length_key, loss_tokens=target_tokens)
    )
    resumed.load_state_dict(module.state_dict())
    after = next(iter(resumed.train_dataloader()))
    assert torch.equal(after["labels"], batches[3]["labels"])
    with pytest.raises(ValueError, match="cannot be pooled by length"):
        StageDataModule(config, Examples(), None, collate)
    with pytest.raises(ValueError, match="a streamed shard set cannot be pooled"):
        StageDataModule(
            config, lambda **kw: None, None, collate, pooling=LengthPooling(length_key, loss_tokens=target_tokens)
        )
    with pytest.raises(ValueError, match="length_pool_batches must be >= 1"):
        StageDataModule(DataConfig(length_pool_batches=0), Examples(), None, collate)
