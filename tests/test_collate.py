"""The vectorised collate gives, bit for bit, what normalising each example and padding it gives."""

import numpy as np
import torch

from mgpt.data.motion_batch import collate_examples, float32_stats
from mgpt.motion.normalizer import Normalizer


def _examples(lengths, rng):
    return [
        {
            "id": str(i),
            "features": rng.normal(3, 2, (n, 7)).astype(np.float32),
            "caption": f"c{i}",
            "tokens": [],
            "repeat": i == 1,
        }
        for i, n in enumerate(lengths)
    ]


def test_collate_equals_per_example_normalising_and_padding():
    rng = np.random.default_rng(0)
    normalizer = Normalizer(rng.normal(size=7), np.abs(rng.normal(size=7)) + 1e-9)
    for lengths, pad_to in (([5, 9, 1, 9], None), ([4, 4, 4], None), ([4, 4], 6)):
        examples = _examples(lengths, rng)
        batch = collate_examples(examples, pad_to=pad_to, stats=float32_stats(normalizer))
        width = max(max(lengths), pad_to or 0)
        assert batch["features"].shape == (len(lengths), width, 7) and batch["features"].dtype == torch.float32
        for i, e in enumerate(examples):
            n = lengths[i]
            expected = normalizer.normalize(e["features"])
            assert np.array_equal(batch["features"][i, :n].numpy(), expected)
            assert not batch["features"][i, n:].any()
        assert batch["mask"].sum(dim=1).tolist() == lengths and batch["lengths"].tolist() == lengths
        assert batch["repeat"].tolist() == [i == 1 for i in range(len(lengths))]
        raw = collate_examples(examples)  # no statistics: the features as they are
        assert all(
            np.array_equal(raw["features"][i, : lengths[i]].numpy(), e["features"]) for i, e in enumerate(examples)
        )
