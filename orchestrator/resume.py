"""One folder holds one piece of work: the lock that keeps a second campaign or tune out of a
folder in use, and the check that a `--resume` continues the work its folder holds, not other work."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from orchestrator.cosim.errors import ConfigError

LOCK = ".lock"  # the lock file inside a campaign or tune folder (empty)


class FolderLock:
    """An exclusive OS lock (flock) on `folder`/.lock, taken by `acquire()` and held until
    `release()` or the end of a `with` block: a second campaign or tune into the folder is refused
    (ConfigError) before it writes anything. The kernel releases the lock when its process ends,
    killed or not, so a killed run never leaves a folder locked. A lock file this process made is
    removed when it lets go (so a refused command leaves the folder as it was); one left by a
    killed process stays, empty, and blocks nothing."""

    def __init__(self, folder: Path | str, what: str):
        self.folder, self.what = Path(folder), what
        self.fd: int | None = None
        self.made = False

    def acquire(self) -> None:
        """Take the lock (the folder must exist), or refuse naming the lock file."""
        path = self.folder / LOCK
        while self.fd is None:
            made = not path.exists()
            fd = os.open(path, os.O_RDONLY | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise ConfigError(
                    f"{self.folder} is in use by another campaign or tune (it holds the lock on {path}): wait "
                    f"for it to end, or choose another --out for this {self.what}"
                ) from None
            try:
                current = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                current = False
            if current:
                self.fd, self.made = fd, made
            else:  # a file its holder removed while this process opened it: try again
                os.close(fd)

    def release(self) -> None:
        if self.fd is not None:
            if self.made:
                (self.folder / LOCK).unlink(missing_ok=True)  # while still held: no one else has it
            os.close(self.fd)  # closing the descriptor releases the lock
            self.fd = None

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def check_resume(stored: dict, current: dict, path: Path, what: str) -> None:
    """Refuse (ConfigError) a resume whose settings differ from the stored ones, naming the
    first setting that differs (alphabetically) with both values; `what` is "tune" or "campaign"."""
    for key in sorted(set(stored) | set(current)):
        if stored.get(key) != current.get(key):
            raise ConfigError(
                f"--resume: {path} holds a {what} with other settings: {key} was {stored.get(key)!r}, "
                f"now {current.get(key)!r} (two {what}s never share a folder)"
            )
