//! `dem::Snapshot` as a dict of numpy arrays and back.
//!
//! Keys (N grains in memory order, K pair records, W wall records):
//! - `version` (int, 1), `step` (int), `time` (float), `needs_setup`, `force_rebuild` (bool);
//! - grains: `id` (N,) uint64, `x`, `v`, `omega`, `force`, `torque` (N, 3) float64,
//!   `radius`, `mass` (N,) float64, `image` (N, 3) int32;
//! - `x_ref` (N or 0, 3): positions at the last neighbor build;
//! - pair records: `pair_id_a`, `pair_id_b` (K,) uint64 (id_a < id_b), `pair_s` (K, 3) (the
//!   tangential displacement, oriented for id_a), `pair_impulse` (K,), `pair_start_step`
//!   (K,) uint64, `pair_touching` (K,) bool, `pair_roll` (K, 3) (the rolling history, only
//!   with rolling resistance; absent means zero);
//! - wall records: `wall_grain` (W,) uint64, `wall_wall` (W,) uint64, `wall_facet` (W,)
//!   uint32, `wall_s` (W, 3), `wall_impulse`, `wall_start_step`, `wall_touching`, `wall_roll` (as `pair_roll`);
//! - walls present: `walldef_id` (W',) uint64, `walldef_kind` (0 plane, 1 revolution),
//!   `walldef_curvature` (0 flat, 1 hertz, 2 lammps) uint8, `walldef_mu` float64,
//!   `walldef_params` (flat float64; plane: point, normal; revolution: axis x, y, then the
//!   (r, z) profile) with `walldef_offsets` (W'+1,) uint64 into it; `next_wall_id`;
//!   `wall_ids` (the ids, for information);
//! - walls that move (M motions): `wallmotion_id` (M,) uint64, `wallmotion_waveform` (M,)
//!   (0 sin, 1 one-minus-cos), `wallmotion_params` (6 M,) float64 (per motion: direction x,
//!   y, z, amplitude, period, start); `wall_build_time` (float: the time of the walls'
//!   positions at the last neighbor build). Absent (snapshots without moving walls): none
//!   move;
//! - law: `law_kn`, `law_kt`, `law_gamma_n`, `law_gamma_t`, `law_mu`, `law_normal` (int,
//!   0 hertz, 1 hooke; absent means hertz), `law_rolling_k`, `law_rolling_gamma`,
//!   `law_mu_roll` (k = 0 or absent: no rolling resistance), `law_wall_slip` (int, 0 spec,
//!   1 lammps; absent means spec); settings: `dt`,
//!   `skin`, `gravity` (3,), `max_overlap` (the thread count is not stored);
//! - measurement counters: `passes`, `collisions` (N,) uint32, `last_collision` (N,) uint64,
//!   `flow_plane` (float, NaN for none), `n_passed`;
//! - `reflect_top` (bool: the box's top reflects the grains moving up; absent means false).

use crate::arrays::{
    bools, f64s, i32x3s, item, out_1d, out_bools, out_i32x3s, out_vec3s, u64s, vec3s, Rows,
};
use crate::errors::snapshot_error;
use dem::{ContactHist, PairRecord, Particles, Snapshot, WallRecord};
use pyo3::prelude::*;
use pyo3::types::PyDict;

pub const VERSION: u64 = 2;

