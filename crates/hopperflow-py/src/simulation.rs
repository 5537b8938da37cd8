//! `hopperflow._core.Simulation`: a thin wrapper of `dem::Simulation`.
//!
//! Arrays cross the boundary as new numpy arrays ordered by grain id (the engine's memory
//! order is an implementation detail), except in `snapshot()`, which keeps memory order so that
//! a restored run is bitwise identical.

use crate::arrays::{self, out_1d, out_i32x3s, out_vec3s, Rows};
use crate::errors::{config_error, IntoPy};
use crate::settings::{law_dict, normal_of, wall_slip_of};
use crate::{contacts, settings, snapshot, walls};
use dem::vec3::V3;
use dem::{LawParams, Particles, Settings, SimBox, Wall};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Steps run with the GIL released between two checks for Ctrl-C (invisible otherwise:
/// the engine's `run(a); run(b)` is bitwise `run(a + b)`).
const CHUNK: u64 = 1000;

/// Names accepted by `Simulation.get`.
const GET_NAMES: [&str; 13] = [
    "id",
    "x",
    "v",
    "omega",
    "force",
    "torque",
    "radius",
    "mass",
    "image",
    "x_unwrapped",
    "passes",
    "collisions",
    "last_collision",
];

fn cfg<T>(r: Result<T, String>) -> PyResult<T> {
    r.map_err(config_error)
}

fn arg(name: &str) -> String {
    format!("argument `{name}`")
}

fn gather<T: Copy>(v: &[T], order: &[usize]) -> Vec<T> {
    order.iter().map(|&k| v[k]).collect()
}

/// Frictional spheres under gravity, with walls and optional periodic axes.
#[pyclass(module = "hopperflow._core", name = "Simulation")]
pub struct PySimulation {
    inner: dem::Simulation,
    /// Split across MPI processes (see `split`): this process's rank and their number.
    split: Option<(usize, usize)>,
}

impl PySimulation {
    fn add(&mut self, w: dem::Result<Wall>) -> PyResult<u64> {
        let w = w.py_err()?;
        self.inner.add_wall(w).py_err()
    }

    fn order(&self) -> Vec<usize> {
        self.inner.particles().order_by_id()
    }

    /// Read an (N, 3) array given in id order into memory order.
    fn by_id_to_memory(&self, obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<V3>> {
        let n = self.inner.particles().len();
        let rows = cfg(arrays::vec3s(
            obj,
            &arg(name),
            Rows::Exactly(n, "N = sim.n"),
        ))?;
        let mut out = vec![[0.0; 3]; n];
        for (r, &k) in self.order().iter().enumerate() {
            out[k] = rows[r];
        }
        Ok(out)
    }
}

#[pymethods]
impl PySimulation {
    #[new]
    #[pyo3(signature = (
        ids, x, v, omega, radius, mass, box_lo, box_hi, periodic, *,
        kn, kt, gamma_n, gamma_t, mu, normal = "hertz",
        rolling_k = None, rolling_gamma = None, mu_roll = None, wall_slip = "spec",
        dt = 1e-4, skin = 0.2, gravity = None, max_overlap = 0.25, threads = 0,
        reflect_top = false
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        ids: &Bound<'_, PyAny>,
        x: &Bound<'_, PyAny>,
        v: &Bound<'_, PyAny>,
        omega: &Bound<'_, PyAny>,
        radius: &Bound<'_, PyAny>,
        mass: &Bound<'_, PyAny>,
        box_lo: &Bound<'_, PyAny>,
        box_hi: &Bound<'_, PyAny>,
        periodic: &Bound<'_, PyAny>,
        kn: f64,
        kt: f64,
        gamma_n: f64,
        gamma_t: f64,
        mu: f64,
        normal: &str,
        rolling_k: Option<f64>,
        rolling_gamma: Option<f64>,
        mu_roll: Option<f64>,
        wall_slip: &str,
        dt: f64,
        skin: f64,
        gravity: Option<&Bound<'_, PyAny>>,
        max_overlap: f64,
        threads: usize,
        reflect_top: bool,
    ) -> PyResult<Self> {
        let ids = cfg(arrays::u64s(ids, &arg("ids"), Rows::Any))?;
        let n = ids.len();
        let rows = Rows::Exactly(n, "N = len(ids)");
        let x = cfg(arrays::vec3s(x, &arg("x"), rows))?;
        let v = cfg(arrays::vec3s(v, &arg("v"), rows))?;
        let omega = cfg(arrays::vec3s(omega, &arg("omega"), rows))?;
        let radius = cfg(arrays::f64s(radius, &arg("radius"), rows))?;
        let mass = cfg(arrays::f64s(mass, &arg("mass"), rows))?;
        let lo = cfg(arrays::vec3(box_lo, &arg("box_lo")))?;
        let hi = cfg(arrays::vec3(box_hi, &arg("box_hi")))?;
        let per = cfg(arrays::bools(
            periodic,
            &arg("periodic"),
            Rows::Exactly(3, "N = 3 axes"),
        ))?;
        let gravity = match gravity {
            Some(g) => cfg(arrays::vec3(g, &arg("gravity")))?,
            None => [0.0, 0.0, -1.0],
        };
        let particles = Particles::new(ids, x, v, omega, radius, mass).py_err()?;
        let sbox = SimBox::new(lo, hi, [per[0], per[1], per[2]]).py_err()?;
        let law = LawParams {
            kn,
            kt,
            gamma_n,
            gamma_t,
            mu,
            normal: normal_of(normal)?,
            rolling: match rolling_k {
                None => dem::Rolling::None,
                Some(k) => dem::Rolling::Sds {
                    k,
                    gamma: rolling_gamma.unwrap_or(0.0),
                    mu: mu_roll.unwrap_or(0.0),
                },
            },
            wall_slip: wall_slip_of(wall_slip)?,
        };
        let settings = Settings {
            dt,
            skin,
            gravity,
            max_overlap,
            threads,
        };
        let mut inner = dem::Simulation::new(particles, sbox, law, settings).py_err()?;
        inner.set_reflect_top(reflect_top);
        Ok(Self { inner, split: None })
    }

    fn __repr__(&self) -> String {
        format!(
            "Simulation(n={}, step={}, time={}, walls={}, threads={})",
            self.inner.particles().len(),
            self.inner.step_count(),
            self.inner.time(),
            self.inner.walls().len(),
            self.inner.threads()
        )
    }

    // ---- walls ---------------------------------------------------------------------------

    /// Add an infinite plane through `point`; grains live on the side `normal` points to.
    /// Returns the wall id.
    fn add_plane(
        &mut self,
        point: &Bound<'_, PyAny>,
        normal: &Bound<'_, PyAny>,
        mu: f64,
    ) -> PyResult<u64> {
        let p = cfg(arrays::vec3(point, &arg("point")))?;
        let nrm = cfg(arrays::vec3(normal, &arg("normal")))?;
        self.add(Wall::plane(p, nrm, mu))
    }

    /// Add the inside of a vertical cylinder (open ends). Returns the wall id.
    #[pyo3(signature = (radius, z_lo, z_hi, mu, curvature = "hertz", axis = None))]
    fn add_cylinder(
        &mut self,
        radius: f64,
        z_lo: f64,
        z_hi: f64,
        mu: f64,
        curvature: &str,
        axis: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<u64> {
        let c = walls::parse_curvature(curvature)?;
        let a = walls::axis_of(axis)?;
        self.add(Wall::cylinder(a, radius, z_lo, z_hi, mu, c))
    }

    /// Add the inside of a vertical cone, radius `r_lo` at `z_lo` to `r_hi` at `z_hi`.
    #[pyo3(signature = (r_lo, r_hi, z_lo, z_hi, mu, curvature = "hertz", axis = None))]
    #[allow(clippy::too_many_arguments)]
    fn add_cone(
        &mut self,
        r_lo: f64,
        r_hi: f64,
        z_lo: f64,
        z_hi: f64,
        mu: f64,
        curvature: &str,
        axis: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<u64> {
        let c = walls::parse_curvature(curvature)?;
        let a = walls::axis_of(axis)?;
        self.add(Wall::cone(a, r_lo, r_hi, z_lo, z_hi, mu, c))
    }

    /// Add the paper's hopper: a cone from the aperture radius `r_f` at `z0` to `radius` at
    /// `z0 + z_f`, under a cylinder of `radius` up to `z_top`.
    #[pyo3(signature = (radius, r_f, z0, z_f, z_top, mu, curvature = "hertz", axis = None))]
    #[allow(clippy::too_many_arguments)]
    fn add_hopper(
        &mut self,
        radius: f64,
        r_f: f64,
        z0: f64,
        z_f: f64,
        z_top: f64,
        mu: f64,
        curvature: &str,
        axis: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<u64> {
        let c = walls::parse_curvature(curvature)?;
        let a = walls::axis_of(axis)?;
        self.add(Wall::hopper(a, radius, r_f, z0, z_f, z_top, mu, c))
    }

    /// Add a surface of revolution with a polyline profile of (r, z) points (z increasing).
    #[pyo3(signature = (profile, mu, curvature = "hertz", axis = None))]
    fn add_revolution(
        &mut self,
        profile: &Bound<'_, PyAny>,
        mu: f64,
        curvature: &str,
        axis: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<u64> {
        let c = walls::parse_curvature(curvature)?;
        let a = walls::axis_of(axis)?;
        let py = profile.py();
        let arr = py
            .import("numpy")?
            .call_method1("asarray", (profile, "float64"))
            .map_err(|e| config_error(format!("argument `profile`: {e}")))?;
        let shape: Vec<usize> = arr.getattr("shape")?.extract()?;
        if shape.len() != 2 || shape[1] != 2 {
            return Err(config_error(format!(
                "argument `profile` must have shape (K, 2) of (r, z) points, got shape {shape:?}"
            )));
        }
        let pts: Vec<[f64; 2]> = arr.call_method0("tolist")?.extract()?;
        self.add(Wall::revolution(a, pts, mu, c))
    }

    /// Remove a wall by id (ConfigError if there is none).
    fn remove_wall(&mut self, id: u64) -> PyResult<()> {
        self.inner.remove_wall(id).py_err()
    }

    /// Move walls: a sinusoidal translation along `direction` (normalised) of `amplitude`
    /// and `period`, from time `start` (default: now). `waveform` "sin": A sin(omega (t -
    /// start)); "one_minus_cos" (or "lammps"): A - A cos(omega (t - start)), LAMMPS' `fix
    /// wall/gran ... wiggle`, starting at rest. `wall`: a wall id, a sequence of ids, or
    /// None for every wall. The contact law takes the grains' velocity relative to the
    /// wall. ConfigError for a bad parameter (naming it) or an unknown wall id.
    #[pyo3(signature = (wall, amplitude, period, direction = None, start = None, waveform = "sin"))]
    fn set_wall_motion(
        &mut self,
        wall: Option<&Bound<'_, PyAny>>,
        amplitude: f64,
        period: f64,
        direction: Option<&Bound<'_, PyAny>>,
        start: Option<f64>,
        waveform: &str,
    ) -> PyResult<()> {
        let dir = match direction {
            Some(d) => cfg(arrays::vec3(d, &arg("direction")))?,
            None => [0.0, 0.0, 1.0],
        };
        let wf = walls::parse_waveform(waveform)?;
        let t0 = start.unwrap_or_else(|| self.inner.time());
        let m = dem::WallMotion::sinusoid(dir, amplitude, period, t0, wf).py_err()?;
        for id in walls::ids_of(&self.inner, wall)? {
            self.inner.set_wall_motion(id, Some(m)).py_err()?;
        }
        Ok(())
    }

    /// Stop walls (a wall id, a sequence of ids, or None for every wall): they return to
    /// their base position. (A "sin" motion is back there after whole periods, a
    /// "one_minus_cos" one at rest there too.)
    #[pyo3(signature = (wall = None))]
    fn clear_wall_motion(&mut self, wall: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        for id in walls::ids_of(&self.inner, wall)? {
            self.inner.set_wall_motion(id, None).py_err()?;
        }
        Ok(())
    }

    /// The motions of the walls that move, as dicts: `wall` (id), `direction` (3,),
    /// `amplitude`, `period`, `start`, `waveform` ("sin" or "one_minus_cos").
    fn wall_motions<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.inner
            .wall_motions()
            .iter()
            .map(|(id, m)| walls::describe_motion(py, *id, m))
            .collect()
    }

    /// Where the walls stand now (as `walls()`, with moving walls translated) and their
    /// velocities (W, 3).
    fn walls_now<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(Vec<Bound<'py, PyDict>>, Bound<'py, PyAny>)> {
        let (w, v) = self.inner.walls_now();
        let d = w
            .iter()
            .map(|(id, w)| walls::describe(py, *id, w))
            .collect::<PyResult<Vec<_>>>()?;
        Ok((d, arrays::out_vec3s(py, &v)))
    }

    /// The walls present, as dicts (id, kind, mu, curvature, and point/normal or
    /// axis/profile).
    fn walls<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.inner
            .walls()
            .iter()
            .map(|(id, w)| walls::describe(py, *id, w))
            .collect()
    }

    /// The ids of the walls present.
    #[getter]
    fn wall_ids(&self) -> Vec<u64> {
        self.inner.walls().iter().map(|w| w.0).collect()
    }

    // ---- running -------------------------------------------------------------------------

    /// Advance `nsteps` timesteps, with the GIL released; Ctrl-C is honoured every 1000
    /// steps (the state is then consistent, at a step boundary).
    ///
    /// Split across processes, every process holds the whole state again at the end
    /// (`unsplit`), so that every other method sees what one process would.
    fn run(&mut self, py: Python<'_>, nsteps: u64) -> PyResult<()> {
        let split = self.split.is_some();
        let sim = &mut self.inner;
        let mut left = nsteps;
        loop {
            let k = left.min(CHUNK);
            py.detach(|| sim.run(k)).py_err()?;
            left -= k;
            if left == 0 {
                break;
            }
            py.check_signals()?;
        }
        if split {
            py.detach(|| sim.unsplit()).py_err()?;
        }
        Ok(())
    }

    /// Split the box into slabs along z across the MPI processes of this job (`mpirun`):
    /// every process must have built the same simulation and call this (MPI is initialised
    /// at the first call). Results are bitwise those of one process; between runs every
    /// process holds the whole state. Needs an extension built with the cargo feature
    /// `mpi` (else `RuntimeError`: "this build has no MPI: ...").
    fn split_across_processes(&mut self) -> PyResult<()> {
        if self.split.is_none() {
            let s = crate::split::split(&mut self.inner)
                .map_err(pyo3::exceptions::PyRuntimeError::new_err)?;
            self.split = Some(s);
        }
        Ok(())
    }

    /// This process's rank among those the simulation is split across (0 if not split).
    #[getter]
    fn rank(&self) -> usize {
        self.split.map_or(0, |s| s.0)
    }

    /// The number of processes the simulation is split across (1 if not split).
    #[getter]
    fn size(&self) -> usize {
        self.split.map_or(1, |s| s.1)
    }

    #[getter]
    fn step(&self) -> u64 {
        self.inner.step_count()
    }

    #[getter]
    fn time(&self) -> f64 {
        self.inner.time()
    }

    #[getter]
    fn dt(&self) -> f64 {
        self.inner.settings().dt
    }

    #[setter]
    fn set_dt(&mut self, dt: f64) -> PyResult<()> {
        self.inner.set_dt(dt).py_err()
    }

    #[getter]
    fn n(&self) -> usize {
        self.inner.particles().len()
    }

    #[getter]
    fn n_builds(&self) -> u64 {
        self.inner.n_builds()
    }

    #[getter]
    fn threads(&self) -> usize {
        self.inner.threads()
    }

    #[getter]
    fn skin(&self) -> f64 {
        self.inner.settings().skin
    }

    #[getter]
    fn max_overlap(&self) -> f64 {
        self.inner.settings().max_overlap
    }

    #[getter]
    fn reflect_top(&self) -> bool {
        self.inner.reflect_top()
    }

    fn set_reflect_top(&mut self, on: bool) {
        self.inner.set_reflect_top(on);
    }

    #[getter]
    fn gravity(&self) -> (f64, f64, f64) {
        let g = self.inner.settings().gravity;
        (g[0], g[1], g[2])
    }

    fn set_gravity(&mut self, g: &Bound<'_, PyAny>) -> PyResult<()> {
        let g = cfg(arrays::vec3(g, &arg("g")))?;
        self.inner.set_gravity(g).py_err()
    }

    #[getter]
    fn box_lo(&self) -> (f64, f64, f64) {
        let b = self.inner.sim_box().lo;
        (b[0], b[1], b[2])
    }

    #[getter]
    fn box_hi(&self) -> (f64, f64, f64) {
        let b = self.inner.sim_box().hi;
        (b[0], b[1], b[2])
    }

    #[getter]
    fn periodic(&self) -> (bool, bool, bool) {
        let p = self.inner.sim_box().periodic;
        (p[0], p[1], p[2])
    }

    /// Wall-clock seconds spent in each part of the step since the simulation was made, as
    /// LAMMPS' timing breakdown (integrate, neighbor, pairs, gather, walls; force_idle is
    /// the threads' idle thread-seconds in the force phase), and the counts steps, builds,
    /// candidate_builds. For profiling: never affects results.
    #[getter]
    fn timings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        settings::timings_dict(py, &self.inner.timings())
    }

    /// The contact law (LAMMPS' parameterisation) as a dict kn, kt, gamma_n, gamma_t, mu,
    /// normal ("hertz" or "hooke"), rolling_k, rolling_gamma, mu_roll (None without rolling
    /// resistance).
    #[getter]
    fn law<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        law_dict(py, self.inner.law())
    }

    /// Replace the law; `normal` None keeps the present normal part (rolling resistance and
    /// the wall-slip rule are kept as they are).
    #[pyo3(signature = (kn, kt, gamma_n, gamma_t, mu, normal = None))]
    fn set_law(
        &mut self,
        kn: f64,
        kt: f64,
        gamma_n: f64,
        gamma_t: f64,
        mu: f64,
        normal: Option<&str>,
    ) -> PyResult<()> {
        let normal = match normal {
            Some(n) => normal_of(n)?,
            None => self.inner.law().normal,
        };
        self.inner
            .set_law(LawParams {
                kn,
                kt,
                gamma_n,
                gamma_t,
                mu,
                normal,
                rolling: self.inner.law().rolling,
                wall_slip: self.inner.law().wall_slip,
            })
            .py_err()
    }

    // ---- state ---------------------------------------------------------------------------

    /// A new array of a per-grain quantity, ordered by grain id.
    fn get<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        let p = self.inner.particles();
        let o = self.order();
        Ok(match name {
            "id" => out_1d(py, gather(&p.id, &o)),
            "x" => out_vec3s(py, &gather(&p.x, &o)),
            "v" => out_vec3s(py, &gather(&p.v, &o)),
            "omega" => out_vec3s(py, &gather(&p.omega, &o)),
            "force" => out_vec3s(py, &gather(&p.force, &o)),
            "torque" => out_vec3s(py, &gather(&p.torque, &o)),
            "radius" => out_1d(py, gather(&p.radius, &o)),
            "mass" => out_1d(py, gather(&p.mass, &o)),
            "image" => out_i32x3s(py, &gather(&p.image, &o)),
            "passes" => out_1d(py, gather(&p.passes, &o)),
            "collisions" => out_1d(py, gather(&p.collisions, &o)),
            "last_collision" => out_1d(py, gather(&p.last_collision, &o)),
            "x_unwrapped" => {
                let b = self.inner.sim_box();
                let u: Vec<V3> = o.iter().map(|&k| b.unwrap(p.x[k], p.image[k])).collect();
                out_vec3s(py, &u)
            }
            _ => {
                return Err(config_error(format!(
                    "get({name:?}): unknown quantity; one of {}",
                    GET_NAMES.join(", ")
                )))
            }
        })
    }

    /// Overwrite positions, velocities, angular velocities and/or periodic image counters,
    /// given as (N, 3) arrays ordered by grain id. Forces are recomputed (without advancing
    /// the tangential history) at the next `run`.
    #[pyo3(signature = (x = None, v = None, omega = None, image = None))]
    fn set_state(
        &mut self,
        x: Option<&Bound<'_, PyAny>>,
        v: Option<&Bound<'_, PyAny>>,
        omega: Option<&Bound<'_, PyAny>>,
        image: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        // Read and validate everything before changing anything.
        let x = x.map(|a| self.by_id_to_memory(a, "x")).transpose()?;
        let v = v.map(|a| self.by_id_to_memory(a, "v")).transpose()?;
        let omega = omega
            .map(|a| self.by_id_to_memory(a, "omega"))
            .transpose()?;
        let image = match image {
            Some(a) => {
                let n = self.inner.particles().len();
                let rows = cfg(arrays::i32x3s(
                    a,
                    &arg("image"),
                    Rows::Exactly(n, "N = sim.n"),
                ))?;
                let mut out = vec![[0; 3]; n];
                for (r, &k) in self.order().iter().enumerate() {
                    out[k] = rows[r];
                }
                Some(out)
            }
            None => None,
        };
        for (name, a) in [("x", &x), ("v", &v), ("omega", &omega)] {
            if let Some(a) = a {
                if let Some(r) = a.iter().position(|q| !dem::vec3::is_finite(*q)) {
                    return Err(config_error(format!(
                        "argument `{name}` has a non-finite entry in row {r}"
                    )));
                }
            }
        }
        if x.is_none() && v.is_none() && omega.is_none() && image.is_none() {
            return Ok(());
        }
        let p = self.inner.particles_mut();
        if let Some(a) = x {
            p.x = a;
        }
        if let Some(a) = v {
            p.v = a;
        }
        if let Some(a) = omega {
            p.omega = a;
        }
        if let Some(a) = image {
            p.image = a;
        }
        Ok(())
    }

    // ---- diagnostics ---------------------------------------------------------------------

    /// Pair-only force and torque on each grain from the last force evaluation, ordered by id.
    fn pair_forces<'py>(&self, py: Python<'py>) -> (Bound<'py, PyAny>, Bound<'py, PyAny>) {
        let (f, t) = self.inner.pair_forces();
        let o = self.order();
        (
            out_vec3s(py, &gather(&f, &o)),
            out_vec3s(py, &gather(&t, &o)),
        )
    }

    /// The grain-grain contacts of the last force evaluation: id_i, id_j, normal (from j to
    /// i), overlap, fnorm (on i along normal), ft (tangential force on i), position.
    fn contacts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        contacts::pairs(py, &self.inner.contacts())
    }

    /// The grain-wall contacts of the last force evaluation: id, wall, facet, overlap,
    /// fnorm, f (total force on the grain).
    fn wall_contacts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        contacts::walls(py, &self.inner.wall_contacts())
    }

    /// Translational plus rotational kinetic energy of all grains.
    fn kinetic_energy(&self) -> f64 {
        self.inner.particles().kinetic_energy()
    }

    /// Elastic energy stored in the contacts of the last force evaluation.
    fn elastic_energy(&self) -> f64 {
        self.inner.elastic_energy()
    }

    /// The knobs for tests and tuning (results do not depend on them; see `set_tuning`), as
    /// a dict.
    #[getter]
    fn tuning<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        settings::tuning_dict(py, self.inner.tuning())
    }

    /// Change knobs for tests and tuning; those not given keep their values.
    /// `sort_grains`: re-order grains by cell at each neighbor build (default on; results
    /// differ in the last bits between the two); `min_grains_per_thread`: below this many
    /// grains per thread `run` uses one thread (default 4000; 0: always all); the others as
    /// in the engine's `Tuning` (none changes results beyond the last bits); `cpu_path`:
    /// "avx512", "avx2" or "scalar" runs that path, "auto" times them again (the
    /// default: the fastest of the first steps is kept; results are bitwise the same).
    #[pyo3(signature = (*, vector_overlap = None, candidate_margin = None, block_grains = None,
                        fused_combine = None, sort_grains = None, min_grains_per_thread = None,
                        cpu_path = None))]
    #[allow(clippy::too_many_arguments)]
    fn set_tuning(
        &mut self,
        vector_overlap: Option<bool>,
        candidate_margin: Option<f64>,
        block_grains: Option<usize>,
        fused_combine: Option<bool>,
        sort_grains: Option<bool>,
        min_grains_per_thread: Option<usize>,
        cpu_path: Option<&str>,
    ) -> PyResult<()> {
        let path = cpu_path.map(settings::cpu_path_of).transpose()?;
        self.inner
            .tune(|t| {
                t.vector_overlap = vector_overlap.unwrap_or(t.vector_overlap);
                t.candidate_margin = candidate_margin.unwrap_or(t.candidate_margin);
                t.block_grains = block_grains.unwrap_or(t.block_grains);
                t.fused_combine = fused_combine.unwrap_or(t.fused_combine);
                t.sort_grains = sort_grains.unwrap_or(t.sort_grains);
                t.min_grains_per_thread = min_grains_per_thread.unwrap_or(t.min_grains_per_thread);
                t.cpu_path = path.unwrap_or(t.cpu_path);
            })
            .py_err()
    }

    /// Count grains crossing the plane z = `z` downwards (None: off): per grain in
    /// `get("passes")`, in total in `n_passed`.
    #[pyo3(signature = (z = None))]
    fn set_flow_plane(&mut self, z: Option<f64>) -> PyResult<()> {
        self.inner.set_flow_plane(z).py_err()
    }

    /// The flow plane's height, or None.
    #[getter]
    fn flow_plane(&self) -> Option<f64> {
        self.inner.flow_plane()
    }

    /// Downward crossings of the flow plane since the start of the run.
    #[getter]
    fn n_passed(&self) -> u64 {
        self.inner.n_passed()
    }

    /// Zero every grain's collision count and forget the last collision times.
    fn reset_collision_counters(&mut self) {
        self.inner.reset_collision_counters();
    }

    /// Record the time between successive collisions of each grain (drain with
    /// `take_intervals`).
    fn set_record_intervals(&mut self, on: bool) {
        self.inner.set_record_intervals(on);
    }

    /// Collision intervals since the last call: id, steps (between the starts of two
    /// successive collisions of the grain), step (when the later one began).
    fn take_intervals<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let iv = self.inner.take_intervals();
        let d = PyDict::new(py);
        d.set_item("id", out_1d(py, iv.iter().map(|c| c.id).collect()))?;
        d.set_item("steps", out_1d(py, iv.iter().map(|c| c.steps).collect()))?;
        d.set_item("step", out_1d(py, iv.iter().map(|c| c.step).collect()))?;
        Ok(d)
    }

    /// Record every contact that ends (drain with `take_ended`).
    fn set_record_ended(&mut self, on: bool) {
        self.inner.set_record_ended(on);
    }

    /// The contacts that ended since the last call: id, partner, is_wall, impulse,
    /// start_step, end_step, position.
    fn take_ended<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let e = self.inner.take_ended();
        contacts::ended(py, &e)
    }

    // ---- checkpoints ---------------------------------------------------------------------

    /// Everything needed to continue this run exactly, as a dict of numpy arrays and scalars
    /// (grains in memory order), with the walls, the law and the settings (not the box or
    /// the thread count).
    fn snapshot<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        snapshot::to_dict(py, &self.inner.snapshot())
    }

    /// Continue exactly from `snapshot()`'s dict: grains, contact memory, walls, law and
    /// settings become the snapshot's (the box must be the same).
    fn restore(&mut self, py: Python<'_>, snapshot: &Bound<'_, PyAny>) -> PyResult<()> {
        let d = match snapshot.cast::<PyDict>() {
            Ok(d) => d.clone(),
            Err(_) => py
                .get_type::<PyDict>()
                .call1((snapshot,))
                .and_then(|d| Ok(d.cast_into::<PyDict>()?))
                .map_err(|e| {
                    crate::errors::snapshot_error(format!(
                        "snapshot must be a mapping of names to arrays: {e}"
                    ))
                })?,
        };
        let s = snapshot::from_dict(&d)?;
        let sim = &mut self.inner;
        py.detach(|| sim.restore(s)).py_err()
    }
}
