"""`mgpt-train`: the Hydra training application. `mgpt-train stage=vqvae model/vq=tiny ...`.

Structured-config defaults (mgpt.train.config.RunConfig) are registered as `base_config`; the YAML
files under mgpt/conf/ (installed with the package, so a wheel works like a checkout) only change
values. A folder of your own is added in front with `mgpt-train --config-dir DIR` (Hydra's flag).
"""

from __future__ import annotations

import logging
import os
import sys
import warnings

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from mgpt.conf import CONF_DIR
from mgpt.train.config import RunConfig

ConfigStore.instance().store(name="base_config", node=RunConfig)


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
def _hydra_main(cfg: DictConfig) -> None:
    # Imported here so `mgpt-train --help` and config composition stay fast (Lightning takes ~5 s).
    from mgpt.train.run import fit, prepare_run

    log_each_line_once()
    quiet_library_notices()

    try:
        prepared = prepare_run(cfg)
    except (ValueError, OSError) as err:  # a setting or the data is wrong: one line, exit status 2
        if os.environ.get("MGPT_DEBUG"):
            raise
        print(f"mgpt-train: error: {' '.join(str(err).split())} (MGPT_DEBUG=1 shows the traceback)", file=sys.stderr)
        sys.exit(2)
    fit(prepared)


def log_each_line_once() -> None:
    """Lightning's package logger has a console handler of its own and also propagates to the root
    logger, which Hydra gives a console and a file handler: every INFO line came twice. Its console
    handler is removed so lines go through Hydra's handlers only (console and `<run>/<job>.log`)."""
    if not logging.getLogger().handlers:
        return
    package_logger = logging.getLogger("lightning")
    for handler in list(package_logger.handlers):
        if type(handler) is logging.StreamHandler:
            package_logger.removeHandler(handler)


def quiet_library_notices() -> None:
    """Two lines of every run's log that say nothing about the run: Lightning's advertisement for
    its cloud logger, and a deprecation warning about its own use of torch's LeafSpec (Lightning
    2.6 under torch 2.13). Only these exact messages are dropped."""
    warnings.filterwarnings("ignore", message=r"`isinstance\(treespec, LeafSpec\)` is deprecated")
    logging.getLogger("lightning.pytorch.utilities.rank_zero").addFilter(
        lambda record: "try installing [litlogger]" not in record.getMessage()
    )


def main() -> None:
    _hydra_main()


if __name__ == "__main__":
    main()
