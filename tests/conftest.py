"""Fixtures shared by the test files."""

from __future__ import annotations

import pytest

import lammps_harness as lh


@pytest.fixture(scope="module")
def lammps_ok() -> None:
    try:
        lh.load_lammps()
    except lh.LammpsUnavailable as e:  # pragma: no cover - depends on the machine
        pytest.skip(f"LAMMPS unavailable: {e}")
