"""EMA quantizer: hand-checked EMA step, seeding, dead-code reset, masking and 2-rank DDP sync."""

from __future__ import annotations

import os

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from dist_testing import free_port

from mgpt.vq.config import vq_config_from_preset
from mgpt.vq.errors import VQConfigError, VQInputError
from mgpt.vq.model import MotionVQVAE
from mgpt.vq.quantizer import EMAVectorQuantizer, kmeans_plus_plus_seeds


def _quantizer_with_codebook(codebook: torch.Tensor, **kwargs) -> EMAVectorQuantizer:
    quantizer = EMAVectorQuantizer(codebook.shape[0], codebook.shape[1], **kwargs)
    quantizer.codebook.copy_(codebook)
    quantizer.ema_embed_sum.copy_(codebook)
    quantizer.ema_cluster_size.fill_(1.0)
    quantizer.initialised.fill_(True)
    return quantizer.train()


def test_ema_step_matches_hand_computation():
    quantizer = _quantizer_with_codebook(
        torch.tensor([[0.0, 0.0], [10.0, 10.0]]), decay=0.5, eps=1e-9, dead_code_threshold=0.0
    )
    latents = torch.tensor([[1.0, 1.0], [1.0, 1.0], [9.0, 9.0]])
    out = quantizer(latents)
    assert out.indices.tolist() == [0, 0, 1]
    # counts (2, 1), sums ((2, 2), (9, 9)); EMA with decay 0.5 from counts (1, 1):
    # sizes (1.5, 1.0), sums ((1, 1), (9.5, 9.5)), codes = sums / sizes.
    assert torch.allclose(quantizer.ema_cluster_size, torch.tensor([1.5, 1.0]))
    assert torch.allclose(quantizer.ema_embed_sum, torch.tensor([[1.0, 1.0], [9.5, 9.5]]))
    assert torch.allclose(quantizer.codebook, torch.tensor([[2 / 3, 2 / 3], [9.5, 9.5]]), atol=1e-6)
    # The output of the step used the codebook before the update.
    assert torch.equal(out.quantized, torch.tensor([[0.0, 0.0], [0.0, 0.0], [10.0, 10.0]]))
    # Commitment: mean squared distance of latents to their (old) codes.
    assert out.commit_loss.item() == pytest.approx((2 + 2 + 2) / 6)
    assert out.used_codes.item() == 2
    # Usage (2/3, 1/3): perplexity = exp(entropy).
    p = torch.tensor([2 / 3, 1 / 3])
    assert out.perplexity.item() == pytest.approx(torch.exp(-(p * p.log()).sum()).item(), rel=1e-5)


def test_invalid_rows_do_not_touch_the_statistics():
    codebook = torch.tensor([[0.0, 0.0], [10.0, 10.0]])
    latents = torch.tensor([[1.0, 1.0], [9.0, 9.0]])
    plain = _quantizer_with_codebook(codebook, decay=0.5, dead_code_threshold=0.0)
    plain(latents)
    padded = _quantizer_with_codebook(codebook, decay=0.5, dead_code_threshold=0.0)
    extra = torch.tensor([[50.0, 50.0], [-3.0, 2.0]])
    padded(torch.cat([latents, extra]), torch.tensor([True, True, False, False]))
    assert torch.equal(plain.codebook, padded.codebook)
    assert torch.equal(plain.ema_cluster_size, padded.ema_cluster_size)


def test_eval_mode_never_updates_or_seeds():
    quantizer = EMAVectorQuantizer(8, 4).eval()
    before = {k: v.clone() for k, v in quantizer.state_dict().items()}
    quantizer(torch.randn(20, 4))
    for key, value in quantizer.state_dict().items():
        assert torch.equal(value, before[key]), key
    assert not quantizer.is_initialised


@pytest.mark.parametrize("init", ["kmeans++", "random"])
def test_first_training_batch_seeds_the_codebook(init):
    torch.manual_seed(0)
    quantizer = EMAVectorQuantizer(6, 3, codebook_init=init, reset_policy="none").train()
    # As many distinct latents as codes: each is picked once and is then its own code's only
    # member, so the EMA step leaves it in place and the codebook is exactly the batch.
    latents = torch.randn(6, 3) * 5.0
    out = quantizer(latents)
    assert quantizer.is_initialised
    assert sorted(out.indices.tolist()) == list(range(6))
    assert torch.allclose(quantizer.codebook[out.indices], latents, atol=1e-5)


def test_kmeans_plus_plus_seeds_one_code_per_separated_cluster():
    torch.manual_seed(1)
    centres = torch.tensor([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0]])
    rows = torch.cat([c + 0.1 * torch.randn(40, 2) for c in centres])
    seeds = kmeans_plus_plus_seeds(rows, 3)
    cluster_of_seed = torch.cdist(seeds, centres).argmin(1)
    assert sorted(cluster_of_seed.tolist()) == [0, 1, 2]


