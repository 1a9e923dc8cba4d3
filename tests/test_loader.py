"""Streaming shard loader: exact coverage per epoch across simulated ranks x workers, equal batch
counts with uneven shards, seeded epoch-aware order, windows, padding/masks, normalisation."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import torch
from shard_fakes import DIM, build, fake_record, fake_records

from mgpt.data.loader import ShardSet, make_loader, plan_epoch
from mgpt.data.motion_batch import ExampleSpec
from mgpt.data.random_access import ShardIndexDataset
from mgpt.data.records import Caption

WORLD, WORKERS = 2, 2


@pytest.fixture(scope="module")
def even_shards(tmp_path_factory):
    out = tmp_path_factory.mktemp("even") / "shards"
    records = fake_records(48, split_of=lambda i: "val" if i % 6 == 5 else "train")
    build(out, records, shards_per_split=8)  # train: 40 samples in 8 shards of 5; val: 8 in 8 of 1
    return out, records


@pytest.fixture(scope="module")
def uneven_shards(tmp_path_factory):
    out = tmp_path_factory.mktemp("uneven") / "shards"
    build(out, fake_records(23), shards_per_split=5)  # shard sizes 4 or 5, 5 shards for 4 slots
    return out


def run_epoch(root, split="train", epoch=0, rank_world=(None, None), **kw):
    """ids per rank and batch counts per rank for one epoch (each rank iterated in-process)."""
    kw = {"batch_size": 3, "num_workers": WORKERS, "seed": 5, **kw}
    ranks = range(WORLD) if rank_world == (None, None) else [rank_world[0]]
    ids, batches, lengths, repeats = {}, {}, {}, {}
    for rank in ranks:
        loader = make_loader(root, split, rank=rank, world_size=WORLD, **kw)
        loader.set_epoch(epoch)
        got = list(loader)
        ids[rank] = [i for b in got for i in b["ids"]]
        repeats[rank] = sum(int(b["repeat"].sum()) for b in got)
        batches[rank] = len(got)
        lengths[rank] = len(loader)
    return ids, batches, lengths, repeats


def test_every_sample_seen_once_per_epoch_with_equal_batches(even_shards):
    root, records = even_shards
    train_ids = sorted(r.id for r in records if r.split == "train")
    for epoch in (0, 1):
        ids, batches, lengths, repeats = run_epoch(root, epoch=epoch)
        seen = ids[0] + ids[1]
        assert sorted(seen) == train_ids  # once each: no sample missing, none twice
        assert batches[0] == batches[1] == lengths[0] == lengths[1]
        assert repeats == {0: 0, 1: 0}


def test_fewer_shards_than_slots_split_samples_exactly_once(tmp_path):
    build(tmp_path / "s", fake_records(12), shards_per_split=2)  # 2 shards of 6 for 4 slots
    ids, batches, lengths, repeats = run_epoch(tmp_path / "s", batch_size=2)
    assert sorted(ids[0] + ids[1]) == [f"{i:06d}" for i in range(12)]
    assert batches[0] == batches[1] == lengths[0] == 4 and repeats == {0: 0, 1: 0}


def test_uneven_shards_give_equal_counts_with_counted_repeats(uneven_shards):
    per_epoch = []
    for epoch in (0, 1, 2):
        ids, batches, lengths, repeats = run_epoch(uneven_shards, epoch=epoch)
        assert batches[0] == batches[1] == lengths[0] == lengths[1]
        per_epoch.append(batches[0])
    assert len(set(per_epoch)) == 1  # the same batch count in every epoch, too
    ids, batches, lengths, repeats = run_epoch(uneven_shards)
    assert len(ids[0]) == len(ids[1])
    seen = Counter(ids[0] + ids[1])
    assert set(seen) == {f"{i:06d}" for i in range(23)}
    sizes = [s.samples for s in ShardSet(uneven_shards).shards("train")]
    plan = plan_epoch(sizes, WORLD * WORKERS, 5, 0, True)
    assert sum(seen.values()) - 23 == plan.repeats == repeats[0] + repeats[1] > 0
    plans = [plan_epoch(sizes, WORLD * WORKERS, 5, e, True) for e in range(20)]
    assert len({max(p.own) for p in plans}) > 1 and len(sizes) == 5  # what a slot owns varies...
    assert {p.per_slot for p in plans} == {plan.per_slot}  # ...what it yields does not


def test_more_slots_than_samples(tmp_path):
    build(tmp_path / "s", fake_records(3), shards_per_split=1)
    ids, batches, lengths, _ = run_epoch(tmp_path / "s", num_workers=2, batch_size=1)  # 4 slots, 3 samples
    assert batches[0] == batches[1] == lengths[0] == 2
    assert set(ids[0] + ids[1]) == {"000000", "000001", "000002"}


def test_order_depends_on_seed_and_epoch_only(even_shards):
    root, _ = even_shards
    order = lambda **kw: run_epoch(root, rank_world=(0, WORLD), **kw)[0][0]  # noqa: E731
    first = order(epoch=0)
    assert order(epoch=0) == first
    assert order(epoch=1) != first
    assert order(epoch=0, seed=6) != first
    assert sorted(order(epoch=1)) != sorted(first)  # the shards a rank reads change between epochs too


def test_epoch_advances_on_each_iteration(even_shards):
    root, _ = even_shards
    loader = make_loader(root, "train", batch_size=4, rank=0, world_size=1, seed=1)
    epoch0 = [i for b in loader for i in b["ids"]]
    epoch1 = [i for b in loader for i in b["ids"]]
    loader.set_epoch(0)
    assert [i for b in loader for i in b["ids"]] == epoch0 != epoch1


def test_windows_have_the_right_shape_padding_and_mask(tmp_path):
    lengths_in = [5, 9, 16, 23, 40, 11]
    build(tmp_path / "s", [fake_record(i, t) for i, t in enumerate(lengths_in)], min_frames=4, shards_per_split=2)
    loader = make_loader(tmp_path / "s", "train", batch_size=3, window=16, rank=0, world_size=1, normalize=False)
    by_id = {f"{i:06d}": t for i, t in enumerate(lengths_in)}
    n = 0
    for batch in loader:
        assert batch["features"].shape[1:] == (16, DIM) and batch["features"].dtype == torch.float32
        assert batch["lengths"].dtype == torch.int64 and batch["mask"].dtype == torch.bool
        for row, sid in enumerate(batch["ids"]):
            length = min(by_id[sid], 16)
            assert batch["lengths"][row] == length
            assert batch["mask"][row].tolist() == [True] * length + [False] * (16 - length)
            assert torch.all(batch["features"][row, length:] == 0)
            assert torch.all(batch["features"][row, :length].abs().sum(-1) > 0)
            n += 1
    assert n == len(lengths_in)


def test_whole_motions_pick_a_caption_and_crop_subclips(tmp_path):
    caps = [Caption("the sub clip", tokens=["sub/ADJ"], start=0.5, end=1.5)]  # frames [10, 30)
    records = [fake_record(0, 40, captions=caps), fake_record(1, 25)]
    build(tmp_path / "s", records, shards_per_split=1)
    raw = make_loader(tmp_path / "s", "train", batch_size=2, rank=0, world_size=1, normalize=False, shuffle=False)
    batch = next(iter(raw))
    row = batch["ids"].index("000000")
    assert batch["captions"][row] == "the sub clip" and batch["tokens"][row] == ["sub/ADJ"]
    assert batch["lengths"][row] == 20
    assert torch.equal(batch["features"][row, :20], torch.from_numpy(records[0].features[10:30]))
    other = 1 - row
    assert batch["captions"][other] in {c.text for c in records[1].captions}
    assert batch["features"].shape[1] == 25 and batch["mask"][row].sum() == 20


def test_normalisation_uses_the_shard_sets_train_statistics(even_shards):
    root, records = even_shards
    train = [r.features for r in records if r.split == "train"]
    shard_set = ShardSet(root)
    normalizer = shard_set.normalizer()
    assert np.allclose(normalizer.mean, np.concatenate(train).mean(0), atol=1e-4)
    kw = {"batch_size": 4, "rank": 0, "world_size": 1, "seed": 3}
    plain = next(iter(make_loader(root, "train", normalize=False, **kw)))
    normed = next(iter(make_loader(root, "train", **kw)))
    assert plain["ids"] == normed["ids"]
    mask = normed["mask"]
    expected = (plain["features"] - torch.from_numpy(normalizer.mean).float()) / torch.from_numpy(
        normalizer.std
    ).float()
    assert torch.allclose(normed["features"][mask], expected[mask], atol=1e-5)
    assert not torch.allclose(normed["features"][mask], plain["features"][mask])


def test_random_access_view_matches_the_shards(even_shards):
    root, records = even_shards
    view = ShardIndexDataset(ShardSet(root), "val", ExampleSpec(window=8), seed=2)
    val = {r.id: r for r in records if r.split == "val"}
    assert len(view) == len(val)
    for i in range(len(view)):
        ex = view[i]
        raw = val[ex["id"]].features
        start = next(s for s in range(len(raw) - 7) if np.array_equal(raw[s : s + 8], ex["features"]))
        assert ex["features"].shape == (8, DIM) and start >= 0
    assert np.array_equal(view[3]["features"], view[3]["features"])  # seeded by (seed, epoch, index)
    batch = view.collate_fn()([view[0], view[1]])
    normalizer = ShardSet(root).normalizer()
    assert torch.allclose(batch["features"][0], torch.from_numpy(normalizer.normalize(view[0]["features"])))
    assert batch["features"].shape == (2, 8, DIM) and bool(batch["mask"].all())


def test_random_access_view_resumes_exactly_with_a_stateful_loader(even_shards):
    from torchdata.stateful_dataloader import StatefulDataLoader

    root, _ = even_shards
    view = ShardIndexDataset(ShardSet(root), "train", ExampleSpec(window=8), seed=4)

    def loader():
        return StatefulDataLoader(
            view, batch_size=4, shuffle=True, collate_fn=view.collate_fn(), generator=torch.Generator().manual_seed(9)
        )

    first = loader()
    it = iter(first)
    for _ in range(3):
        next(it)
    state = first.state_dict()
    expected = [next(it) for _ in range(3)]
    resumed = loader()
    resumed.load_state_dict(state)
    resumed_it = iter(resumed)
    got = [next(resumed_it) for _ in range(3)]
    for a, b in zip(expected, got, strict=True):
        assert a["ids"] == b["ids"] and torch.equal(a["features"], b["features"])


def test_rank_comes_from_arguments_then_the_trainer_then_the_process_group(even_shards):
    from types import SimpleNamespace

    from mgpt.devices import rank_world

    assert rank_world() == (0, 1)  # no process group in this process
    assert rank_world(SimpleNamespace(global_rank=1, world_size=3)) == (1, 3)
    root, _ = even_shards
    assert make_loader(root, "train", batch_size=2, rank=1, world_size=2).dataset.rank == 1
    with pytest.raises(ValueError, match="outside world size"):
        make_loader(root, "train", batch_size=2, rank=2, world_size=2)


def test_clear_errors_for_bad_shard_sets_and_worker_mismatch(even_shards, tmp_path):
    import json

    from torch.utils.data import DataLoader

    from mgpt.data.loader import ShardSetError

    with pytest.raises(ShardSetError, match="manifest.json is missing"):
        ShardSet(tmp_path)
    root, _ = even_shards
    manifest = json.loads((root / "manifest.json").read_text())
    (tmp_path / "manifest.json").write_text(json.dumps({**manifest, "schema_version": 99}))
    with pytest.raises(ShardSetError, match="schema version 99"):
        ShardSet(tmp_path)
    with pytest.raises(ShardSetError, match="split 'nope'"):
        ShardSet(root).shards("nope")
    stream = make_loader(root, "train", batch_size=4, num_workers=2, rank=0, world_size=1).dataset
    with pytest.raises(RuntimeError, match="built for 2 workers"):
        next(iter(DataLoader(stream, batch_size=None, num_workers=0)))
