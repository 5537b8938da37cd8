"""The real readers of the snapshot formats: OVITO's Python module (``ovito``) opens the LAMMPS
dump and the extended XYZ file and renders a tracer band with its Tachyon renderer; VTK
(``vtk``) reads the .vtu and, with its XML parser (VTK 9.7 has no .pvd reader; ParaView's is
vtkPVDReader), the .pvd collection and the .vtu files it lists, and finds every grain and field. ``make setup``
installs both (and, as root, the Vulkan loader and driver OVITO 3.17 needs at import); a missing
one is a skip that says why."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hopperflow.output import SnapshotWriter, frame_of, write_extxyz, write_lammps_dump, write_vtu
from test_output import FakeRun, N, fake_state, make_sim


def _need(module: str) -> Any:
    try:
        return pytest.importorskip(module, reason=f"{module} is not installed: `make setup` installs it (PY_DEPS)")
    except pytest.skip.Exception:
        raise
    except Exception as e:  # OVITO raises OSError/ImportError without a Vulkan loader
        pytest.skip(f"{module} does not import ({type(e).__name__}: {e}); as root `make setup` installs libvulkan1 and mesa-vulkan-drivers")


def _frame() -> tuple[Any, Any]:
    sim = make_sim()
    sim.run(3)
    tracer = (np.arange(N) % 3 == 0).astype(np.int8)
    return frame_of(sim, tracer), tracer


@pytest.mark.parametrize("fmt", ["dump", "xyz"])
def test_ovito_reads_the_dump_and_the_extended_xyz(tmp_path: Path, fmt: str) -> None:
    _need("ovito")
    from ovito.io import import_file

    fr, tracer = _frame()
    path = write_lammps_dump(tmp_path / "f.dump", fr) if fmt == "dump" else write_extxyz(tmp_path / "f.xyz", fr)
    data = import_file(str(path)).compute()
    p = data.particles
    assert p.count == N
    order = np.argsort(np.asarray(p["Particle Identifier"]))
    assert np.array_equal(np.asarray(p["Particle Identifier"])[order], fr.id.astype(np.int64))
    np.testing.assert_allclose(np.asarray(p["Position"])[order], fr.x, rtol=0, atol=1e-12 if fmt == "dump" else 1e-9)
    np.testing.assert_allclose(np.asarray(p["Velocity"])[order], fr.v, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(p["Radius"])[order], fr.radius, rtol=1e-7)  # OVITO keeps radii as float32
    assert np.array_equal(np.asarray(p["tracer"])[order].astype(int), tracer.astype(int))
    cell = np.asarray(data.cell[...])
    np.testing.assert_allclose(np.diag(cell[:, :3]), [16.0, 4.0, 10.0])
    np.testing.assert_allclose(cell[:, 3], [-8.0, -2.0, 0.0])
    assert tuple(data.cell.pbc) == (False, False, True)
    if fmt == "dump":
        assert np.array_equal(np.asarray(p["Periodic Image"])[order], fr.image)


def test_ovito_renders_a_tracer_band(tmp_path: Path) -> None:
    _need("ovito")
    import matplotlib.image as mpimg

    from hopperflow.render import render_tracers

    rng = np.random.default_rng(1)
    x_all = np.column_stack([rng.uniform(-2.5, 2.5, 400), rng.uniform(-2.5, 2.5, 400), rng.uniform(0.5, 15, 400)])
    rows = np.nonzero((x_all[:, 2] > 10) & (x_all[:, 2] < 11))[0]
    later = x_all[rows] - [0.0, 0.0, 4.0]
    out = render_tracers(tmp_path / "t.png", x_all, rows, [(0.0, x_all[rows]), (5.0, later)], radius=3.0, height=16.0)
    img = mpimg.imread(out)[..., :3]
    red = (img[..., 0] > 0.6) & (img[..., 1] < 0.35) & (img[..., 2] < 0.35)
    grey = (np.abs(img[..., 0] - img[..., 1]) < 0.05) & (img[..., 0] < 0.85) & (img[..., 0] > 0.3)
    print(f"\nOVITO render: {red.mean() * 100:.2f} % red (tracers), {grey.mean() * 100:.2f} % grey pixels")
    assert red.mean() > 0.002 and grey.mean() > 0.005


def test_vtk_reads_the_vtu_and_the_pvd(tmp_path: Path) -> None:
    vtk = _need("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    fr, tracer = _frame()
    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(str(write_vtu(tmp_path / "f.vtu", fr)))
    r.Update()
    grid = r.GetOutput()
    assert grid.GetNumberOfPoints() == N and grid.GetNumberOfCells() == N
    assert np.array_equal(vtk_to_numpy(grid.GetPoints().GetData()), fr.x)
    pd = grid.GetPointData()
    names = {pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays())}
    assert {"id", "radius", "velocity", "tracer"} <= names
    assert np.array_equal(vtk_to_numpy(pd.GetArray("id")), fr.id.astype(np.int64))
    assert np.array_equal(vtk_to_numpy(pd.GetArray("radius")), fr.radius)
    assert np.array_equal(vtk_to_numpy(pd.GetArray("velocity")), fr.v)
    assert np.array_equal(vtk_to_numpy(pd.GetArray("tracer")), tracer)

    # the .pvd collection of a run's frames: every time step, every grain
    sim = make_sim()
    w = SnapshotWriter(tmp_path / "frames", 1e-4, ("vtk",))
    w.attach(fake_state(sim, FakeRun(False)))
    xs = []
    for _ in range(3):
        sim.run(5)
        w(sim, fake_state(sim, FakeRun(False)))
        xs.append(frame_of(sim).x)
    # VTK 9.7 has no reader of .pvd collections (ParaView's vtkPVDReader): VTK's XML parser
    # reads the collection and its reader each .vtu it lists
    from vtkmodules.vtkIOXMLParser import vtkXMLDataParser

    parser = vtkXMLDataParser()
    parser.SetFileName(str(tmp_path / "frames" / "frames.pvd"))
    assert parser.Parse() == 1
    root = parser.GetRootElement()
    assert root.GetName() == "VTKFile" and root.GetAttribute("type") == "Collection"
    coll = root.GetNestedElement(0)
    entries = [coll.GetNestedElement(i) for i in range(coll.GetNumberOfNestedElements())]
    times = [float(e.GetAttribute("timestep")) for e in entries]
    assert times == pytest.approx([5e-4, 10e-4, 15e-4])
    for k, e in enumerate(entries):
        rd = vtk.vtkXMLUnstructuredGridReader()
        rd.SetFileName(str(tmp_path / "frames" / e.GetAttribute("file")))
        rd.Update()
        out = rd.GetOutput()
        assert out.GetNumberOfPoints() == N, k
        assert np.array_equal(vtk_to_numpy(out.GetPoints().GetData()), xs[k])
        assert {out.GetPointData().GetArrayName(i) for i in range(out.GetPointData().GetNumberOfArrays())} >= {
            "id", "radius", "velocity", "tracer"}
