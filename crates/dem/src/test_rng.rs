//! A small deterministic generator for the unit tests (they must not depend on a crate's
//! stream, which may change between versions).

pub(crate) struct Lcg(pub u64);

impl Lcg {
    /// Uniform in [0, 1).
    pub fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [-0.5, 0.5).
    pub fn centred(&mut self) -> f64 {
        self.next() - 0.5
    }
}