pub fn to_dict<'py>(py: Python<'py>, s: &Snapshot) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let p = &s.particles;
    d.set_item("version", VERSION)?;
    d.set_item("step", s.step)?;
    d.set_item("time", s.time)?;
    d.set_item("needs_setup", s.needs_setup)?;
    d.set_item("force_rebuild", s.force_rebuild)?;
    d.set_item("id", out_1d(py, p.id.clone()))?;
    d.set_item("x", out_vec3s(py, &p.x))?;
    d.set_item("v", out_vec3s(py, &p.v))?;
    d.set_item("omega", out_vec3s(py, &p.omega))?;
    d.set_item("force", out_vec3s(py, &p.force))?;
    d.set_item("torque", out_vec3s(py, &p.torque))?;
    d.set_item("radius", out_1d(py, p.radius.clone()))?;
    d.set_item("mass", out_1d(py, p.mass.clone()))?;
    d.set_item("image", out_i32x3s(py, &p.image))?;
    d.set_item("x_ref", out_vec3s(py, &s.x_ref))?;

    let pr = &s.pairs;
    d.set_item("pair_id_a", out_1d(py, pr.iter().map(|r| r.id_a).collect()))?;
    d.set_item("pair_id_b", out_1d(py, pr.iter().map(|r| r.id_b).collect()))?;
    let ps: Vec<_> = pr.iter().map(|r| r.hist.s).collect();
    d.set_item("pair_s", out_vec3s(py, &ps))?;
    // The rolling histories only where the law has rolling resistance (absent: zero).
    let rolling = !matches!(s.law.rolling, dem::Rolling::None);
    if rolling {
        let proll: Vec<_> = pr.iter().map(|r| r.hist.roll).collect();
        d.set_item("pair_roll", out_vec3s(py, &proll))?;
    }
    d.set_item(
        "pair_impulse",
        out_1d(py, pr.iter().map(|r| r.hist.impulse).collect()),
    )?;
    d.set_item(
        "pair_start_step",
        out_1d(py, pr.iter().map(|r| r.hist.start_step).collect()),
    )?;
    d.set_item(
        "pair_touching",
        out_bools(py, pr.iter().map(|r| r.hist.touching).collect()),
    )?;

    let wr = &s.walls;
    d.set_item("wall_grain", out_1d(py, wr.iter().map(|r| r.id).collect()))?;
    d.set_item("wall_wall", out_1d(py, wr.iter().map(|r| r.wall).collect()))?;
    d.set_item(
        "wall_facet",
        out_1d(py, wr.iter().map(|r| r.facet).collect()),
    )?;
    let ws: Vec<_> = wr.iter().map(|r| r.hist.s).collect();
    d.set_item("wall_s", out_vec3s(py, &ws))?;
    if rolling {
        let wroll: Vec<_> = s.walls.iter().map(|r| r.hist.roll).collect();
        d.set_item("wall_roll", out_vec3s(py, &wroll))?;
    }
    d.set_item(
        "wall_impulse",
        out_1d(py, wr.iter().map(|r| r.hist.impulse).collect()),
    )?;
    d.set_item(
        "wall_start_step",
        out_1d(py, wr.iter().map(|r| r.hist.start_step).collect()),
    )?;
    d.set_item(
        "wall_touching",
        out_bools(py, wr.iter().map(|r| r.hist.touching).collect()),
    )?;
    d.set_item("passes", out_1d(py, p.passes.clone()))?;
    d.set_item("collisions", out_1d(py, p.collisions.clone()))?;
    d.set_item("last_collision", out_1d(py, p.last_collision.clone()))?;

    let mut ids = Vec::new();
    let mut kinds = Vec::new();
    let mut curv = Vec::new();
    let mut mus = Vec::new();
    let mut params = Vec::new();
    let mut offsets = vec![0u64];
    for (id, w) in &s.wall_defs {
        let (k, c, mu, p) = w.encode();
        ids.push(*id);
        kinds.push(k);
        curv.push(c);
        mus.push(mu);
        params.extend_from_slice(&p);
        offsets.push(params.len() as u64);
    }
    d.set_item("wall_ids", out_1d(py, ids.clone()))?;
    d.set_item("walldef_id", out_1d(py, ids))?;
    d.set_item("walldef_kind", out_1d(py, kinds))?;
    d.set_item("walldef_curvature", out_1d(py, curv))?;
    d.set_item("walldef_mu", out_1d(py, mus))?;
    d.set_item("walldef_params", out_1d(py, params))?;
    d.set_item("walldef_offsets", out_1d(py, offsets))?;
    d.set_item("next_wall_id", s.next_wall_id)?;
    let (mut m_id, mut m_wave, mut m_par) = (Vec::new(), Vec::new(), Vec::new());
    for (id, m) in &s.wall_motions {
        let (code, p) = m.encode();
        m_id.push(*id);
        m_wave.push(code);
        m_par.extend_from_slice(&p);
    }
    d.set_item("wallmotion_id", out_1d(py, m_id))?;
    d.set_item("wallmotion_waveform", out_1d(py, m_wave))?;
    d.set_item("wallmotion_params", out_1d(py, m_par))?;
    d.set_item("wall_build_time", s.wall_build_time)?;
    d.set_item("law_kn", s.law.kn)?;
    d.set_item("law_kt", s.law.kt)?;
    d.set_item("law_gamma_n", s.law.gamma_n)?;
    d.set_item("law_gamma_t", s.law.gamma_t)?;
    d.set_item("law_mu", s.law.mu)?;
    // (A number, not the name: HDF5 checkpoints store the entries as numeric arrays.)
    let code = dem::Normal::ALL
        .iter()
        .position(|&n| n == s.law.normal)
        .unwrap_or(0) as u8;
    d.set_item("law_normal", code)?;
    let (rk, rg, rm) = match s.law.rolling {
        dem::Rolling::None => (0.0, 0.0, 0.0),
        dem::Rolling::Sds { k, gamma, mu } => (k, gamma, mu),
    };
    d.set_item("law_rolling_k", rk)?;
    d.set_item("law_rolling_gamma", rg)?;
    d.set_item("law_mu_roll", rm)?;
    let code = dem::WallSlip::ALL
        .iter()
        .position(|&n| n == s.law.wall_slip)
        .unwrap_or(0) as u8;
    d.set_item("law_wall_slip", code)?;
    d.set_item("dt", s.settings.dt)?;
    d.set_item("skin", s.settings.skin)?;
    d.set_item("gravity", out_1d(py, s.settings.gravity.to_vec()))?;
    d.set_item("max_overlap", s.settings.max_overlap)?;
    d.set_item("flow_plane", s.flow_plane.unwrap_or(f64::NAN))?;
    d.set_item("n_passed", s.n_passed)?;
    d.set_item("reflect_top", s.reflect_top)?;
    Ok(d)
}

