"""SMPL-H joint locations from AMASS pose parameters, without the mesh.

Why not the `smplx` package (PyPI, by the SMPL authors): its 0.1.28 release loads `.npz` model
files with `allow_pickle=True` and `.pkl` files with an unrestricted `pickle.load` (both can run
code, which this project forbids), looks for `SMPLH_MALE.npz` names instead of the
`smplh/male/model.npz` folders AMASS ships, needs the faces, hand PCA components and fixed
vertex ids of the real mesh (so it cannot load a tiny test model), and skins all 6,890 vertices
when only joints are wanted. Joints need far less: the rest joints are
`J = J_regressor @ (v_template + shapedirs @ betas)` (pose blend shapes move vertices, not the
regressed rest joints) and the posed joints are forward kinematics of `J` with the axis-angle
rotations along `kintree_table`; that is what `SMPLHModel.joints` computes, batched over frames.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Parents of the 52 SMPL-H joints: 22 body joints (the SMPL order of docs/motion-format.md), then 15 left-hand
# joints under the left wrist (20) and 15 right-hand joints under the right wrist (21), five
# fingers of three joints each (index, middle, pinky, ring, thumb).
_BODY_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]


def _hand_parents(wrist: int, first: int) -> list[int]:
    parents = []
    for finger in range(5):
        base = first + 3 * finger
        parents += [wrist, base, base + 1]
    return parents


SMPLH_PARENTS: tuple[int, ...] = tuple(_BODY_PARENTS + _hand_parents(20, 22) + _hand_parents(21, 37))
NUM_SMPLH_JOINTS = 52
NUM_BETAS_USED = 10  # HumanML3D ran the body model with the first 10 shape coefficients
GENDERS = ("male", "female", "neutral")
MODEL_FILE_NAMES = ("model.npz", "model.pkl")  # preferred first


class AmassError(Exception):
    """Base class of the errors the AMASS pipeline reports to the user as a plain message."""


class BodyModelMissing(AmassError):
    """The SMPL-H model file of a gender is not where the pipeline looks for it."""


class BodyModelInvalid(AmassError):
    """A body model file exists but lacks the arrays joints need, or uses a forbidden format."""


def rodrigues(axis_angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from axis-angle vectors (..., 3); exact near zero angle."""
    aa = np.asarray(axis_angle, dtype=np.float64)
    theta = np.linalg.norm(aa, axis=-1, keepdims=True)
    # Below 1e-8 rad the rotation is the identity to float64 precision; avoid dividing by 0.
    safe = np.where(theta < 1e-8, 1.0, theta)
    axis = aa / safe
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    skew = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(aa.shape[:-1] + (3, 3))
    sin = np.sin(theta)[..., None]
    one_minus_cos = (1.0 - np.cos(theta))[..., None]
    small = (theta < 1e-8)[..., None]
    sin = np.where(small, 0.0, sin)
    one_minus_cos = np.where(small, 0.0, one_minus_cos)
    eye = np.broadcast_to(np.eye(3), skew.shape)
    return eye + sin * skew + one_minus_cos * (skew @ skew)