def test_dead_codes_are_reset_to_current_latents_and_then_used():
    torch.manual_seed(2)
    centres = torch.tensor([[0.0, 0.0, 0.0, 0.0], [4.0, 4.0, 4.0, 4.0]])
    codebook = torch.cat([centres, torch.full((6, 4), 100.0)])

    def batch() -> torch.Tensor:
        return torch.cat([c + 0.5 * torch.randn(60, 4) for c in centres])

    kept = _quantizer_with_codebook(codebook, decay=0.9, reset_policy="none")
    reset = _quantizer_with_codebook(codebook, decay=0.9, dead_code_threshold=1.0)
    first = batch()
    assert kept(first).used_codes.item() == 2
    out = reset(first)
    assert out.used_codes.item() == 2 and out.reset_codes.item() == 6
    assert out.active_codes.item() == 2
    # Without a reset the dead codes stay where nothing can reach them.
    assert bool((torch.cdist(kept.codebook[2:], first).min(1).values > 50.0).all())
    # With it every dead code is now one of the batch's latents.
    distance_to_batch = torch.cdist(reset.codebook[2:], first).min(1).values
    assert bool((distance_to_batch < 1e-5).all())
    second = batch()
    assert kept(second).used_codes.item() == 2
    assert reset(second).used_codes.item() > 2


def test_straight_through_gradient_is_identity():
    quantizer = _quantizer_with_codebook(torch.tensor([[0.0, 0.0], [10.0, 10.0]])).eval()
    latents = torch.tensor([[1.0, 2.0], [8.0, 9.0]], requires_grad=True)
    out = quantizer(latents)
    (out.quantized * torch.tensor([[1.0, 2.0], [3.0, 4.0]])).sum().backward()
    assert torch.equal(latents.grad, torch.tensor([[1.0, 2.0], [3.0, 4.0]]))


def test_bad_arguments_raise_readable_errors():
    with pytest.raises(VQConfigError, match="codebook_init"):
        EMAVectorQuantizer(4, 2, codebook_init="spectral")
    with pytest.raises(VQInputError, match=r"\(N, 2\)"):
        EMAVectorQuantizer(4, 2)(torch.zeros(3, 5))


# --- 2-rank DDP on CPU (gloo) -------------------------------------------------------------


def _ddp_worker(rank: int, world_size: int, port: int, steps: int, out_dir: str) -> None:
    os.environ["MASTER_ADDR"] = "127.0.0.1"
    os.environ["MASTER_PORT"] = str(port)
    torch.set_num_threads(1)
    dist.init_process_group("gloo", rank=rank, world_size=world_size)
    try:
        torch.manual_seed(0)  # same initial weights on both ranks
        cfg = vq_config_from_preset("tiny", width=32, code_dim=16, codebook_size=32, depth=1)
        model = MotionVQVAE(cfg)
        torch.manual_seed(100 + rank)  # different data and reset draws on each rank
        resets = 0
        for _ in range(steps):
            features = torch.randn(4, 16, cfg.feature_dim) * (1.0 + rank)
            _, out = model(features)
            model.zero_grad()
            out["loss"].backward()
            # DDP's gradient averaging and a plain SGD step, by hand: the DDP wrapper and
            # torch.optim each import torch._dynamo, seconds per process. Buffers are never
            # synced here, so equal codebooks can only come from the quantizer's collectives.
            with torch.no_grad():
                for param in model.parameters():
                    dist.all_reduce(param.grad)
                    param -= 0.01 * param.grad / world_size
            resets += int(out["reset_codes"])
        state = {k: v for k, v in model.quantizer.state_dict().items()}
        state["resets"] = torch.tensor(resets)
        torch.save(state, os.path.join(out_dir, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


@pytest.mark.timeout(120)
def test_ddp_two_ranks_keep_bitwise_identical_codebooks(tmp_path):
    # fork: the ranks inherit the imported torch; spawned ranks spend most of the test's time
    # importing it again (over 10 s each on a loaded 2-core machine).
    mp.start_processes(
        _ddp_worker,
        args=(2, free_port(), 4, str(tmp_path)),
        nprocs=2,
        join=True,
        start_method="fork",
    )
    rank0, rank1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in range(2))
    assert bool(rank0["initialised"]) and bool(rank1["initialised"])
    assert rank0["resets"].item() > 0  # the broadcast of reset candidates was exercised
    for key in ("codebook", "ema_cluster_size", "ema_embed_sum"):
        assert torch.equal(rank0[key], rank1[key]), key
