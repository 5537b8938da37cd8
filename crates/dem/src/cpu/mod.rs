//! The hand-written vector paths, and the one place that chooses among them.
//!
//! Three paths give bitwise the same results (the same IEEE operations, in the same order,
//! in vector lanes or one by one): AVX-512 (F, VL, BW: gathers and compression, eight
//! lanes), AVX2 (rows loaded and transposed, four lanes) and scalar loops. Which is fastest
//! depends on the machine (gathers are slow on some cores, AVX-512 clocks lower on others),
//! so a simulation times the paths the CPU has on its first steps and keeps the fastest
//! (`Trial`), as FFTW's planner does. The CPU's features and the override variables are
//! read here and nowhere else:
//! - `HOPPERFLOW_NO_SIMD`: the scalar loops only;
//! - `HOPPERFLOW_NO_AVX512`: the AVX2 paths (the scalar ones without AVX2);
//! - `HOPPERFLOW_AVX512`: the AVX-512 paths (where the CPU has them).

use std::sync::OnceLock;

/// A family of hand-written kernels (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum CpuPath {
    /// AVX-512 F, VL and BW: gathers and compression, eight lanes.
    Avx512,
    /// AVX2: grain rows loaded and transposed, four lanes.
    Avx2,
    /// Plain loops (what the compiler makes of them for the baseline target).
    #[default]
    Scalar,
}

impl CpuPath {
    /// Every path, in the order the trial runs them.
    pub const ALL: [CpuPath; 3] = [CpuPath::Avx512, CpuPath::Avx2, CpuPath::Scalar];

    pub fn name(self) -> &'static str {
        match self {
            CpuPath::Avx512 => "avx512",
            CpuPath::Avx2 => "avx2",
            CpuPath::Scalar => "scalar",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }

    /// Whether this CPU can run the path.
    pub fn supported(self) -> bool {
        let f = features();
        match self {
            CpuPath::Avx512 => f.avx512,
            CpuPath::Avx2 => f.avx2,
            CpuPath::Scalar => true,
        }
    }

    /// Its place in [`CpuPath::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
}

#[derive(Debug, Clone, Copy)]
struct Features {
    avx2: bool,
    /// AVX-512 F, VL and BW, and AVX2 (which the AVX-512 path's helpers use).
    avx512: bool,
}

fn features() -> Features {
    static F: OnceLock<Features> = OnceLock::new();
    *F.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            let avx2 = is_x86_feature_detected!("avx2");
            let avx512 = avx2
                && is_x86_feature_detected!("avx512f")
                && is_x86_feature_detected!("avx512vl")
                && is_x86_feature_detected!("avx512bw");
            Features { avx2, avx512 }
        }
        #[cfg(not(target_arch = "x86_64"))]
        Features {
            avx2: false,
            avx512: false,
        }
    })
}

/// The paths a simulation may choose among: those this CPU has, narrowed by the override
/// variables (read once). One path means no trial.
pub fn candidates() -> &'static [CpuPath] {
    static C: OnceLock<Vec<CpuPath>> = OnceLock::new();
    C.get_or_init(|| {
        let set = |name: &str| std::env::var_os(name).is_some();
        narrow(
            set("HOPPERFLOW_NO_SIMD"),
            set("HOPPERFLOW_NO_AVX512"),
            set("HOPPERFLOW_AVX512"),
        )
    })
}

/// [`candidates`] for the given variables.
fn narrow(no_simd: bool, no_avx512: bool, avx512: bool) -> Vec<CpuPath> {
    let has = |p: CpuPath| p.supported();
    let fixed = if no_simd {
        Some(CpuPath::Scalar)
    } else if no_avx512 {
        Some(if has(CpuPath::Avx2) {
            CpuPath::Avx2
        } else {
            CpuPath::Scalar
        })
    } else if avx512 && has(CpuPath::Avx512) {
        Some(CpuPath::Avx512)
    } else {
        None
    };
    match fixed {
        Some(p) => vec![p],
        None => CpuPath::ALL.into_iter().filter(|&p| has(p)).collect(),
    }
}

/// Proof that this CPU runs a path's instructions: made only for a supported path, so the
/// dispatch sites may call the path's `target_feature` functions when it says so.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Kernels(CpuPath);

impl Kernels {
    pub fn new(path: CpuPath) -> Option<Self> {
        path.supported().then_some(Self(path))
    }

    pub fn scalar() -> Self {
        Self(CpuPath::Scalar)
    }

    /// The first of the candidates (where nothing was timed).
    pub fn preferred() -> Self {
        Self(candidates().first().copied().unwrap_or_default())
    }

    pub fn path(self) -> CpuPath {
        self.0
    }

    /// The AVX-512 (F, VL, BW) kernels run.
    #[inline(always)]
    pub(crate) fn avx512(self) -> bool {
        self.0 == CpuPath::Avx512
    }

