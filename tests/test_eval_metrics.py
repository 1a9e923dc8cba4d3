"""Embedding, completion and reconstruction metrics: hand values, invariants, and DDP gathering."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from dist_testing import free_port

from mgpt.eval.metrics import (
    MPJPE,
    PAMPJPE,
    AccelerationError,
    AverageDisplacementError,
    CIDErD,
    Diversity,
    FinalDisplacementError,
    FrechetDistance,
    MetricInputError,
    MultimodalDistance,
    MultiModality,
    RPrecision,
    bleu_score,
    rouge_l,
)


def test_r_precision_hand_computed_group() -> None:
    # 1-D embeddings; caption i vs motions: t0=0 is nearest m2 (0.5) then m0 (1) -> rank 1;
    # t1=10 nearest m1 (10) -> rank 0; t2=4 nearest m2 (0.5)? no: |4-0.5|=3.5, |4-1|=3 -> m0 first,
    # m2 second -> rank 1.
    text = torch.tensor([[0.0], [10.0], [4.0]])
    motion = torch.tensor([[1.0], [10.0], [0.5]])
    metric = RPrecision(top_k=3, group_size=3)
    metric.update(text, motion)
    assert metric.compute().tolist() == pytest.approx([1 / 3, 1.0, 1.0])
    # Ranking captions for each motion instead: m0=1 nearest t0 (rank 0); m1 rank 0;
    # m2=0.5 nearest t0 (0.5), then t2 (3.5) -> rank 1.
    by_motion = RPrecision(top_k=2, group_size=3, query="motion")
    by_motion.update(text, motion)
    assert by_motion.compute().tolist() == pytest.approx([2 / 3, 1.0])


def test_r_precision_perfect_and_random() -> None:
    gen = torch.Generator().manual_seed(0)
    emb = torch.randn(320, 8, generator=gen)
    perfect = RPrecision()
    perfect.update(emb, emb + 1e-3)
    assert perfect.compute().tolist() == [1.0, 1.0, 1.0]
    chance = RPrecision()
    chance.update(torch.randn(6400, 8, generator=gen), torch.randn(6400, 8, generator=gen))
    top = chance.compute()
    assert abs(top[2].item() - 3 / 32) < 0.015 and abs(top[0].item() - 1 / 32) < 0.01
    too_few = RPrecision()
    too_few.update(emb[:31], emb[:31])
    with pytest.raises(MetricInputError, match="at least 32"):
        too_few.compute()


def _stable_argsort_r_precision(
    text: torch.Tensor,
    motion: torch.Tensor,
    seed: int,
    query: str,
    top_k: int = 3,
    group: int = 32,
    ties_are_hits: bool = False,
) -> list[float]:
    """Reference: the official ranking, i.e. the true partner's position in a stable argsort of
    the distances (numpy), after the metric's seeded shuffle. ties_are_hits: the ranking before
    the fix (only strictly closer candidates counted)."""
    order = torch.randperm(text.shape[0], generator=torch.Generator().manual_seed(seed)).numpy()
    q_all, c_all = (text, motion) if query == "text" else (motion, text)
    hits = np.zeros(top_k)
    count = 0
    for g in range(text.shape[0] // group):
        rows = order[g * group : (g + 1) * group]
        q, c = q_all[rows].double().numpy(), c_all[rows].double().numpy()
        dist = np.linalg.norm(q[:, None, :] - c[None, :, :], axis=-1)
        for i in range(group):
            rank = int(np.nonzero(np.argsort(dist[i], kind="stable") == i)[0][0])
            if ties_are_hits:
                rank = int((dist[i] < dist[i, i]).sum())
            hits += rank < np.arange(1, top_k + 1)
            count += 1
    return (hits / count).tolist()


@pytest.mark.parametrize("query", ["text", "motion"])
def test_r_precision_of_a_constant_generator_is_chance(query: str) -> None:
    gen = torch.Generator().manual_seed(0)
    text = torch.randn(320, 8, generator=gen)
    constant = torch.randn(1, 8, generator=gen).expand(320, 8)  # the same motion for every caption
    metric = RPrecision(query=query)
    metric.update(text, constant)
    top1, _, top3 = metric.compute().tolist()
    assert top1 <= 0.06 and top3 <= 0.15, (top1, top3)
    assert metric.compute().tolist() == pytest.approx(_stable_argsort_r_precision(text, constant, 0, query))


@pytest.mark.parametrize("query", ["text", "motion"])
def test_r_precision_with_duplicated_pairs_matches_a_stable_argsort(query: str) -> None:
    gen = torch.Generator().manual_seed(1)
    text = torch.randn(96, 6, generator=gen)
    motion = text + 0.9 * torch.randn(96, 6, generator=gen)
    # Every pair appears three times (a split with repeated captions and motions).
    text, motion = text[:32].repeat(3, 1), motion[:32].repeat(3, 1)
    metric = RPrecision(seed=4, query=query)
    metric.update(text, motion)
    got = metric.compute().tolist()
    assert got == pytest.approx(_stable_argsort_r_precision(text, motion, 4, query))
    # Counting ties as hits (the ranking before) scores higher on the same groups.
    assert got[0] < _stable_argsort_r_precision(text, motion, 4, query, ties_are_hits=True)[0]


def test_mm_dist_hand_value() -> None:
    metric = MultimodalDistance()
    metric.update(torch.tensor([[0.0, 0.0], [1.0, 1.0]]), torch.tensor([[3.0, 4.0], [1.0, 2.0]]))
    assert metric.compute().item() == pytest.approx(3.0)  # (5 + 1) / 2


def test_fid_zero_for_same_set_grows_with_shift_and_hand_1d() -> None:
    gen = torch.Generator().manual_seed(0)
    real = torch.randn(500, 6, generator=gen)
    values = []
    for shift in (0.0, 0.5, 1.0):
        fid = FrechetDistance()
        fid.update(real=real, generated=real + shift)
        values.append(fid.compute().item())
    assert abs(values[0]) < 1e-6
    # Same covariance: FID is exactly the squared mean shift, 6 * shift^2.
    assert values[1] == pytest.approx(6 * 0.25, rel=1e-4) and values[2] == pytest.approx(6.0, rel=1e-4)
    # 1-D: (mu_a - mu_b)^2 + (sigma_a - sigma_b)^2 with sample standard deviations.
    a, b = torch.tensor([[0.0], [2.0]]), torch.tensor([[1.0], [5.0], [9.0]])
    fid = FrechetDistance()
    fid.update(real=a)
    fid.update(generated=b)
    expected = (1.0 - 5.0) ** 2 + (math.sqrt(2.0) - 4.0) ** 2
    assert fid.compute().item() == pytest.approx(expected, rel=1e-5)


def test_diversity_and_multimodality() -> None:
    gen = torch.Generator().manual_seed(0)
    same = Diversity(num_pairs=300)
    same.update(torch.ones(400, 4))
    assert same.compute().item() == 0.0
    # Vertices of a simplex: distinct pairs are sqrt(2) apart, so the value is sqrt(2) times the
    # share of drawn pairs that are distinct (almost all).
    simplex = Diversity(num_pairs=300, seed=1)
    simplex.update(torch.eye(400))
    distinct_pairs = simplex.compute().item() / math.sqrt(2) * 300
    assert distinct_pairs == pytest.approx(round(distinct_pairs), abs=1e-3) and 294 <= round(distinct_pairs) <= 300
    spread = torch.randn(400, 4, generator=gen)
    values = []
    for seed in (0, 0, 1):
        d = Diversity(num_pairs=300, seed=seed)
        d.update(spread)
        values.append(d.compute().item())
    assert values[0] == values[1] != values[2]
    short = Diversity(num_pairs=300)
    short.update(spread[:100])
    with pytest.raises(MetricInputError, match="only 100"):
        short.compute()

    # 3 captions x 30 generations; each caption's generations lie on a simplex scaled by s_c.
    scales = torch.tensor([1.0, 2.0, 3.0])
    mm = MultiModality(num_pairs=10)
    mm.update(scales[:, None, None] * torch.eye(30).expand(3, 30, 30))
    distinct_pairs = mm.compute().item() / (2.0 * math.sqrt(2)) * 10  # mean scale is 2
    assert distinct_pairs == pytest.approx(round(distinct_pairs), abs=1e-4) and 8 <= round(distinct_pairs) <= 10
    collapsed = MultiModality(num_pairs=10)
    collapsed.update(torch.randn(3, 1, 4, generator=gen).expand(3, 30, 4))
    assert collapsed.compute().item() == 0.0


def test_ade_fde_hand_values() -> None:
    target = torch.zeros(2, 5, 3, 3)
    pred = target.clone()
    pred[..., 0] = torch.arange(5.0).view(1, 5, 1)  # error t at frame t, on every joint
    # Per joint (the mean joint distance): t at frame t.
    ade, fde = AverageDisplacementError(per_joint=True, scale=10.0), FinalDisplacementError(per_joint=True)
    ade.update(pred, target, lengths=torch.tensor([5, 3]))
    fde.update(pred, target, lengths=torch.tensor([5, 3]))
    assert ade.compute().item() == pytest.approx(10.0 * (2.0 + 1.0) / 2)  # means 0..4 -> 2, 0..2 -> 1
    assert fde.compute().item() == pytest.approx((4.0 + 2.0) / 2)
    # Flattened pose (the default, the paper's): three joints each off by t -> t * sqrt(3).
    flat_ade, flat_fde = AverageDisplacementError(), FinalDisplacementError()
    flat_ade.update(pred, target, lengths=torch.tensor([5, 3]))
    flat_fde.update(pred, target, lengths=torch.tensor([5, 3]))
    assert flat_ade.compute().item() == pytest.approx(math.sqrt(3) * 1.5)
    assert flat_fde.compute().item() == pytest.approx(math.sqrt(3) * 3.0)
    with pytest.raises(MetricInputError, match="lengths"):
        ade.update(pred, target, lengths=torch.tensor([6, 3]))


def _old_per_joint_ade_fde(pred: torch.Tensor, target: torch.Tensor, lengths: torch.Tensor) -> tuple[float, float]:
    """The formula ADE / FDE had before the flattened-pose default (kept as per_joint=True)."""
    err = torch.linalg.vector_norm(pred.double() - target.double(), dim=-1).mean(-1)
    mask = torch.arange(err.shape[1]) < lengths.unsqueeze(1)
    ade = ((err * mask).sum(1) / lengths).mean()
    fde = err.gather(1, (lengths - 1).unsqueeze(1)).mean()
    return float(ade), float(fde)


def test_ade_fde_are_the_flattened_pose_formula_and_per_joint_keeps_the_old_values() -> None:
    gen = torch.Generator().manual_seed(0)
    pred, target = torch.randn(5, 30, 22, 3, generator=gen), torch.randn(5, 30, 22, 3, generator=gen)
    lengths = torch.tensor([30, 17, 1, 25, 9])
    expected_ade, expected_fde = [], []
    for p, t, n in zip(pred.numpy().astype("float64"), target.numpy().astype("float64"), lengths.tolist()):
        per_frame = np.linalg.norm((p - t).reshape(30, 66), axis=1)[:n]  # whole pose, 22 x 3 values
        expected_ade.append(per_frame.mean())
        expected_fde.append(per_frame[-1])
    ade, fde = AverageDisplacementError(), FinalDisplacementError()
    for half in (slice(0, 2), slice(2, 5)):
        ade.update(pred[half], target[half], lengths[half])
        fde.update(pred[half], target[half], lengths[half])
    assert ade.compute().item() == pytest.approx(float(np.mean(expected_ade)), abs=1e-6)
    assert fde.compute().item() == pytest.approx(float(np.mean(expected_fde)), abs=1e-6)

    old_ade, old_fde = _old_per_joint_ade_fde(pred, target, lengths)
    joint_ade, joint_fde = AverageDisplacementError(per_joint=True), FinalDisplacementError(per_joint=True)
    joint_ade.update(pred, target, lengths)
    joint_fde.update(pred, target, lengths)
    assert joint_ade.compute().item() == pytest.approx(old_ade, abs=1e-6)
    assert joint_fde.compute().item() == pytest.approx(old_fde, abs=1e-6)
    # Random joints: the flattened norm is about sqrt(22) times the joint mean.
    assert 4.0 < ade.compute().item() / joint_ade.compute().item() < 5.2


def _random_rotation(gen: torch.Generator) -> torch.Tensor:
    q, r = torch.linalg.qr(torch.randn(3, 3, generator=gen, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r))
    return q if torch.linalg.det(q) > 0 else -q


def test_mpjpe_pa_mpjpe_accl() -> None:
    gen = torch.Generator().manual_seed(0)
    target = torch.randn(2, 4, 5, 3, generator=gen, dtype=torch.float64)
    pred = target.clone()
    pred[..., 2, :] += torch.tensor([3.0, 4.0, 0.0], dtype=torch.float64)  # joint 2 off by 5
    mpjpe = MPJPE(scale=1000.0)
    mpjpe.update(pred + 7.0, target)  # a global offset is removed by root alignment
    assert mpjpe.compute().item() == pytest.approx(1000.0 * 5.0 / 5)

    similar = 1.7 * target @ _random_rotation(gen).T + torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    pa = PAMPJPE()
    pa.update(similar, target)
    assert pa.compute().item() < 1e-6
    plain = MPJPE(align_root=False)
    plain.update(similar, target)
    assert plain.compute().item() > 0.5
    mirrored = target * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)  # a reflection is not allowed
    pa_mirror = PAMPJPE()
    pa_mirror.update(mirrored, target)
    assert pa_mirror.compute().item() > 1e-2

    still = torch.zeros(1, 6, 2, 3)
    moving = still.clone()
    moving[..., 0] = (torch.arange(6.0) ** 2).view(1, 6, 1)  # second difference 2 everywhere
    accl = AccelerationError()
    accl.update(moving, still, lengths=torch.tensor([5]))
    assert accl.compute().item() == pytest.approx(2.0)


def _every_metric() -> list[tuple[str, object, int, object]]:
    """(name, metric factory, number of rows, rows -> (update args, update kwargs without index))."""
    from mgpt.eval.metrics import CodeUsage

    gen = torch.Generator().manual_seed(2)
    text, motion = torch.randn(40, 4, generator=gen), torch.randn(40, 4, generator=gen)
    mm = torch.randn(6, 5, 4, generator=gen)
    pred, target = torch.randn(3, 6, 4, 3, generator=gen), torch.randn(3, 6, 4, 3, generator=gen)
    lengths, codes = torch.tensor([6, 4, 5]), torch.tensor([0, 3, 3, 7, 1])

    def pairs(r):
        return (text[r], motion[r]), {}

    def joints(r):
        return (pred[r], target[r], lengths[r]), {}

    def captions(r):
        return ([_CAPTIONS[i] for i in r.tolist()], [_REFS[i] for i in r.tolist()]), {}

    return [
        ("r_precision", lambda: RPrecision(group_size=8), 40, pairs),
        ("mm_dist", MultimodalDistance, 40, pairs),
        ("fid", FrechetDistance, 40, lambda r: ((), {"real": text[r], "generated": motion[r]})),
        ("diversity", lambda: Diversity(num_pairs=10), 40, lambda r: ((motion[r],), {})),
        ("multimodality", lambda: MultiModality(num_pairs=3), 6, lambda r: ((mm[r],), {})),
        ("ade", AverageDisplacementError, 3, joints),
        ("fde", FinalDisplacementError, 3, joints),
        ("ade_per_joint", lambda: AverageDisplacementError(per_joint=True), 3, joints),
        ("fde_per_joint", lambda: FinalDisplacementError(per_joint=True), 3, joints),
        ("mpjpe", MPJPE, 3, joints),
        ("pa_mpjpe", PAMPJPE, 3, joints),
        ("accl", AccelerationError, 3, joints),
        ("bleu4", lambda: bleu_score(4), 3, captions),
        ("rouge_l", rouge_l, 3, captions),
        ("cider", CIDErD, 3, captions),
        ("code_usage", lambda: CodeUsage(8), 5, lambda r: ((codes[r],), {})),
    ]


_INDEXED = ("r_precision", "diversity", "multimodality")


def _flat(value) -> list[float]:
    if isinstance(value, dict):
        return [float(v) for k in sorted(value) for v in value[k].reshape(-1)]
    if isinstance(value, tuple):
        return [float(v) for t in value for v in t.reshape(-1)]
    return [float(v) for v in value.reshape(-1)]


@pytest.mark.parametrize("with_index", [False, True])
def test_every_metric_accepts_an_empty_update(with_index: bool) -> None:
    for name, make, count, batch in _every_metric():

        def update(metric, rows: torch.Tensor, batch=batch, name=name) -> None:
            args, kwargs = batch(rows)
            if with_index and name in _INDEXED:
                kwargs["index"] = rows
            metric.update(*args, **kwargs)

        reference, with_empty = make(), make()
        update(reference, torch.arange(count))
        update(with_empty, torch.arange(0))
        update(with_empty, torch.arange(count))
        update(with_empty, torch.arange(0))
        assert _flat(with_empty.compute()) == pytest.approx(_flat(reference.compute())), name
        if name not in ("bleu4", "code_usage"):  # these two report 0 for no data
            nothing = make()
            update(nothing, torch.arange(0))
            with pytest.raises(MetricInputError):
                nothing.compute()


# ---- DDP: list states must be gathered (the reference implementation's bug) ----


def _data() -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(0)
    # Odd counts: the ranks hold different numbers of samples (uneven all-gather).
    text = torch.randn(97, 6, generator=gen)
    return {
        "text": text,
        "motion": text + 0.8 * torch.randn(97, 6, generator=gen),
        "generated": torch.randn(97, 6, generator=gen) + 0.3,
        "mm": torch.randn(9, 12, 6, generator=gen),
        "joints_pred": torch.randn(11, 6, 4, 3, generator=gen),
        "joints_gt": torch.randn(11, 6, 4, 3, generator=gen),
    }


_CAPTIONS = [f"a person walks {w} slowly" for w in ("forward", "left", "in circles", "back", "up the stairs")]
_REFS = [
    ["a person walks forward", "someone walks"],
    ["a man walks left"],
    ["a person walks in a circle"],
    ["walking back slowly"],
    ["a person climbs stairs", "someone walks up stairs"],
]


def _rows(rank: int, world: int, count: int, share: str) -> torch.Tensor:
    """The global rows of one rank: interleaved (rank, rank + world, ...) or, with share="first",
    all on rank 0 and none on the others."""
    if share == "interleaved":
        return torch.arange(rank, count, world)
    return torch.arange(count) if rank == 0 else torch.arange(0)


def _metric_values(rank: int, world: int, share: str = "interleaved") -> dict[str, list[float]]:
    """Every rank takes its share of the samples with global indices; a rank without rows still
    updates, with empty tensors (as a DDP step that got no rows does)."""
    data = _data()
    metrics = {
        "r_precision": RPrecision(seed=3),
        "mm_dist": MultimodalDistance(),
        "fid": FrechetDistance(),
        "diversity": Diversity(num_pairs=90, seed=5),
        "multimodality": MultiModality(num_pairs=10),
        "ade": AverageDisplacementError(),
        "pa_mpjpe": PAMPJPE(),
        "cider": CIDErD(),
        "bleu4": bleu_score(4),
        "rouge_l": rouge_l(),
    }
    rows = _rows(rank, world, 97, share)
    for chunk in rows.split(16) or (rows,):
        metrics["r_precision"].update(data["text"][chunk], data["motion"][chunk], index=chunk)
        metrics["mm_dist"].update(data["text"][chunk], data["motion"][chunk])
        metrics["fid"].update(real=data["motion"][chunk], generated=data["generated"][chunk])
        metrics["diversity"].update(data["generated"][chunk], index=chunk)
    mm_rows = _rows(rank, world, 9, share)
    metrics["multimodality"].update(data["mm"][mm_rows], index=mm_rows)
    joint_rows = _rows(rank, world, 11, share)
    metrics["ade"].update(data["joints_pred"][joint_rows], data["joints_gt"][joint_rows])
    metrics["pa_mpjpe"].update(data["joints_pred"][joint_rows], data["joints_gt"][joint_rows])
    caption_rows = _rows(rank, world, 5, share).tolist()
    for name in ("cider", "bleu4", "rouge_l"):
        metrics[name].update([_CAPTIONS[i] for i in caption_rows], [_REFS[i] for i in caption_rows])
    values = {name: m.compute() for name, m in metrics.items()}
    values["rouge_l"] = values["rouge_l"]["rougeL_fmeasure"]
    return {name: v.reshape(-1).tolist() for name, v in values.items()}


def _ddp_worker(rank: int, world: int, port: int, share: str, queue) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    try:
        queue.put((rank, _metric_values(rank, world, share)))
    finally:
        dist.destroy_process_group()


@pytest.mark.parametrize("share", ["interleaved", "first"])
def test_two_rank_ddp_matches_one_process(share: str) -> None:
    """share="first": rank 1 has no rows at all (only empty updates) and the gathered values are still
    those of one process."""
    single = _metric_values(0, 1)
    # fork: the ranks inherit the imported modules (a spawned rank re-imports torchmetrics, ~10 s
    # on a busy 2-core machine); gloo works the same either way.
    ctx = mp.get_context("fork")
    queue = ctx.SimpleQueue()
    mp.start_processes(_ddp_worker, args=(2, free_port(), share, queue), nprocs=2, join=True, start_method="fork")
    results = dict(queue.get() for _ in range(2))
    for rank in (0, 1):
        for name, value in single.items():
            assert results[rank][name] == pytest.approx(value, rel=1e-5, abs=1e-6), (rank, name)
