"""Lightning cluster environment for jobs started by submitit's local executor with several tasks.

Under real SLURM (hydra/launcher=slurm) Lightning's own SLURMEnvironment reads the ranks; the local
executor (hydra/launcher=local with tasks_per_node > 1) starts one process per task itself and
publishes ranks in SUBMITIT_LOCAL_* variables, which no Lightning environment reads.
"""

from __future__ import annotations

import os

from lightning.fabric.plugins.environments import ClusterEnvironment


class SubmititLocalEnvironment(ClusterEnvironment):
    @staticmethod
    def detect() -> bool:
        return "SUBMITIT_LOCAL_NTASKS" in os.environ and int(os.environ["SUBMITIT_LOCAL_NTASKS"]) > 1

    @property
    def creates_processes_externally(self) -> bool:
        return True

    @property
    def main_address(self) -> str:
        return "127.0.0.1"

    @property
    def main_port(self) -> int:
        # One port per job, so concurrent sweep points on one machine do not collide.
        return 20000 + int(os.environ.get("SUBMITIT_LOCAL_JOB_ID", "0").split("_")[0]) % 20000

    def world_size(self) -> int:
        return int(os.environ["SUBMITIT_LOCAL_NTASKS"])

    def set_world_size(self, size: int) -> None:
        pass

    def global_rank(self) -> int:
        return int(os.environ["SUBMITIT_LOCAL_GLOBALID"])

    def set_global_rank(self, rank: int) -> None:
        pass

    def local_rank(self) -> int:
        return int(os.environ["SUBMITIT_LOCAL_LOCALID"])

    def node_rank(self) -> int:
        return int(os.environ.get("SUBMITIT_LOCAL_NODEID", "0"))
