"""Packings made once per scenario, and sweeps of one packing over apertures."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

from hopperflow.checkpoint import load_any
from hopperflow.protocol.build import packing_path
from hopperflow.protocol.observers import Observer
from hopperflow.protocol.results import FlowResult, ProgressCallback, _note
from hopperflow.protocol.run import HopperRun
from hopperflow.scenario import Scenario


def prepare_packing(
    scenario: Scenario,
    folder: str | Path,
    *,
    progress: ProgressCallback | None = None,
    threads: int | None = None,
    observers: Iterable[Observer] = (),
    run_folder: str | Path | None = None,
) -> Path:
    """The settled packing of this scenario, poured once: ``folder/packing-<key>.h5`` is reused
    when it exists and is sound (``key`` = :func:`packing_key`), else made (in ``run_folder``,
    default ``folder/packing-run``) and saved."""
    folder = Path(folder)
    path = packing_path(folder, scenario)
    if path.exists():
        try:
            load_any(path)
            return path
        except Exception as e:  # a bad cache is remade
            if progress is not None:
                progress(_note("pour", f"remaking {path}: {e}", scenario.grains.n))
    run = HopperRun.new(
        scenario,
        progress=progress,
        folder=folder / "packing-run" if run_folder is None else Path(run_folder),
        threads=threads,
        observers=observers,
    )
    try:
        if run.state.phase == "pour":
            run.pour()
        if run.state.phase == "settle":
            run.settle()
        return run.save_packing(path)
    finally:
        run.close()


def sweep(
    scenario: Scenario,
    r_f_values: Sequence[float],
    *,
    folder: str | Path | None = None,
    progress: ProgressCallback | None = None,
    threads: int | None = None,
    observers: Iterable[Observer] = (),
) -> list[FlowResult]:
    """Flow the same settled packing through each aperture radius in turn (pours once).
    Each run writes to ``folder/r_f-<value>/``; the packing is cached in ``folder``."""
    base = Path(folder if folder is not None else scenario.output.folder)
    observers = list(observers)
    packing = prepare_packing(scenario, base, progress=progress, threads=threads)
    results = []
    for r in r_f_values:
        sc = scenario.updated({"geometry.r_f": float(r)})
        run = HopperRun.from_packing(
            sc, packing, progress=progress, folder=base / f"r_f-{r:g}", threads=threads, observers=observers
        )
        res = run.run()
        assert res.flow is not None
        results.append(res.flow)
    return results