/// An (R, 3) entry that snapshots written before it existed lack (then None).
fn optional_vec3s(d: &Bound<'_, PyDict>, key: &str, rows: Rows) -> PyResult<Option<Vec<[f64; 3]>>> {
    if !d.contains(key)? {
        return Ok(None);
    }
    let v = item(d, key).map_err(snapshot_error)?;
    vec3s(&v, &format!("snapshot entry `{key}`"), rows)
        .map(Some)
        .map_err(snapshot_error)
}

fn scalar<'py, T: pyo3::FromPyObject<'py>>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<T> {
    let v = item(d, key).map_err(snapshot_error)?;
    // numpy scalars and 0-d arrays (as an HDF5 reader returns them) are accepted too.
    let v = if v.hasattr("item")? {
        v.call_method0("item")?
    } else {
        v
    };
    v.extract::<T>()
        .map_err(|e| snapshot_error(format!("snapshot entry `{key}`: {e}")))
}

pub fn from_dict(d: &Bound<'_, PyDict>) -> PyResult<Snapshot> {
    if d.contains("version")? {
        let v: u64 = scalar(d, "version")?;
        if v != VERSION {
            return Err(snapshot_error(format!(
                "snapshot version {v} is not supported (this build reads version {VERSION})"
            )));
        }
    }
    let get = |key: &str| item(d, key).map_err(snapshot_error);
    let name = |key: &str| format!("snapshot entry `{key}`");
    let e = snapshot_error;

    let id = u64s(&get("id")?, &name("id"), Rows::Any).map_err(e)?;
    let n = id.len();
    let rows = Rows::Exactly(n, "N = len(snapshot['id'])");
    let v3 = |key: &str| -> PyResult<_> { vec3s(&get(key)?, &name(key), rows).map_err(e) };
    let x = v3("x")?;
    let v = v3("v")?;
    let omega = v3("omega")?;
    let force = v3("force")?;
    let torque = v3("torque")?;
    let radius = f64s(&get("radius")?, &name("radius"), rows).map_err(e)?;
    let mass = f64s(&get("mass")?, &name("mass"), rows).map_err(e)?;
    let image = i32x3s(&get("image")?, &name("image"), rows).map_err(e)?;
    let x_ref = vec3s(&get("x_ref")?, &name("x_ref"), Rows::Any).map_err(e)?;

    let mut particles = Particles::new(id, x, v, omega, radius, mass)
        .map_err(|err| e(format!("invalid snapshot: {err}")))?;
    particles.force = force;
    particles.torque = torque;
    particles.image = image;
    particles.passes = u64s(&get("passes")?, &name("passes"), rows)
        .map_err(e)?
        .into_iter()
        .map(|c| u32::try_from(c).map_err(|_| e(format!("snapshot entry `passes`: {c} too large"))))
        .collect::<PyResult<_>>()?;
    particles.collisions = u64s(&get("collisions")?, &name("collisions"), rows)
        .map_err(e)?
        .into_iter()
        .map(|c| {
            u32::try_from(c).map_err(|_| e(format!("snapshot entry `collisions`: {c} too large")))
        })
        .collect::<PyResult<_>>()?;
    particles.last_collision =
        u64s(&get("last_collision")?, &name("last_collision"), rows).map_err(e)?;

    // Pair records.
    let id_a = u64s(&get("pair_id_a")?, &name("pair_id_a"), Rows::Any).map_err(e)?;
    let k = id_a.len();
    let prows = Rows::Exactly(k, "K = len(snapshot['pair_id_a'])");
    let id_b = u64s(&get("pair_id_b")?, &name("pair_id_b"), prows).map_err(e)?;
    let s = vec3s(&get("pair_s")?, &name("pair_s"), prows).map_err(e)?;
    let imp = f64s(&get("pair_impulse")?, &name("pair_impulse"), prows).map_err(e)?;
    let st = u64s(&get("pair_start_step")?, &name("pair_start_step"), prows).map_err(e)?;
    let to = bools(&get("pair_touching")?, &name("pair_touching"), prows).map_err(e)?;
    let roll = optional_vec3s(d, "pair_roll", prows)?;
    let mut pairs = Vec::with_capacity(k);
    for r in 0..k {
        if id_a[r] >= id_b[r] {
            return Err(e(format!(
                "snapshot pair record {r} has id_a = {} >= id_b = {}; records are stored with \
                 id_a < id_b",
                id_a[r], id_b[r]
            )));
        }
        pairs.push(PairRecord {
            id_a: id_a[r],
            id_b: id_b[r],
            hist: ContactHist {
                s: s[r],
                impulse: imp[r],
                start_step: st[r],
                touching: to[r],
                roll: roll.as_ref().map_or([0.0; 3], |v| v[r]),
            },
        });
    }

    // Wall records.
    let grain = u64s(&get("wall_grain")?, &name("wall_grain"), Rows::Any).map_err(e)?;
    let w = grain.len();
    let wrows = Rows::Exactly(w, "W = len(snapshot['wall_grain'])");
    let wall = u64s(&get("wall_wall")?, &name("wall_wall"), wrows).map_err(e)?;
    let facet = u64s(&get("wall_facet")?, &name("wall_facet"), wrows).map_err(e)?;
    let s = vec3s(&get("wall_s")?, &name("wall_s"), wrows).map_err(e)?;
    let imp = f64s(&get("wall_impulse")?, &name("wall_impulse"), wrows).map_err(e)?;
    let st = u64s(&get("wall_start_step")?, &name("wall_start_step"), wrows).map_err(e)?;
    let to = bools(&get("wall_touching")?, &name("wall_touching"), wrows).map_err(e)?;
    let roll = optional_vec3s(d, "wall_roll", wrows)?;
    let mut walls = Vec::with_capacity(w);
    for r in 0..w {
        let facet = u32::try_from(facet[r]).map_err(|_| {
            e(format!(
                "snapshot wall record {r}: facet {} too large",
                facet[r]
            ))
        })?;
        walls.push(WallRecord {
            id: grain[r],
            wall: wall[r],
            facet,
            hist: ContactHist {
                s: s[r],
                impulse: imp[r],
                start_step: st[r],
                touching: to[r],
                roll: roll.as_ref().map_or([0.0; 3], |v| v[r]),
            },
        });
    }
    let def_id = u64s(&get("walldef_id")?, &name("walldef_id"), Rows::Any).map_err(e)?;
    let nw = def_id.len();
    let drows = Rows::Exactly(nw, "len(snapshot['walldef_id'])");
    let kind = u64s(&get("walldef_kind")?, &name("walldef_kind"), drows).map_err(e)?;
    let curv = u64s(
        &get("walldef_curvature")?,
        &name("walldef_curvature"),
        drows,
    )
    .map_err(e)?;
    let mus = f64s(&get("walldef_mu")?, &name("walldef_mu"), drows).map_err(e)?;
    let params = f64s(&get("walldef_params")?, &name("walldef_params"), Rows::Any).map_err(e)?;
    let offsets = u64s(
        &get("walldef_offsets")?,
        &name("walldef_offsets"),
        Rows::Exactly(nw + 1, "len(snapshot['walldef_id']) + 1"),
    )
    .map_err(e)?;
    let mut wall_defs = Vec::with_capacity(nw);
    for r in 0..nw {
        let (a, b) = (offsets[r] as usize, offsets[r + 1] as usize);
        if a > b || b > params.len() {
            return Err(e(format!(
                "snapshot wall definition {r}: offsets {a}..{b} out of range"
            )));
        }
        let w = dem::Wall::decode(
            kind[r].min(255) as u8,
            curv[r].min(255) as u8,
            mus[r],
            &params[a..b],
        )
        .map_err(|err| e(format!("snapshot wall definition {r}: {err}")))?;
        wall_defs.push((def_id[r], w));
    }
    let mut wall_motions = Vec::new();
    if d.contains("wallmotion_id")? {
        let m_id = u64s(&get("wallmotion_id")?, &name("wallmotion_id"), Rows::Any).map_err(e)?;
        let nm = m_id.len();
        let mrows = Rows::Exactly(nm, "len(snapshot['wallmotion_id'])");
        let wave = u64s(
            &get("wallmotion_waveform")?,
            &name("wallmotion_waveform"),
            mrows,
        )
        .map_err(e)?;
        let par = f64s(
            &get("wallmotion_params")?,
            &name("wallmotion_params"),
            Rows::Exactly(6 * nm, "6 len(snapshot['wallmotion_id'])"),
        )
        .map_err(e)?;
        for r in 0..nm {
            let p: [f64; 6] = std::array::from_fn(|q| par[6 * r + q]);
            let m = dem::WallMotion::decode(wave[r].min(255) as u8, p)
                .map_err(|err| e(format!("snapshot wall motion {r}: {err}")))?;
            wall_motions.push((m_id[r], m));
        }
    }
    let wall_build_time: f64 = if d.contains("wall_build_time")? {
        scalar(d, "wall_build_time")?
    } else {
        scalar(d, "time")?
    };
    let gravity = f64s(&get("gravity")?, &name("gravity"), Rows::Exactly(3, "3")).map_err(e)?;
    let flow_plane: f64 = scalar(d, "flow_plane")?;

    Ok(Snapshot {
        wall_defs,
        next_wall_id: scalar(d, "next_wall_id")?,
        wall_motions,
        wall_build_time,
        law: dem::LawParams {
            kn: scalar(d, "law_kn")?,
            kt: scalar(d, "law_kt")?,
            gamma_n: scalar(d, "law_gamma_n")?,
            gamma_t: scalar(d, "law_gamma_t")?,
            mu: scalar(d, "law_mu")?,
            // (Snapshots written before the normal part was a choice hold Hertz's.)
            normal: if d.contains("law_normal")? {
                let code: u64 = scalar(d, "law_normal")?;
                *dem::Normal::ALL.get(code as usize).ok_or_else(|| {
                    e(format!(
                        "snapshot entry `law_normal` = {code}: must be 0 (hertz) or 1 (hooke)"
                    ))
                })?
            } else {
                dem::Normal::Hertz
            },
            // (Absent, or k = 0: no rolling resistance.)
            rolling: match d.contains("law_rolling_k")? {
                true if scalar::<f64>(d, "law_rolling_k")? != 0.0 => dem::Rolling::Sds {
                    k: scalar(d, "law_rolling_k")?,
                    gamma: scalar(d, "law_rolling_gamma")?,
                    mu: scalar(d, "law_mu_roll")?,
                },
                _ => dem::Rolling::None,
            },
            wall_slip: if d.contains("law_wall_slip")? {
                let code: u64 = scalar(d, "law_wall_slip")?;
                *dem::WallSlip::ALL.get(code as usize).ok_or_else(|| {
                    e(format!(
                        "snapshot entry `law_wall_slip` = {code}: must be 0 (spec) or 1 (lammps)"
                    ))
                })?
            } else {
                dem::WallSlip::Spec
            },
        },
        settings: dem::Settings {
            dt: scalar(d, "dt")?,
            skin: scalar(d, "skin")?,
            gravity: [gravity[0], gravity[1], gravity[2]],
            max_overlap: scalar(d, "max_overlap")?,
            threads: 0,
        },
        flow_plane: if flow_plane.is_nan() {
            None
        } else {
            Some(flow_plane)
        },
        n_passed: scalar(d, "n_passed")?,
        reflect_top: d.contains("reflect_top")? && scalar(d, "reflect_top")?,
        step: scalar(d, "step")?,
        time: scalar(d, "time")?,
        particles,
        x_ref,
        pairs,
        walls,
        needs_setup: scalar(d, "needs_setup")?,
        force_rebuild: scalar(d, "force_rebuild")?,
    })
}
