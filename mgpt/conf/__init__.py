"""The shipped Hydra config. A preset's values are written once, in its YAML file here; code that
builds a config from a preset name reads that file, so Python and Hydra cannot disagree."""

from pathlib import Path
from typing import Any

import yaml

CONF_DIR = Path(__file__).resolve().parent


def preset_names(group: str) -> list[str]:
    """The options of a config group, e.g. preset_names("model/vq") == ["base", "tiny"]."""
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def preset_values(group: str, name: str) -> dict[str, Any] | None:
    """The values option `name` of config group `group` sets, or None when there is no such option."""
    path = CONF_DIR / group / f"{name}.yaml"
    # yaml, not OmegaConf: the inference path (`mgpt generate`) loads no training stack.
    return yaml.safe_load(path.read_text(encoding="utf-8")) if path.is_file() else None
