"""The command lines' --help and option parsing do not import torch (it takes seconds to load):
`mgpt-eval --help` took 22 s and `mgpt-train --help` 14 s when every package imported it."""

from __future__ import annotations

import subprocess
import sys

import pytest

HEAVY = ("torch", "transformers", "lightning", "torchmetrics")


@pytest.mark.parametrize("module", ["mgpt.eval.app", "mgpt.train.app", "mgpt.vq", "mgpt.lm.config"])
def test_importing_leaves_torch_unloaded(module):
    code = f"import sys, {module}; print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"importing {module} loads {out}"


def test_the_lazy_package_names_still_resolve():
    import mgpt.vq

    assert mgpt.vq.MotionVQVAE.__name__ == "MotionVQVAE" and mgpt.vq.PAD_CODE < 0
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        _ = mgpt.vq.nothing


def test_eval_help_lists_the_options(capsys):
    from mgpt.eval.app import main

    with pytest.raises(SystemExit) as stop:
        main(["--help"])
    assert stop.value.code == 0 and "--protocol {paper,length}" in capsys.readouterr().out
