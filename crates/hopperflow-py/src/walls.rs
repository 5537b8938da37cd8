//! Walls: the curvature names and wall descriptions as Python dicts.

use crate::arrays::out_1d;
use crate::errors::config_error;
use dem::{Curvature, Wall, WallMotion, WallShape, Waveform};
use numpy::ndarray::Array2;
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// The accepted curvature names, in the order messages list them.
pub const CURVATURES: [&str; 3] = ["flat", "hertz", "lammps"];

/// Parse a curvature name ("flat", "hertz" or "lammps"; case-insensitive).
pub fn parse_curvature(s: &str) -> PyResult<Curvature> {
    match s.to_ascii_lowercase().as_str() {
        "flat" => Ok(Curvature::Flat),
        "hertz" => Ok(Curvature::Hertz),
        "lammps" => Ok(Curvature::Lammps),
        _ => Err(config_error(format!(
            "curvature = {s:?} is not one of {}: 'flat' (R_eff = R_i), 'hertz' (the wall's \
             local curvature through Hertz' equivalent radius) or 'lammps' (LAMMPS' \
             wall/gran/region convention)",
            CURVATURES
                .iter()
                .map(|c| format!("'{c}'"))
                .collect::<Vec<_>>()
                .join(", ")
        ))),
    }
}

pub fn curvature_name(c: Curvature) -> &'static str {
    match c {
        Curvature::Flat => "flat",
        Curvature::Hertz => "hertz",
        Curvature::Lammps => "lammps",
    }
}

/// A wall as a dict: `id`, `kind` ("plane" or "revolution"), `mu`, `curvature`, and either
/// `point`, `normal` (plane) or `axis` (2,), `profile` (K, 2) of (r, z) points (revolution).
pub fn describe<'py>(py: Python<'py>, id: u64, w: &Wall) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("id", id)?;
    d.set_item("mu", w.mu)?;
    d.set_item("curvature", curvature_name(w.curvature))?;
    match &w.shape {
        WallShape::Plane { point, normal } => {
            d.set_item("kind", "plane")?;
            d.set_item("point", out_1d(py, point.to_vec()))?;
            d.set_item("normal", out_1d(py, normal.to_vec()))?;
        }
        WallShape::Revolution { axis, profile } => {
            d.set_item("kind", "revolution")?;
            d.set_item("axis", out_1d(py, axis.to_vec()))?;
            let flat: Vec<f64> = profile.iter().flat_map(|p| p.iter().copied()).collect();
            let arr = Array2::from_shape_vec((profile.len(), 2), flat).expect("shape");
            d.set_item("profile", arr.into_pyarray(py))?;
        }
    }
    Ok(d)
}

/// Parse a waveform name: "sin", or "one_minus_cos" / "lammps" (LAMMPS' wiggle).
pub fn parse_waveform(s: &str) -> PyResult<Waveform> {
    match s.to_ascii_lowercase().as_str() {
        "sin" => Ok(Waveform::Sin),
        "one_minus_cos" | "lammps" => Ok(Waveform::OneMinusCos),
        _ => Err(config_error(format!(
            "waveform = {s:?} is not one of 'sin' (A sin(omega t)) or 'one_minus_cos' \
             (A - A cos(omega t), LAMMPS' wiggle; also 'lammps')"
        ))),
    }
}

pub fn waveform_name(w: Waveform) -> &'static str {
    match w {
        Waveform::Sin => "sin",
        Waveform::OneMinusCos => "one_minus_cos",
    }
}

/// A wall's motion as a dict: `wall`, `direction`, `amplitude`, `period`, `start`,
/// `waveform`.
pub fn describe_motion<'py>(
    py: Python<'py>,
    id: u64,
    m: &WallMotion,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("wall", id)?;
    d.set_item("direction", out_1d(py, m.direction.to_vec()))?;
    d.set_item("amplitude", m.amplitude)?;
    d.set_item("period", m.period)?;
    d.set_item("start", m.start)?;
    d.set_item("waveform", waveform_name(m.waveform))?;
    Ok(d)
}

/// The ids named by a `wall` argument: an id, a sequence of ids, or None (every wall);
/// ConfigError for an id that is not a wall.
pub fn ids_of(sim: &dem::Simulation, wall: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<u64>> {
    let present: Vec<u64> = sim.walls().iter().map(|w| w.0).collect();
    let ids: Vec<u64> = match wall {
        None => present.clone(),
        Some(w) if w.is_none() => present.clone(),
        Some(w) => match w.extract::<u64>() {
            Ok(id) => vec![id],
            Err(_) => w.extract::<Vec<u64>>().map_err(|_| {
                config_error(format!(
                    "argument `wall` must be a wall id, a sequence of ids or None, got {w}"
                ))
            })?,
        },
    };
    if let Some(id) = ids.iter().find(|id| !present.contains(id)) {
        return Err(config_error(format!(
            "argument `wall`: {id} is not a wall id (present: {present:?})"
        )));
    }
    Ok(ids)
}

/// The (x, y) of a wall's axis from an optional pair (the z axis through the origin when absent).
pub(crate) fn axis_of(axis: Option<&Bound<'_, PyAny>>) -> PyResult<[f64; 2]> {
    match axis {
        Some(a) => crate::arrays::vec2(a, "argument `axis`").map_err(config_error),
        None => Ok([0.0, 0.0]),
    }
}
