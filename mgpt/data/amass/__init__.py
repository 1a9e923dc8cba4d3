"""AMASS (SMPL-H) sequences -> HumanML3D-layout motion folders: joints, features, captions, checks.

`build(BuildConfig(...))` rebuilds HumanML3D from index.csv, or turns any AMASS folder into
motions (whole or windowed) when no index is given. See data_pipelines/build_humanml3d.py.
"""

from .body_model import (
    SMPLH_PARENTS,
    AmassError,
    BodyModelBank,
    BodyModelInvalid,
    BodyModelMissing,
    SMPLHModel,
    body_model_path,
    load_body_model,
    rodrigues,
)
from .checks import BuildReport, check_outputs
from .humanml3d_build import BuildConfig, BuildInputError, build
from .index import IndexEntry, IndexFileError, read_index
from .reader import AmassSequence, read_amass_file
from .subsets import CaptionFileError, read_captions

__all__ = [
    "SMPLH_PARENTS",
    "AmassError",
    "AmassSequence",
    "BodyModelBank",
    "BodyModelInvalid",
    "BodyModelMissing",
    "BuildConfig",
    "BuildInputError",
    "BuildReport",
    "CaptionFileError",
    "IndexEntry",
    "IndexFileError",
    "SMPLHModel",
    "body_model_path",
    "build",
    "check_outputs",
    "load_body_model",
    "read_amass_file",
    "read_captions",
    "read_index",
    "rodrigues",
]
