"""Render the sbatch script for an N-node x 8-GPU training run and submit it (or print it).

python launch/submit.py --nodes 4 --time 24:00:00 --dry-run -- stage=vqvae model/vq=base
"""

from __future__ import annotations

import argparse
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from string import Template

HERE = Path(__file__).resolve().parent
TEMPLATE = HERE / "sbatch.template"


def render(
    nodes: int,
    gpus_per_node: int,
    overrides: list[str],
    job_name: str,
    time_limit: str,
    cpus_per_task: int,
    run_dir: str,
    workdir: str,
    partition: str | None = None,
    account: str | None = None,
    train_command: str = "mgpt-train",
) -> str:
    if nodes < 1 or gpus_per_node < 1:
        raise ValueError("nodes and gpus-per-node must be at least 1")
    extra = [f"#SBATCH --partition={partition}" if partition else "", f"#SBATCH --account={account}" if account else ""]
    return Template(TEMPLATE.read_text()).substitute(
        nodes=nodes,
        gpus_per_node=gpus_per_node,
        cpus_per_task=cpus_per_task,
        job_name=job_name,
        time=time_limit,
        log_dir=str(Path(run_dir) / "slurm"),
        extra_sbatch="\n".join(x for x in extra if x),
        workdir=shlex.quote(workdir),
        train_command=train_command,
        overrides=" ".join(shlex.quote(o) for o in overrides),
        run_dir=shlex.quote(run_dir),
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--nodes", type=int, default=1)
    p.add_argument("--gpus-per-node", type=int, default=8)
    p.add_argument("--cpus-per-task", type=int, default=8)
    p.add_argument("--time", default="24:00:00", help="SLURM time limit per job (requeues continue the run)")
    p.add_argument("--job-name", default="mgpt")
    p.add_argument("--run-dir", default=None, help="run folder (default runs/<job-name>-<date>)")
    p.add_argument("--partition")
    p.add_argument("--account")
    p.add_argument("--dry-run", action="store_true", help="print the script instead of submitting it")
    p.add_argument("--wait", action="store_true", help="return when the job ends (sbatch --wait), for pipelines")
    p.add_argument("overrides", nargs="*", help="Hydra overrides for mgpt-train (after --)")
    args = p.parse_args(argv)
    run_dir = args.run_dir or f"runs/{args.job_name}-{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        script = render(
            args.nodes,
            args.gpus_per_node,
            args.overrides,
            args.job_name,
            args.time,
            args.cpus_per_task,
            run_dir,
            str(Path.cwd()),
            args.partition,
            args.account,
        )
    except ValueError as err:
        print(f"submit: {err}", file=sys.stderr)
        return 2
    if args.dry_run:
        print(script, end="")
        return 0
    if shutil.which("sbatch") is None:
        print("submit: sbatch not found (not a SLURM login node); use --dry-run or launch/torchrun.sh", file=sys.stderr)
        return 2
    path = Path(run_dir) / "job.sbatch"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(script)
    return subprocess.run(["sbatch", *(["--wait"] if args.wait else []), str(path)]).returncode


if __name__ == "__main__":
    raise SystemExit(main())
