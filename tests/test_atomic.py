"""Output files: validated before the work, written whole or not at all, no temporary files left."""

from __future__ import annotations

import os

import pytest

from colonverify.atomic import check_output_path, write_atomic
from colonverify.errors import UsageError


def test_write_atomic_creates_parents_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "a" / "b" / "out.txt"
    write_atomic(target, "hello")
    write_atomic(target, b"bytes")
    assert target.read_bytes() == b"bytes"
    assert sorted(p.name for p in target.parent.iterdir()) == ["out.txt"]


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        write_atomic(tmp_path / "x.txt", "data")
    assert list(tmp_path.iterdir()) == []


def test_check_output_path_refuses_directories_and_read_only_folders(tmp_path):
    with pytest.raises(UsageError, match="is a directory"):
        check_output_path(tmp_path, "--csv")
    assert check_output_path(tmp_path / "new" / "r.csv", "--csv").parent.is_dir()
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):  # root ignores permissions: nothing to check
            pytest.skip("running as a user that may write anywhere")
        with pytest.raises(UsageError, match="not writable"):
            check_output_path(ro / "r.csv", "--csv")
    finally:
        ro.chmod(0o700)


def test_write_atomic_gives_a_new_file_the_umask_mode_and_keeps_an_old_files_mode(tmp_path):
    """A temporary file from mkstemp is 0600; a result file read by another user must not be."""
    old = os.umask(0o022)
    try:
        target = tmp_path / "result.txt"
        write_atomic(target, "x")
        assert target.stat().st_mode & 0o777 == 0o644
        target.chmod(0o640)
        write_atomic(target, "y")
        assert target.stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(old)