@dataclass
class SMPLHModel:
    """What joint locations need from a SMPL-H model, pre-contracted with the joint regressor.

    joint_template: (J, 3) rest joints of the mean shape (J_regressor @ v_template).
    joint_shapedirs: (J, 3, B) how the rest joints move per shape coefficient.
    parents: J parent indices, -1 for the root; parents precede children.
    """

    joint_template: np.ndarray
    joint_shapedirs: np.ndarray
    parents: tuple[int, ...]
    source: str = ""

    @property
    def num_joints(self) -> int:
        return int(self.joint_template.shape[0])

    def rest_joints(self, betas: np.ndarray | None = None) -> np.ndarray:
        """(J, 3) rest joints for shape `betas` (extra coefficients beyond the model's are ignored)."""
        rest = self.joint_template.astype(np.float64)
        if betas is None:
            return rest
        num = min(NUM_BETAS_USED, self.joint_shapedirs.shape[-1], len(betas))
        return rest + self.joint_shapedirs[..., :num] @ np.asarray(betas, dtype=np.float64)[:num]

    def joints(self, poses: np.ndarray, trans: np.ndarray, betas: np.ndarray | None = None) -> np.ndarray:
        """Posed joints (T, J, 3) in the model's frame (Z-up for AMASS) for every frame at once.

        poses: (T, 3*K) axis-angles, root first, in joint order; K may exceed J (extra ignored)
        or fall short (missing joints keep their rest orientation). trans: (T, 3) root offset.
        """
        poses = np.asarray(poses, dtype=np.float64)
        frames = poses.shape[0]
        count = self.num_joints
        axis_angles = np.zeros((frames, count, 3))
        given = min(count, poses.shape[1] // 3)
        axis_angles[:, :given] = poses[:, : 3 * given].reshape(frames, given, 3)
        local_rot = rodrigues(axis_angles)
        rest = self.rest_joints(betas)
        global_rot = np.empty_like(local_rot)
        posed = np.empty((frames, count, 3))
        for joint, parent in enumerate(self.parents):
            if parent < 0:
                global_rot[:, joint] = local_rot[:, joint]
                posed[:, joint] = rest[joint]
                continue
            bone = rest[joint] - rest[parent]
            global_rot[:, joint] = global_rot[:, parent] @ local_rot[:, joint]
            posed[:, joint] = posed[:, parent] + global_rot[:, parent] @ bone
        return posed + np.asarray(trans, dtype=np.float64)[:, None, :]


def _parents_from_kintree(kintree: np.ndarray) -> tuple[int, ...]:
    parents = np.asarray(kintree)[0].astype(np.int64)
    parents[0] = -1  # stored as uint32 max (4294967295) in the real files
    if any(p >= i for i, p in enumerate(parents) if i > 0):
        raise BodyModelInvalid("kintree_table lists a parent after its child")
    return tuple(int(p) for p in parents)


def model_from_arrays(arrays: dict, source: str = "") -> SMPLHModel:
    """Build an SMPLHModel from the arrays of a model file (v_template, shapedirs, J_regressor, kintree_table)."""
    missing = [k for k in ("v_template", "shapedirs", "J_regressor", "kintree_table") if k not in arrays]
    if missing:
        raise BodyModelInvalid(f"body model {source} lacks {', '.join(missing)}")
    regressor = arrays["J_regressor"]
    if hasattr(regressor, "toarray"):  # scipy sparse in MANO's pickles
        regressor = regressor.toarray()
    regressor = np.asarray(regressor, dtype=np.float64)
    template = np.asarray(arrays["v_template"], dtype=np.float64)
    shapedirs = np.asarray(arrays["shapedirs"], dtype=np.float64)
    if template.ndim != 2 or template.shape[1] != 3 or shapedirs.shape[:2] != template.shape:
        raise BodyModelInvalid(
            f"body model {source}: v_template {template.shape} / shapedirs {shapedirs.shape} mismatch"
        )
    if regressor.shape[1] != template.shape[0]:
        raise BodyModelInvalid(
            f"body model {source}: J_regressor {regressor.shape} does not match {template.shape[0]} vertices"
        )
    parents = _parents_from_kintree(arrays["kintree_table"])
    if len(parents) != regressor.shape[0]:
        raise BodyModelInvalid(
            f"body model {source}: kintree_table has {len(parents)} joints, J_regressor {regressor.shape[0]}"
        )
    return SMPLHModel(
        joint_template=regressor @ template,
        joint_shapedirs=np.einsum("jv,vcb->jcb", regressor, shapedirs),
        parents=parents,
        source=source,
    )


class _PickledObject:
    """Stand-in for the few classes MANO's SMPL-H pickles hold (chumpy arrays, scipy sparse)."""

    def __init__(self, *args, **kwargs) -> None:
        self.state: dict = {}

    def __setstate__(self, state) -> None:
        self.state = state if isinstance(state, dict) else {"value": state}

    def to_array(self) -> np.ndarray:
        state = self.state
        if {"data", "indices", "indptr"} <= state.keys():
            from scipy.sparse import csc_matrix, csr_matrix  # scipy only for sparse body-model entries

            shape = state.get("_shape", state.get("shape"))
            kind = csr_matrix if state.get("format") == "csr" else csc_matrix
            return kind((state["data"], state["indices"], state["indptr"]), shape=shape).toarray()
        if "x" in state:  # chumpy.Ch keeps its value in `x`
            return np.asarray(state["x"])
        raise BodyModelInvalid("unsupported object in the SMPL-H pickle; convert the model to .npz")


# Names a SMPL-H pickle may reference. Nothing here can run code on load: numpy's array
# rebuilders, the str->bytes codec Python 3 pickles use for raw array data, and the inert
# stand-in above.
_ALLOWED_GLOBALS = {
    ("_codecs", "encode"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
}
_STANDIN_MODULES = ("chumpy", "scipy.sparse")


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED_GLOBALS:
            return super().find_class(module, name)
        if module.startswith(_STANDIN_MODULES):
            return _PickledObject
        if (module, name) in {("copy_reg", "_reconstructor"), ("copyreg", "_reconstructor")}:
            return _reconstruct_standin
        if (module, name) in {("__builtin__", "object"), ("builtins", "object")}:
            return object
        raise BodyModelInvalid(f"SMPL-H pickle references {module}.{name}, which is not allowed; use the .npz model")


def _reconstruct_standin(cls, base, state):
    if cls is not _PickledObject:
        raise BodyModelInvalid("SMPL-H pickle rebuilds an unexpected class; use the .npz model")
    return _PickledObject()


def _load_pickle(path: Path) -> dict:
    with open(path, "rb") as handle:
        data = _RestrictedUnpickler(handle, encoding="latin1").load()
    if not isinstance(data, dict):
        raise BodyModelInvalid(f"{path} does not hold a dict of arrays")
    return {k: (v.to_array() if isinstance(v, _PickledObject) else v) for k, v in data.items()}


def load_body_model(path: str | Path) -> SMPLHModel:
    """Load one SMPL-H model file: `.npz` (allow_pickle=False) or `.pkl` (restricted unpickler)."""
    path = Path(path)
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as npz:
                keys = ("v_template", "shapedirs", "J_regressor", "kintree_table")
                arrays = {k: npz[k] for k in keys if k in npz.files}
        elif path.suffix == ".pkl":
            arrays = _load_pickle(path)
        else:
            raise BodyModelInvalid(f"{path}: body model must be .npz or .pkl")
    except ValueError as err:  # object arrays in the npz need pickle
        raise BodyModelInvalid(
            f"{path} cannot be read without pickle ({err}); re-save its arrays as plain .npz"
        ) from err
    except (OSError, pickle.UnpicklingError, EOFError) as err:
        raise BodyModelInvalid(f"{path} is not a readable body model file: {err}") from err
    return model_from_arrays(arrays, source=str(path))


def smplh_folder(body_models: str | Path) -> Path:
    """The folder holding male/female/neutral: `<body_models>/smplh`, or `<body_models>` itself."""
    root = Path(body_models)
    return root / "smplh" if (root / "smplh").is_dir() or not any((root / g).is_dir() for g in GENDERS) else root


def body_model_path(body_models: str | Path, gender: str) -> Path:
    """The model file of `gender`; raises BodyModelMissing naming the file to put in place."""
    folder = smplh_folder(body_models) / gender
    for name in MODEL_FILE_NAMES:
        if (folder / name).is_file():
            return folder / name
    raise BodyModelMissing(
        f"SMPL-H body model for gender '{gender}' not found. Put the AMASS SMPL-H model file at "
        f"{(folder / MODEL_FILE_NAMES[0]).resolve()} (the 'Extended SMPL+H model' from the MANO "
        f"website, unpacked as smplh/{{male,female,neutral}}/model.npz, as AMASS distributes it)."
    )


def normalise_gender(raw) -> str:
    """'male' / 'female' / 'neutral' from the AMASS `gender` field (str, bytes or 0-d array)."""
    value = np.asarray(raw).item() if not isinstance(raw, (str, bytes)) else raw
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    value = str(value).strip().strip("'\"").lower()
    if value.startswith("b'") or value.startswith('b"'):  # str() of bytes saved by some exporters
        value = value[2:].strip("'\"")
    return value if value in GENDERS else "neutral"


class BodyModelBank:
    """Loads each gender's model once, on first use (each worker process holds its own bank)."""

    def __init__(self, body_models: str | Path) -> None:
        self.root = Path(body_models)
        self._models: dict[str, SMPLHModel] = {}

    def get(self, gender: str) -> SMPLHModel:
        if gender not in self._models:
            self._models[gender] = load_body_model(body_model_path(self.root, gender))
        return self._models[gender]
