"""Output folders of builds that are safe to run twice at once and to kill at any moment.

    with StagedOutput(out, overwrite, ShardBuildError, what="shard set") as output:
        ...write everything, the manifest last, under output.staging...
        output.commit()

- Lock (`BuildLock`): `<parent>/.<name>.lock`, held with an exclusive `fcntl.flock` for the
  whole build. A second build of the same folder refuses at once, naming the process that holds
  it. Linux NFS clients turn flock into NFS byte-range locks (NLM / NFSv4), which hold across
  machines; a file system without locks makes the build refuse to start rather than run unlocked.
  The lock file stays (deleting it would let a third build lock a new file while the second
  still holds the old one).
- Staging: `<parent>/.<name>.staging-<pid>-<random>`, unique to the run and on the same file
  system as the output, so moving it into place is a rename. Leftovers of killed runs are removed
  by the next build of the folder: it holds the lock, so no running build can own them.
- Commit: with nothing at `out`, one rename. With an old set (`overwrite`), the two folders are
  swapped in one step (Linux `renameat2(RENAME_EXCHANGE)`) and the old one is then deleted.
  Where the kernel or file system cannot swap (NFS, other systems), the old set is first renamed
  aside to `.<name>.old-*`; a kill between the two renames leaves no set at `out`, and the next
  build of the folder moves the old one back. A killed build therefore leaves the old complete set
  or nothing at `out`; never a partial folder with a manifest.

The standard library has no atomic exchange of two paths, hence the ctypes call to libc below.
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import os
import secrets
import shutil
import socket
import sys
from pathlib import Path

MANIFEST = "manifest.json"
_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _libc_renameat2():
    if not sys.platform.startswith("linux"):
        return None
    try:
        return getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
    except OSError:
        return None


def exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths atomically; False where the system cannot (then nothing changed)."""
    renameat2 = _libc_renameat2()
    if renameat2 is None:
        return False
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(a))


class BuildLock:
    """Exclusive lock on building `out` (see the module docstring)."""

    def __init__(self, out: str | Path, error: type[Exception]) -> None:
        self.out = Path(out)
        self.path = self.out.parent / f".{self.out.name}.lock"
        self.error = error
        self._fd: int | None = None

    def __enter__(self) -> BuildLock:
        try:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise self.error(f"cannot create the lock file {self.path}: {err}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise self.error(
                f"another build is writing {self.out} ({holder} holds {self.path}); wait for it to "
                "finish or choose another output folder"
            ) from None
        except OSError as err:
            os.close(fd)
            raise self.error(
                f"cannot lock {self.path} ({err}): the file system offers no locks, so two builds "
                f"of {self.out} could not be kept apart"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"process {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing releases the flock
            self._fd = None


class StagedOutput:
    """A build's output folder: locked, built beside `out` in a staging folder, moved into place."""

    def __init__(
        self,
        out: str | Path,
        overwrite: bool,
        error: type[Exception],
        what: str = "shard set",
        marker: str = MANIFEST,
        leftovers: frozenset[str] = frozenset(),
    ) -> None:
        self.out = Path(out)
        self.overwrite, self.error, self.what, self.marker = overwrite, error, what, marker
        self.leftovers = leftovers  # files a failed build leaves in `out` (they are not a set)
        self.lock = BuildLock(self.out, error)
        self.staging = self.out.parent / f".{self.out.name}.staging-{os.getpid()}-{secrets.token_hex(4)}"
        self.committed = False

    def _siblings(self, kind: str) -> list[Path]:
        return sorted(self.out.parent.glob(f".{self.out.name}.{kind}-*"))

    def _recover(self) -> None:
        """Put back an old set a killed swap left aside, and remove leftovers of killed runs."""
        aside = [p for p in self._siblings("old") if (p / self.marker).is_file()]
        if not self.out.exists() and aside:
            aside[-1].rename(self.out)
        for stale in self._siblings("staging") + self._siblings("old"):
            shutil.rmtree(stale, ignore_errors=True)

    def holds_set(self) -> bool:
        return (self.out / self.marker).is_file()

    def _check_target(self) -> None:
        if self.out.exists() and not self.out.is_dir():
            raise self.error(f"{self.out} exists and is not a folder")
        if self.holds_set():
            if not self.overwrite:
                raise self.error(
                    f"{self.out} is not empty: it already holds a {self.what} ({self.marker}); pass "
                    "--overwrite (overwrite=True) to replace it"
                )
            return
        foreign = (
            sorted(p.name for p in self.out.iterdir() if p.name not in self.leftovers) if self.out.is_dir() else []
        )
        if foreign:
            raise self.error(
                f"{self.out} is not empty and holds no {self.what} (no {self.marker}; found "
                f"{', '.join(foreign[:3])}): choose an empty or new folder"
            )

    def __enter__(self) -> StagedOutput:
        self.lock.__enter__()
        try:
            self._recover()
            self._check_target()
            self.staging.mkdir()
        except BaseException:
            self.lock.__exit__()
            raise
        return self

    def commit(self) -> Path:
        """Move the finished staging folder to `out` (its marker must be written already)."""
        if not (self.staging / self.marker).is_file():
            raise self.error(f"internal: {self.staging} has no {self.marker}; refusing to publish an incomplete set")
        if self.out.is_dir() and not any(self.out.iterdir()):
            self.out.rmdir()
        if not self.out.exists():
            self.staging.rename(self.out)
        elif exchange(self.staging, self.out):
            shutil.rmtree(self.staging)  # now the old set
        else:
            aside = self.out.parent / f".{self.out.name}.old-{os.getpid()}-{secrets.token_hex(4)}"
            self.out.rename(aside)
            self.staging.rename(self.out)
            shutil.rmtree(aside)
        self.committed = True
        return self.out

    def report_path(self, name: str) -> Path:
        """Where a failed build leaves a report (e.g. its quarantine): inside `out` when `out`
        holds no set, else beside it (the old set stays untouched)."""
        if self.holds_set():
            return self.out.parent / f"{self.out.name}.failed-{name}"
        self.out.mkdir(parents=True, exist_ok=True)
        return self.out / name

    def __exit__(self, *exc) -> None:
        try:
            if not self.committed:
                shutil.rmtree(self.staging, ignore_errors=True)
        finally:
            self.lock.__exit__()