    /// The AVX2 kernels run (the AVX2 path), or AVX2 instructions may (the AVX-512 path,
    /// whose helpers that need nothing wider are AVX2's).
    #[inline(always)]
    pub(crate) fn avx2(self) -> bool {
        self.0 != CpuPath::Scalar
    }

    /// The AVX2 row-load kernels run (the AVX2 path only).
    #[inline(always)]
    pub(crate) fn avx2_only(self) -> bool {
        self.0 == CpuPath::Avx2
    }
}

/// The mask of the first `rem` of 8 lanes (all 8 if `rem >= 8`), for the AVX-512 kernels.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn lanes_below(rem: usize) -> std::arch::x86_64::__mmask8 {
    if rem >= 8 {
        0xFF
    } else {
        ((1u32 << rem) - 1) as u8
    }
}

/// Steps each candidate runs in the trial (in turns: a slow spell of a shared machine then
/// hits every path alike).
pub(crate) const TRIAL_ROUNDS: usize = 4;

/// The timing of the candidates on a simulation's first steps: step k runs candidate
/// k mod n; after [`TRIAL_ROUNDS`] steps of each the fastest (by its quickest step's force
/// phase, the part the paths change, steps with a rebuild left out) is kept.
#[derive(Debug, Clone)]
pub(crate) struct Trial {
    paths: Vec<CpuPath>,
    /// Per path, its force phases' times so far.
    secs: Vec<Vec<f64>>,
    turn: usize,
}

impl Trial {
    /// None when there is nothing to choose.
    pub(crate) fn new(paths: &[CpuPath]) -> Option<Self> {
        (paths.len() > 1).then(|| Self {
            paths: paths.to_vec(),
            secs: vec![Vec::new(); paths.len()],
            turn: 0,
        })
    }

    /// The path of the next step.
    pub(crate) fn next(&self) -> Kernels {
        Kernels::new(self.paths[self.turn % self.paths.len()]).unwrap_or(Kernels::scalar())
    }

    /// Record the force phase of the step that ran [`Trial::next`] (`None`: a step with a
    /// rebuild, not counted). Once every path has its rounds: the choice, and per path of
    /// [`CpuPath::ALL`] its quickest force phase (NaN if not tried).
    pub(crate) fn record(&mut self, secs: Option<f64>) -> Option<(Kernels, [f64; 3])> {
        let k = self.turn % self.paths.len();
        self.turn += 1;
        if let Some(s) = secs {
            self.secs[k].push(s);
        }
        if self.secs.iter().any(|s| s.len() < TRIAL_ROUNDS) {
            // (A bound on the steps: a run that rebuilds at every step still chooses.)
            if self.turn < 4 * TRIAL_ROUNDS * self.paths.len() {
                return None;
            }
        }
        let mut best = [f64::NAN; 3];
        for (p, s) in self.paths.iter().zip(&self.secs) {
            best[p.index()] = s.iter().copied().fold(f64::INFINITY, f64::min);
        }
        let fastest = self
            .paths
            .iter()
            .copied()
            .min_by(|a, b| best[a.index()].total_cmp(&best[b.index()]))?;
        Some((Kernels::new(fastest).unwrap_or(Kernels::scalar()), best))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_variables_narrow_the_candidates() {
        assert_eq!(narrow(true, false, false), vec![CpuPath::Scalar]);
        assert_eq!(narrow(true, true, true), vec![CpuPath::Scalar]);
        let avx2 = narrow(false, true, false);
        assert_eq!(avx2.len(), 1);
        assert_eq!(
            avx2[0].supported() && avx2[0] == CpuPath::Avx2,
            CpuPath::Avx2.supported()
        );
        let all = narrow(false, false, false);
        assert!(all.contains(&CpuPath::Scalar));
        assert!(all.iter().all(|p| p.supported()));
        if CpuPath::Avx512.supported() {
            assert_eq!(narrow(false, false, true), vec![CpuPath::Avx512]);
        }
    }

    #[test]
    fn the_trial_keeps_the_quickest() {
        // Two paths in turns, the first the quicker; a neighbor-build step is not counted.
        let mut t = Trial::new(&[CpuPath::Avx512, CpuPath::Scalar]).unwrap();
        let mut got = None;
        for k in 0..2 * TRIAL_ROUNDS {
            let secs = (k != 0).then_some(if k % 2 == 0 { 1.0 } else { 2.0 });
            got = t.record(secs);
        }
        assert!(
            got.is_none(),
            "a counted step of the first path is still missing"
        );
        let (k, best) = t.record(Some(1.5)).unwrap();
        let want = if CpuPath::Avx512.supported() {
            CpuPath::Avx512
        } else {
            CpuPath::Scalar
        };
        assert_eq!(k.path(), want);
        assert_eq!((best[0], best[2]), (1.0, 2.0));
        assert!(best[1].is_nan(), "AVX2 was not tried");
        assert!(Trial::new(&[CpuPath::Scalar]).is_none());
    }
}
