//! The module's exception classes and the mapping of `dem::DemError` onto them.
//!
//! `HopperflowError(Exception)` is the base; `ConfigError` and `SnapshotError` are also
//! `ValueError`s and `UnstableError` is also a `RuntimeError`, so that callers can catch either
//! the project's or Python's usual class. The classes need two bases each, which
//! `create_exception!` cannot express, so they are made with `type(...)` once per interpreter.
//! Engine messages pass through unchanged.

use dem::DemError;
use pyo3::exceptions::{PyException, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};

/// The exception classes, created on first use.
pub struct Classes {
    pub base: Py<PyType>,
    pub config: Py<PyType>,
    pub unstable: Py<PyType>,
    pub snapshot: Py<PyType>,
}

static CLASSES: PyOnceLock<Classes> = PyOnceLock::new();

fn make_class(
    py: Python<'_>,
    name: &str,
    bases: Vec<Bound<'_, PyAny>>,
    doc: &str,
) -> PyResult<Py<PyType>> {
    let ns = PyDict::new(py);
    ns.set_item("__module__", "hopperflow")?;
    ns.set_item("__doc__", doc)?;
    let bases = PyTuple::new(py, bases)?;
    let t = py
        .get_type::<PyType>()
        .call1((name, bases, ns))?
        .cast_into::<PyType>()?;
    Ok(t.unbind())
}

pub fn classes(py: Python<'_>) -> PyResult<&'static Classes> {
    CLASSES.get_or_try_init(py, || {
        let base = make_class(
            py,
            "HopperflowError",
            vec![py.get_type::<PyException>().into_any()],
            "Base class of every error raised by hopperflow.",
        )?;
        let b = || base.bind(py).clone().into_any();
        let config = make_class(
            py,
            "ConfigError",
            vec![b(), py.get_type::<PyValueError>().into_any()],
            "A parameter, an array or a wall id is invalid (out of range, wrong shape or \
             length, duplicate grain id, periodic box too small, unknown wall).",
        )?;
        let unstable = make_class(
            py,
            "UnstableError",
            vec![b(), py.get_type::<PyRuntimeError>().into_any()],
            "The run became unphysical (excessive overlap, non-finite force) and stopped \
             before using that state; the message says where and what to change.",
        )?;
        let snapshot = make_class(
            py,
            "SnapshotError",
            vec![b(), py.get_type::<PyValueError>().into_any()],
            "A snapshot given to `Simulation.restore` is incomplete or inconsistent.",
        )?;
        Ok(Classes {
            base,
            config,
            unstable,
            snapshot,
        })
    })
}

fn raise(py: Python<'_>, pick: fn(&Classes) -> &Py<PyType>, msg: String) -> PyErr {
    match classes(py) {
        Ok(c) => PyErr::from_type(pick(c).bind(py).clone(), msg),
        Err(e) => e,
    }
}

/// A `ConfigError` with this message.
pub fn config_error(msg: impl Into<String>) -> PyErr {
    Python::attach(|py| raise(py, |c| &c.config, msg.into()))
}

/// A `SnapshotError` with this message.
pub fn snapshot_error(msg: impl Into<String>) -> PyErr {
    Python::attach(|py| raise(py, |c| &c.snapshot, msg.into()))
}

/// The Python exception for an engine error; the message is the engine's, unchanged.
pub fn to_py(e: DemError) -> PyErr {
    let msg = e.to_string();
    Python::attach(|py| match e {
        DemError::OutOfRange { .. }
        | DemError::Length { .. }
        | DemError::DuplicateId(_)
        | DemError::BoxTooSmall { .. }
        | DemError::TooFewLayers { .. }
        | DemError::NoSuchWall(_) => raise(py, |c| &c.config, msg),
        DemError::Split(_) => raise(py, |c| &c.base, msg),
        DemError::Unstable { .. } => raise(py, |c| &c.unstable, msg),
        DemError::BadSnapshot(_) => raise(py, |c| &c.snapshot, msg),
    })
}

/// `Result<T, DemError>` into `PyResult<T>`.
pub trait IntoPy<T> {
    fn py_err(self) -> PyResult<T>;
}

impl<T> IntoPy<T> for dem::Result<T> {
    fn py_err(self) -> PyResult<T> {
        self.map_err(to_py)
    }
}

/// Add the classes to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    let c = classes(py)?;
    m.add("HopperflowError", c.base.bind(py))?;
    m.add("ConfigError", c.config.bind(py))?;
    m.add("UnstableError", c.unstable.bind(py))?;
    m.add("SnapshotError", c.snapshot.bind(py))?;
    Ok(())
}
