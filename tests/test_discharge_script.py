"""validation/discharge_lammps.py runs both codes on the shared packing and writes its table."""

from __future__ import annotations

import csv
import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "validation" / "discharge_lammps.py"
DATA = ROOT.parent / "shared" / "reference" / "hopper_settled_N40000.data"


def _load() -> object:
    spec = importlib.util.spec_from_file_location("discharge_lammps", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["discharge_lammps"] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.skipif(not DATA.is_file(), reason="shared/reference packing not present")
def test_both_codes_are_counted_on_the_same_samples(tmp_path: Path) -> None:
    mod = _load()
    rc = mod.main(["--rf", "5", "--mu-wall", "0", "--time", "0.02", "--transient", "0",  # type: ignore[attr-defined]
                   "--sample", "0.01", "--out", str(tmp_path)])
    assert rc == 0
    rows = list(csv.DictReader(open(tmp_path / "discharge.csv")))
    assert len(rows) == 1 and rows[0]["r_f"] == "5" and rows[0]["mu_wall"] == "0"
    h = list(csv.reader(open(tmp_path / "samples-rf5-mu0-hopperflow.csv")))
    lm = list(csv.reader(open(tmp_path / "samples-rf5-mu0-lammps.csv")))
    assert [r[0] for r in h] == [r[0] for r in lm] == ["t_since_open", "0", "0.01", "0.02"]
    assert "| 5 | 0 |" in (tmp_path / "discharge.md").read_text()


def test_bad_window_is_refused(tmp_path: Path) -> None:
    mod = _load()
    assert mod.main(["--time", "1", "--transient", "2", "--out", str(tmp_path)]) == 2  # type: ignore[attr-defined]


@pytest.mark.skipif(not DATA.is_file(), reason="shared/reference packing not present")
def test_finished_cases_are_read_back_not_run_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    mod = _load()
    args = ["--rf", "5", "--mu-wall", "0", "--time", "0.02", "--transient", "0", "--sample", "0.01",
            "--out", str(tmp_path)]
    assert mod.main(args) == 0  # type: ignore[attr-defined]
    first = (tmp_path / "discharge.csv").read_text()

    def no_run(code: str, argv: list[str]) -> object:
        raise AssertionError("a finished case was run again")

    monkeypatch.setattr(mod, "_start", no_run)
    assert mod.main(args) == 0  # type: ignore[attr-defined]
    assert (tmp_path / "discharge.csv").read_text() == first
    # a longer window than the samples hold is not finished: it must run again
    with pytest.raises(AssertionError, match="run again"):
        mod.main([*args[:4], "--time", "0.03", *args[6:]])  # type: ignore[attr-defined]
