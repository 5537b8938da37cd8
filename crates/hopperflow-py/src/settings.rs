//! The engine's settings as Python values: the contact law, the tuning knobs and the
//! step's timings as dicts, and the names that select a normal part or a CPU path.

use crate::errors::config_error;
use dem::simulation::{Timings, Tuning};
use dem::{CpuPath, LawParams};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The timings (`Simulation.timings`): seconds per part of the step, the counts, the CPU
/// path running and the trial's quickest force phase per path (paths not tried, or before
/// the trial ends, left out).
pub fn timings_dict<'py>(py: Python<'py>, t: &Timings) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in [
        ("integrate", t.integrate),
        ("neighbor", t.neighbor),
        ("pairs", t.pairs),
        ("gather", t.gather),
        ("walls", t.walls),
        ("force_idle", t.force_idle),
        ("keep_start", t.keep_start),
    ] {
        d.set_item(k, v)?;
    }
    for (k, v) in [
        ("steps", t.steps),
        ("builds", t.builds),
        ("candidate_builds", t.candidate_builds),
    ] {
        d.set_item(k, v)?;
    }
    d.set_item("cpu_path", t.cpu_path.name())?;
    let trial = PyDict::new(py);
    for (p, s) in CpuPath::ALL.iter().zip(t.cpu_trial) {
        if !s.is_nan() {
            trial.set_item(p.name(), s)?;
        }
    }
    d.set_item("cpu_trial", trial)?;
    Ok(d)
}

/// The tuning knobs (`Simulation.tuning`).
pub fn tuning_dict<'py>(py: Python<'py>, t: &Tuning) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("vector_overlap", t.vector_overlap)?;
    d.set_item("candidate_margin", t.candidate_margin)?;
    d.set_item("block_grains", t.block_grains)?;
    d.set_item("fused_combine", t.fused_combine)?;
    d.set_item("sort_grains", t.sort_grains)?;
    d.set_item("min_grains_per_thread", t.min_grains_per_thread)?;
    d.set_item("cpu_path", t.cpu_path.map(CpuPath::name))?;
    Ok(d)
}

/// `set_tuning(cpu_path=...)`: "auto" (None: time the candidates again) or a path's name
/// (run it).
pub fn cpu_path_of(name: &str) -> PyResult<Option<CpuPath>> {
    if name == "auto" {
        return Ok(None);
    }
    CpuPath::from_name(name).map(Some).ok_or_else(|| {
        config_error(format!(
            "cpu_path = {name:?} is invalid: must be \"auto\", \"avx512\", \"avx2\" or \"scalar\""
        ))
    })
}

pub fn law_dict<'py>(py: Python<'py>, l: &LawParams) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("kn", l.kn)?;
    d.set_item("kt", l.kt)?;
    d.set_item("gamma_n", l.gamma_n)?;
    d.set_item("gamma_t", l.gamma_t)?;
    d.set_item("mu", l.mu)?;
    d.set_item("normal", l.normal.name())?;
    let (k, g, m) = match l.rolling {
        dem::Rolling::None => (None, None, None),
        dem::Rolling::Sds { k, gamma, mu } => (Some(k), Some(gamma), Some(mu)),
    };
    d.set_item("rolling_k", k)?;
    d.set_item("rolling_gamma", g)?;
    d.set_item("mu_roll", m)?;
    d.set_item("wall_slip", l.wall_slip.name())?;
    Ok(d)
}

/// The wall-slip rule named `name`, or a configuration error naming the allowed values.
pub fn wall_slip_of(name: &str) -> PyResult<dem::WallSlip> {
    dem::WallSlip::from_name(name).ok_or_else(|| {
        let allowed: Vec<&str> = dem::WallSlip::ALL.iter().map(|n| n.name()).collect();
        config_error(format!(
            "argument `wall_slip` = {name:?}: must be one of {}",
            allowed.join(", ")
        ))
    })
}

/// The normal part named `name`, or a configuration error naming the allowed values.
pub fn normal_of(name: &str) -> PyResult<dem::Normal> {
    dem::Normal::from_name(name).ok_or_else(|| {
        let allowed: Vec<&str> = dem::Normal::ALL.iter().map(|n| n.name()).collect();
        config_error(format!(
            "argument `normal` = {name:?}: must be one of {}",
            allowed.join(", ")
        ))
    })
}
