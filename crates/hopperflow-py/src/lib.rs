//! Thin PyO3 bindings of the `dem` engine: the private module `hopperflow._core`, re-exported
//! by the typed Python package `hopperflow`.
//!
//! One file per engine area: [`simulation`] (the `Simulation` class), [`settings`] (the law,
//! tuning and timings as dicts), [`walls`], [`contacts`] (diagnostics), [`snapshot`]
//! (checkpoints), [`errors`] (exception classes and the mapping of `dem::DemError`),
//! [`arrays`] (numpy in and out).

use pyo3::prelude::*;

mod arrays;
mod contacts;
mod errors;
mod settings;
mod simulation;
mod snapshot;
mod split;
mod walls;

/// The contact law in LAMMPS' parameterisation (K_n, K_t, G_n, G_t, mu) from Silbert's
/// (the paper's k_n in mg/d, gamma_n in 1/tau) for grains of diameter `d`; `kt = None`
/// means k_t = 2/7 k_n. The defaults are the paper's values.
#[pyfunction]
#[pyo3(signature = (kn = 2.0e5, kt = None, gamma_n = 50.0, gamma_t = 0.0, mu = 0.5, d = 1.0))]
fn law_from_silbert<'py>(
    py: Python<'py>,
    kn: f64,
    kt: Option<f64>,
    gamma_n: f64,
    gamma_t: f64,
    mu: f64,
    d: f64,
) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
    let l = dem::LawParams::from_silbert(kn, kt, gamma_n, gamma_t, mu, d);
    settings::law_dict(py, &l)
}

/// Finalise MPI at the end of a program that split a simulation (registered with
/// `atexit` by `hopperflow.parallel`); nothing if MPI was not initialised.
#[pyfunction]
fn mpi_finalize() {
    split::finalize();
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("SNAPSHOT_VERSION", snapshot::VERSION)?;
    errors::register(m)?;
    m.add_class::<simulation::PySimulation>()?;
    m.add_function(wrap_pyfunction!(law_from_silbert, m)?)?;
    m.add_function(wrap_pyfunction!(mpi_finalize, m)?)?;
    m.add("MPI_BUILT", split::BUILT)?;
    Ok(())
}
