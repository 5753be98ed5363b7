"""One job at a time writes into an output folder."""

from __future__ import annotations

from pathlib import Path

import pytest

from legibml.errors import ConfigError
from legibml.lock import FolderLock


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
