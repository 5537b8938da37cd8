//! The reader of the shared LAMMPS data file and its hopper, for the examples.

use dem::{Curvature, Particles, Wall};

/// The hopper of `../shared/reference/lammps_hopper_flow.in` with the aperture `rf`: R = 10 d,
/// z_f = 50 d, height 160 d, mu_wall 0.5, LAMMPS' curvature convention.
pub fn reference_hopper(rf: f64) -> Wall {
    Wall::hopper(
        [0.0, 0.0],
        10.0,
        rf,
        0.0,
        50.0,
        160.0,
        0.5,
        Curvature::Lammps,
    )
    .expect("the reference hopper is valid")
}

/// The grains of a LAMMPS data file (atom style sphere) and its box (xlo xhi ylo yhi zlo zhi).
pub fn read_data(path: &str) -> (Particles, [f64; 6]) {
    let text = std::fs::read_to_string(path).expect("read data file");
    let mut bx = [0.0; 6];
    let mut ids = Vec::new();
    let mut x = Vec::new();
    let mut rad = Vec::new();
    let mut mass = Vec::new();
    let mut vel = std::collections::HashMap::new();
    let mut section = "";
    for line in text.lines() {
        let l = line.split('#').next().unwrap().trim();
        if l.is_empty() {
            continue;
        }
        let t: Vec<&str> = l.split_whitespace().collect();
        if t.len() == 4 && t[2] == "xlo" {
            bx[0] = t[0].parse().unwrap();
            bx[1] = t[1].parse().unwrap();
            continue;
        }
        if t.len() == 4 && t[2] == "ylo" {
            bx[2] = t[0].parse().unwrap();
            bx[3] = t[1].parse().unwrap();
            continue;
        }
        if t.len() == 4 && t[2] == "zlo" {
            bx[4] = t[0].parse().unwrap();
            bx[5] = t[1].parse().unwrap();
            continue;
        }
        if t[0] == "Atoms" || t[0] == "Velocities" {
            section = if t[0] == "Atoms" { "a" } else { "v" };
            continue;
        }
        let f = |k: usize| -> f64 { t[k].parse().unwrap() };
        match section {
            "a" => {
                ids.push(t[0].parse::<u64>().unwrap());
                let d = f(2);
                rad.push(0.5 * d);
                mass.push(f(3) * std::f64::consts::PI / 6.0 * d * d * d);
                x.push([f(4), f(5), f(6)]);
            }
            "v" => {
                vel.insert(
                    t[0].parse::<u64>().unwrap(),
                    ([f(1), f(2), f(3)], [f(4), f(5), f(6)]),
                );
            }
            _ => {}
        }
    }
    let v = ids
        .iter()
        .map(|i| vel.get(i).map(|p| p.0).unwrap_or([0.0; 3]))
        .collect();
    let w = ids
        .iter()
        .map(|i| vel.get(i).map(|p| p.1).unwrap_or([0.0; 3]))
        .collect();
    (
        Particles::new(ids, x, v, w, rad, mass).expect("particles"),
        bx,
    )
}
