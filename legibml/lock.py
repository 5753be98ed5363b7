"""An output folder's lock: one job writes into a folder at a time.

Two searches (or trainings) into one folder would interleave their
checkpoints and outputs. A job holds an exclusive ``flock`` on
``<folder>/.legibml.lock`` (or a lock file of its own name) while it runs;
a second job into the same folder is refused at once with a clear error.
The operating system releases the lock when the process ends, however it
ends, so a crashed job never leaves the folder locked; a job that ends
normally removes the lock file (while it still holds the lock: a job that
opened the file just before finds, once it holds the lock, that the file is
no longer the folder's lock file, and tries again on the new one).
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from types import TracebackType

from legibml.errors import ConfigError

#: The lock file's name inside the output folder.
LOCK_NAME = ".legibml.lock"


class FolderLock:
    """Hold ``folder``'s lock while the context is open (the folder is made if needed).

    Args:
        folder: The output folder.
        name: The lock file's name in it: one lock per folder by default; a
            training job locks its model's name, so that trainings of
            different models can share ``models/``.

    Raises:
        ConfigError: Another job holds the lock, or the folder cannot be made.
    """

    def __init__(self, folder: str | Path, name: str = LOCK_NAME) -> None:
        self.folder = Path(folder)
        self.name = name
        self._fd: int | None = None

    def __enter__(self) -> FolderLock:
        path = self.folder / self.name
        while True:
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise ConfigError(self.folder, "", f"cannot write into this folder ({exc.strerror or exc})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise ConfigError(self.folder, "", "another legibml job is writing into this folder; wait for it "
                                  "or choose another output folder") from None
            try:
                current = os.stat(path).st_ino
            except FileNotFoundError:
                current = None
            if current == os.fstat(fd).st_ino:
                break
            os.close(fd)  # the job that held it removed this file as it ended: lock the folder's new one
        self._fd = fd
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        if self._fd is not None:
            (self.folder / self.name).unlink(missing_ok=True)  # still held: no other job uses this file
            os.close(self._fd)  # closing releases the lock
            self._fd = None
