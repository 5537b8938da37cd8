//! The CPU's vector features, and which hand-written vector paths run.
//!
//! Every test of a CPU feature and every override variable is read here, once.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// The mask of the first `rem` of 8 lanes (all 8 if `rem >= 8`).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn lanes_below(rem: usize) -> __mmask8 {
    if rem >= 8 {
        0xFF
    } else {
        ((1u32 << rem) - 1) as u8
    }
}

/// Whether the AVX-512 gather paths (pairs, walls, the list build's distance test) run
/// (checked once, then cached). Off with `HOPPERFLOW_NO_SIMD` (every hand-written vector
/// path) or `HOPPERFLOW_NO_AVX512` (these paths only, so that the AVX2 ones run), and by
/// default on AMD CPUs (see [`gathers_preferred`]).
#[cfg(target_arch = "x86_64")]
pub(crate) fn avx512_preferred() -> bool {
    use std::sync::OnceLock;
    static OK: OnceLock<bool> = OnceLock::new();
    *OK.get_or_init(|| {
        std::env::var_os("HOPPERFLOW_NO_SIMD").is_none()
            && std::env::var_os("HOPPERFLOW_NO_AVX512").is_none()
            && is_x86_feature_detected!("avx512f")
            && is_x86_feature_detected!("avx512vl")
            && is_x86_feature_detected!("avx512bw")
            && gathers_preferred(
                std::env::var_os("HOPPERFLOW_AVX512").is_some(),
                &cpu_vendor(),
            )
    })
}

/// Whether the paths built on AVX-512 gathers should run rather than the AVX2 ones, which load rows and transpose them.
/// Not on AMD's cores, unless `forced` (`HOPPERFLOW_AVX512` set): on an AMD EPYC of family
/// 26 (Zen 5) the gathers made the pair phase of a 1-thread step of the benchmark's hopper
/// 1.3-2.3x slower than the AVX2 paths did, slower even than the scalar loops (alternating
/// 1000-step runs of the example, pairs a step: 4.73 and 3.48 ms with the gathers, 2.05 and
/// 2.00 AVX2, 3.36 and 2.53 scalar; three more rounds, 2.25-3.39 against 1.48-1.72 ms). (Zen 4, AMD's other AVX-512 core, was
/// not measured; its gathers are no faster.) On Intel's cores, where they were written
/// and measured, they stay.
#[cfg(target_arch = "x86_64")]
fn gathers_preferred(forced: bool, vendor: &[u8; 12]) -> bool {
    forced || vendor != b"AuthenticAMD"
}

/// The CPU's vendor string (CPUID leaf 0: EBX, EDX, ECX).
#[cfg(target_arch = "x86_64")]
fn cpu_vendor() -> [u8; 12] {
    // (A safe intrinsic: CPUID exists on every x86-64 CPU.)
    let r = __cpuid(0);
    let mut v = [0u8; 12];
    v[..4].copy_from_slice(&r.ebx.to_le_bytes());
    v[4..8].copy_from_slice(&r.edx.to_le_bytes());
    v[8..].copy_from_slice(&r.ecx.to_le_bytes());
    v
}

/// Whether this CPU has AVX2 and `HOPPERFLOW_NO_SIMD` is unset: the combine's AVX2 pass
/// may run (on CPUs with AVX-512 too: it needs nothing wider). Checked once, then cached.
#[cfg(target_arch = "x86_64")]
pub(crate) fn avx2_usable() -> bool {
    use std::sync::OnceLock;
    static OK: OnceLock<bool> = OnceLock::new();
    *OK.get_or_init(|| {
        std::env::var_os("HOPPERFLOW_NO_SIMD").is_none() && is_x86_feature_detected!("avx2")
    })
}

/// Whether the AVX2 row-load paths run: [`avx2_usable`], and the AVX-512 gather paths
/// (which are then preferred) do not.
#[cfg(target_arch = "x86_64")]
pub(crate) fn avx2_preferred() -> bool {
    avx2_usable() && !avx512_preferred()
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;

    #[test]
    fn gathers_are_left_to_intel_unless_forced() {
        assert!(gathers_preferred(false, b"GenuineIntel"));
        assert!(!gathers_preferred(false, b"AuthenticAMD"));
        assert!(gathers_preferred(true, b"AuthenticAMD"));
        // The vendor is read as CPUID spells it: twelve printable ASCII bytes.
        assert!(cpu_vendor().iter().all(|c| c.is_ascii_graphic()));
    }
}
