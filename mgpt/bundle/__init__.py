"""The portable inference bundle: `MotionGPT.from_pretrained(folder)` loads the motion tokenizer,
the T5 language model, the vocabulary and the feature statistics without the training stack
(no Lightning, no Hydra), and serves every task through `mgpt.lm.generate`.

Names are resolved lazily (PEP 562) so that `mgpt.bundle.motion_io` can be used by the command
line without importing torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "MotionGPT": "mgpt.bundle.pipeline",
    "MotionOutput": "mgpt.bundle.pipeline",
    "BundleSpec": "mgpt.bundle.spec",
    "BUNDLE_FORMAT_VERSION": "mgpt.bundle.spec",
    "BundleError": "mgpt.bundle.errors",
    "MotionInputError": "mgpt.bundle.errors",
    "RequestError": "mgpt.bundle.errors",
    "export_checkpoints": "mgpt.bundle.consolidate",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'mgpt.bundle' has no attribute {name!r}")

    return getattr(importlib.import_module(_EXPORTS[name]), name)
