"""One job at a time writes into an output folder."""

from __future__ import annotations

import fcntl
import os
import stat
from pathlib import Path

import pytest

from legibml.errors import ConfigError
from legibml.lock import LOCK_NAME, FolderLock


def test_a_second_job_into_a_locked_folder_is_refused_and_the_lock_is_released(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with FolderLock(out):
        assert out.is_dir()
        with pytest.raises(ConfigError, match=r"out: another legibml job is writing into this folder"):
            with FolderLock(out):
                pass
        with FolderLock(out, ".other.lock"):  # another name, another lock
            pass
    with FolderLock(out):  # released on exit
        pass


def test_a_folder_that_cannot_be_made_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match=r"cannot write into this folder"):
        with FolderLock(tmp_path / "file" / "out"):
            pass


def test_a_job_that_ends_leaves_no_lock_file_and_a_stale_open_is_not_a_lock(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with FolderLock(out):
        assert (out / LOCK_NAME).exists()
        early = os.open(out / LOCK_NAME, os.O_RDWR)  # opened by a job that comes just before the first ends
    assert not (out / LOCK_NAME).exists()
    fcntl.flock(early, fcntl.LOCK_EX | fcntl.LOCK_NB)  # it may take the removed file's lock, which guards nothing
    with FolderLock(out):  # the folder's lock is the new file, free
        assert (out / LOCK_NAME).exists()
    os.close(early)


def test_atomic_writes_keep_the_users_umask(tmp_path: Path) -> None:
    from legibml.atomic import write_text_atomically

    old = os.umask(0o027)
    try:
        write_text_atomically(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o640
