"""Cached numba kernels are dropped when any simulator source changes, not only the kernel's own file."""

from __future__ import annotations

from pathlib import Path

import pytest

from colonverify.env.kernel_cache import STAMP, drop_stale_kernels


@pytest.fixture(autouse=True)
def _default_cache_location(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)


def _kernels(folder: Path) -> list[str]:
    return sorted(p.name for p in (folder / "__pycache__").glob("*.nb[ic]"))


def test_kernels_survive_until_a_source_changes(tmp_path: Path) -> None:
    (tmp_path / "render.py").write_text("x = 1\n")
    (tmp_path / "dynamics.py").write_text("y = 2\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    for name in ("dynamics.confine-64.py311.nbi", "dynamics.confine-64.py311.1.nbc"):
        (cache / name).write_bytes(b"old")
    assert drop_stale_kernels(tmp_path)  # no stamp yet: compiled from unknown sources
    assert _kernels(tmp_path) == [] and (cache / STAMP).is_file()
    (cache / "dynamics.confine-64.py311.nbi").write_bytes(b"new")
    assert not drop_stale_kernels(tmp_path)  # same sources: kept
    assert _kernels(tmp_path) == ["dynamics.confine-64.py311.nbi"]
    (tmp_path / "render.py").write_text("x = 3\n")  # an inlined helper's file, not the kernel's own
    assert drop_stale_kernels(tmp_path)
    assert _kernels(tmp_path) == []


def test_a_numba_cache_dir_is_left_alone(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "render.py").write_text("x = 1\n")
    (tmp_path / "__pycache__").mkdir()
    (tmp_path / "__pycache__" / "k.nbi").write_bytes(b"")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "elsewhere"))
    assert not drop_stale_kernels(tmp_path)
    assert _kernels(tmp_path) == ["k.nbi"]
