"""Per-dimension feature normalisation (z-score) with the dataset's Mean.npy / Std.npy.

`Normalizer.fit` streams over clips with Chan's parallel update of (count, mean, M2), so it is
numerically stable and never holds the whole data set. Like HumanML3D's statistics script, it
can pool the standard deviation inside groups of dims (`feature_groups`) so that, say, all ric
coordinates share one scale.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mgpt.motion.errors import MotionShapeError, MotionValueError
from mgpt.motion.skeleton import Skeleton, get_skeleton

# The statistics files of a folder (HumanML3D's names; lower-case names also accepted).
STATS_FILE_NAMES = ("Mean.npy", "Std.npy", "mean.npy", "std.npy")


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


def feature_groups(skeleton: str | Skeleton = "humanml3d") -> list[slice]:
    """The dim groups whose std HumanML3D pools (one value per group), in layout order.

    Checked on the released Std.npy: 4:67, 67:193, 193:259, 259:263 each hold a single value and
    dims 1:3 share one.
    """
    return list(get_skeleton(skeleton).feature_slices().values())


@dataclass(frozen=True, eq=False)
class Normalizer:
    """z = (x - mean) / max(std, eps) over the last axis; numpy or torch in, same kind out."""

    mean: np.ndarray
    std: np.ndarray
    eps: float = 1e-8

    def __post_init__(self) -> None:
        mean = np.asarray(self.mean, dtype=np.float64)
        std = np.asarray(self.std, dtype=np.float64)
        if mean.ndim != 1 or mean.shape != std.shape:
            raise MotionShapeError(f"mean and std must be 1-D of equal size, got {mean.shape} and {std.shape}")
        if not (np.isfinite(mean).all() and np.isfinite(std).all()):
            raise MotionValueError("mean/std contain NaN or Inf")
        if (std < 0).any():
            raise MotionValueError("std has negative entries")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "std", std)

    @property
    def dim(self) -> int:
        return int(self.mean.shape[0])

    def _check(self, x: Any) -> None:
        if x.shape[-1] != self.dim:
            raise MotionShapeError(f"normalizer has {self.dim} dims but the input has shape {tuple(x.shape)}")

    def _params(self, like: Any) -> tuple[Any, Any]:
        scale = np.maximum(self.std, self.eps)
        if _is_torch(like):
            import torch  # only for tensor input: mgpt.motion imports without torch

            dtype = like.dtype if like.is_floating_point() else torch.float32
            return (
                torch.as_tensor(self.mean, dtype=dtype, device=like.device),
                torch.as_tensor(scale, dtype=dtype, device=like.device),
            )
        dtype = like.dtype if np.issubdtype(like.dtype, np.floating) else np.float32
        return self.mean.astype(dtype), scale.astype(dtype)

    def normalize(self, x: Any) -> Any:
        x = x if _is_torch(x) else np.asarray(x)
        self._check(x)
        mean, scale = self._params(x)
        return (x - mean) / scale

    def denormalize(self, z: Any) -> Any:
        z = z if _is_torch(z) else np.asarray(z)
        self._check(z)
        mean, scale = self._params(z)
        return z * scale + mean

    @classmethod
    def from_folder(cls, path: str | Path, eps: float = 1e-8) -> Normalizer:
        """Read `Mean.npy` and `Std.npy` (HumanML3D layout; lower-case names also accepted)."""
        folder = Path(path)
        arrays = []
        for stem in ("Mean", "Std"):
            candidates = [folder / name for name in STATS_FILE_NAMES if name.lower() == f"{stem.lower()}.npy"]
            found = next((c for c in candidates if c.is_file()), None)
            if found is None:
                raise FileNotFoundError(f"no {stem}.npy (or {stem.lower()}.npy) in {folder}")
            arrays.append(np.load(found, allow_pickle=False))
        return cls(arrays[0], arrays[1], eps)

    @classmethod
    def from_file(cls, path: str | Path, eps: float = 1e-8) -> Normalizer:
        """Read a `.npz` (arrays "mean", "std") or `.json` ({"mean": [...], "std": [...]}) file,
        or a folder holding Mean.npy / Std.npy."""
        path = Path(path)
        if path.is_dir():
            return cls.from_folder(path, eps)
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as data:
                missing = {"mean", "std"} - set(data.files)
                if missing:
                    raise MotionValueError(f"{path} lacks arrays {sorted(missing)}")
                return cls(data["mean"], data["std"], float(data["eps"]) if "eps" in data.files else eps)
        if path.suffix == ".json":
            data = json.loads(path.read_text())
            if not isinstance(data, dict) or not {"mean", "std"} <= set(data):
                raise MotionValueError(f"{path} must be a JSON object with 'mean' and 'std' lists")
            return cls(
                np.array(data["mean"], dtype=np.float64),
                np.array(data["std"], dtype=np.float64),
                float(data.get("eps", eps)),
            )
        raise MotionValueError(f"unsupported statistics file {path} (use .npz, .json or a folder)")

    def save(self, path: str | Path) -> Path:
        """Write `.npz` or `.json` by suffix; any other path is a folder that gets Mean.npy/Std.npy
        (float32, as the dataset ships them)."""
        path = Path(path)
        if path.suffix == ".npz":
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, mean=self.mean, std=self.std, eps=np.float64(self.eps))
        elif path.suffix == ".json":
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({"mean": self.mean.tolist(), "std": self.std.tolist(), "eps": self.eps}))
        else:
            path.mkdir(parents=True, exist_ok=True)
            np.save(path / "Mean.npy", self.mean.astype(np.float32))
            np.save(path / "Std.npy", self.std.astype(np.float32))
        return path

    @classmethod
    def fit(cls, clips: Iterable[Any], groups: Sequence[slice] | None = None, eps: float = 1e-8) -> Normalizer:
        """Mean and (population) std over all frames of (T, D) clips, in one streaming pass.

        `groups`: slices whose std is replaced by the mean of the std inside the slice
        (`feature_groups(skeleton)` reproduces HumanML3D's statistics).
        """
        count = 0
        mean: np.ndarray | None = None
        m2: np.ndarray | None = None
        for i, clip in enumerate(clips):
            arr = clip.detach().cpu().numpy() if _is_torch(clip) else np.asarray(clip)
            if arr.ndim != 2:
                raise MotionShapeError(f"clip {i}: expected (T, D) features, got shape {arr.shape}")
            if mean is not None and arr.shape[1] != mean.shape[0]:
                raise MotionShapeError(f"clip {i} has {arr.shape[1]} dims, earlier clips {mean.shape[0]}")
            if arr.shape[0] == 0:
                continue
            arr = arr.astype(np.float64)
            if not np.isfinite(arr).all():
                raise MotionValueError(f"clip {i} contains NaN or Inf")
            n_b = arr.shape[0]
            mean_b = arr.mean(0)
            m2_b = ((arr - mean_b) ** 2).sum(0)
            if mean is None:
                count, mean, m2 = n_b, mean_b, m2_b
                continue
            total = count + n_b
            delta = mean_b - mean
            mean = mean + delta * (n_b / total)
            m2 = m2 + m2_b + delta**2 * (count * n_b / total)
            count = total
        if mean is None or m2 is None:
            raise MotionValueError("Normalizer.fit got no frames")
        std = np.sqrt(m2 / count)
        for group in groups or ():
            std[group] = std[group].mean()
        return cls(mean, std, eps)
