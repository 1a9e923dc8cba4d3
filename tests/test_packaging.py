"""mgpt as an installed package: a wheel built from the checkout carries its Hydra configs, and
`mgpt-train` from that wheel composes like it does from the checkout; `python -m mgpt` is `mgpt`;
a user's own config folder is added with `--config-dir`."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _tracked_sources(dest: Path) -> Path:
    """A copy of the committed-or-staged files, so the build writes nothing into the checkout."""
    listed = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.split()
    for rel in listed:
        src = REPO / rel
        if src.is_file() and not rel.startswith("tests/"):
            target = dest / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(src.read_bytes())
    return dest


def _env_without_checkout(target: Path) -> dict[str, str]:
    # The venv's dependencies (torch, hydra, ...) come from its site-packages; mgpt itself must come
    # from the installed wheel in `target`, which PYTHONPATH puts first.
    return {**os.environ, "PYTHONPATH": str(target), "PYTHONNOUSERSITE": "1", "HYDRA_FULL_ERROR": "1"}


@pytest.mark.slow
def test_a_wheel_installed_elsewhere_runs_mgpt_train(tmp_path):
    source = _tracked_sources(tmp_path / "src")
    wheels = tmp_path / "wheels"
    built = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(wheels),
            str(source),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert built.returncode == 0, built.stderr
    (wheel,) = wheels.glob("mgpt-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "mgpt/conf/config.yaml" in names and "mgpt/conf/stage/vqvae.yaml" in names

    target = tmp_path / "site"
    installed = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert installed.returncode == 0, installed.stderr
    env = _env_without_checkout(target)
    where = subprocess.run(
        [sys.executable, "-c", "import mgpt; print(mgpt.__file__)"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    assert Path(where.stdout.strip()).is_relative_to(target), where.stdout + where.stderr

    job = subprocess.run(
        [str(target / "bin" / "mgpt-train"), "--cfg", "job", "stage=vqvae"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=90,
    )
    assert job.returncode == 0, job.stderr
    assert "stage: vqvae" in job.stdout and "codebook_size:" in job.stdout


def test_python_dash_m_mgpt_is_the_mgpt_command():
    done = subprocess.run([sys.executable, "-m", "mgpt", "--help"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "generate" in done.stdout and "caption" in done.stdout
    bad = subprocess.run([sys.executable, "-m", "mgpt", "not-a-verb"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "not-a-verb" in bad.stderr


def test_a_user_config_folder_adds_options(tmp_path):
    (tmp_path / "model" / "vq").mkdir(parents=True)
    (tmp_path / "model" / "vq" / "mine.yaml").write_text("codebook_size: 48\n")
    scripts = Path(sysconfig.get_path("scripts"))
    job = subprocess.run(
        [str(scripts / "mgpt-train"), "--config-dir", str(tmp_path), "--cfg", "job", "model/vq=mine"],
        capture_output=True,
        text=True,
        timeout=90,
        cwd=tmp_path,
    )
    assert job.returncode == 0, job.stderr
    assert "codebook_size: 48" in job.stdout
