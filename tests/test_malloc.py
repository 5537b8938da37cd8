"""The malloc settings made at import (hopperflow._malloc)."""

from __future__ import annotations

import platform
from collections.abc import Callable

import pytest

from hopperflow import _malloc


@pytest.mark.parametrize(
    ("setting", "glibc_var", "glibc_value", "our_var", "our_value"),
    [
        (_malloc.limit_arenas, "MALLOC_ARENA_MAX", "4", "HOPPERFLOW_MALLOC_ARENA_MAX", "1"),
        (_malloc.fix_mmap_threshold, "MALLOC_MMAP_THRESHOLD_", "65536",
         "HOPPERFLOW_MALLOC_MMAP_THRESHOLD", "1048576"),
    ],
)
def test_malloc_setting_respects_the_environment(
    monkeypatch: pytest.MonkeyPatch, setting: Callable[[], bool], glibc_var: str,
    glibc_value: str, our_var: str, our_value: str,
) -> None:
    # glibc's own variable wins; ours at 0 leaves glibc's default; ours set is applied.
    monkeypatch.setenv(glibc_var, glibc_value)
    assert setting() is False
    monkeypatch.delenv(glibc_var)
    monkeypatch.setenv(our_var, "0")
    assert setting() is False
    monkeypatch.setenv(our_var, our_value)
    if platform.libc_ver()[0] == "glibc":
        assert setting() is True
