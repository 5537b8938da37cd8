"""The malloc settings made at import (hopperflow._malloc)."""

from __future__ import annotations

import platform

import pytest


def test_malloc_arena_setting_respects_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    from hopperflow._malloc import limit_arenas

    monkeypatch.setenv("MALLOC_ARENA_MAX", "4")
    assert limit_arenas() is False
    monkeypatch.delenv("MALLOC_ARENA_MAX")
    monkeypatch.setenv("HOPPERFLOW_MALLOC_ARENA_MAX", "0")
    assert limit_arenas() is False
    monkeypatch.setenv("HOPPERFLOW_MALLOC_ARENA_MAX", "1")
    if platform.libc_ver()[0] == "glibc":
        assert limit_arenas() is True


def test_mmap_threshold_setting_respects_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    from hopperflow._malloc import fix_mmap_threshold

    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "65536")
    assert fix_mmap_threshold() is False
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_")
    monkeypatch.setenv("HOPPERFLOW_MALLOC_MMAP_THRESHOLD", "0")
    assert fix_mmap_threshold() is False
    monkeypatch.setenv("HOPPERFLOW_MALLOC_MMAP_THRESHOLD", "1048576")
    if platform.libc_ver()[0] == "glibc":
        assert fix_mmap_threshold() is True
