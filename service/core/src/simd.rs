//! Runtime choice of the vector instructions a hot kernel is compiled for.
//!
//! The crate is built for the x86-64 baseline (SSE2: 4 f32 lanes), so that one binary runs on
//! any x86-64 machine. [`widest`] runs a [`Kernel`] inside a function compiled for AVX-512 or
//! AVX2 + FMA when the CPU has them (16 or 8 f32 lanes), so that its loops are vectorised for
//! those instead. The kernels are plain Rust (fixed-size arrays and slices, no intrinsics):
//! the same source is the fallback.
//!
//! Only code inlined into the dispatching function gets the wider instructions: a kernel's
//! `run`, and what it calls in its hot loops, are `#[inline(always)]`.

/// The vector extensions [`widest`] can pick, widest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// AVX-512 F (with AVX2 and FMA): 16 f32 lanes.
    Avx512,
    /// AVX2 and FMA: 8 f32 lanes.
    Avx2,
    /// The build's own target (SSE2 on x86-64).
    Baseline,
}

/// The widest level this CPU runs.
pub fn level() -> Level {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            return Level::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return Level::Avx2;
        }
    }
    Level::Baseline
}

/// Whether `mul_add` is a single instruction in a kernel that [`widest`] runs: true where it
/// picks AVX2 + FMA or AVX-512, and on AArch64 (FMA is part of the base ISA); false on the
/// x86-64 baseline, where `mul_add` calls the C library's software `fma`, many times slower than
/// a product and a sum. A kernel that wants the fused form checks this once, outside its loops.
pub fn fused_multiply_add() -> bool {
    cfg!(target_arch = "aarch64") || level() != Level::Baseline
}

/// A computation for [`widest`]. Its `run` must be `#[inline(always)]`, and so must the
/// functions its hot loops are in: only what is inlined into the dispatching function is
/// compiled for the wider instructions.
pub trait Kernel {
    type Output;
    fn run(self) -> Self::Output;
}

/// Runs `kernel` compiled for the widest vector extension the CPU has (see the module docs).
pub fn widest<K: Kernel>(kernel: K) -> K::Output {
    match level() {
        #[cfg(target_arch = "x86_64")]
        #[allow(unsafe_code)]
        // SAFETY: a `target_feature` function may only run on a CPU with those features; the
        // level was just read off this CPU. Nothing else is unsafe about either call.
        Level::Avx512 => unsafe { avx512(kernel) },
        #[cfg(target_arch = "x86_64")]
        #[allow(unsafe_code)]
        // SAFETY: as above, AVX2 and FMA were detected.
        Level::Avx2 => unsafe { avx2(kernel) },
        _ => kernel.run(),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn avx512<K: Kernel>(kernel: K) -> K::Output {
    kernel.run()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn avx2<K: Kernel>(kernel: K) -> K::Output {
    kernel.run()
}

/// e^x, written so that a loop over it vectorises (no calls, no branches): Cody-Waite range
/// reduction `x = n ln 2 + r` with |r| <= ln 2 / 2, a degree-13 Taylor polynomial of e^r (its
/// truncation error is below 1e-17 relative), and 2^n put into the exponent bits. Within
/// 2 ulp of the C library's `exp` on the range it covers (tested); `x` is clamped to
/// [-708, 709], so e^x below e^-708 (~3e-308) comes out as e^-708 rather than a subnormal or 0,
/// and NaN stays NaN. Plain multiplies and adds (never fused), so every vector level gives
/// the same bits.
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    // ln 2 split: the high part has 32 significant bits, so n * LN2_HI is exact.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // 1.5 * 2^52: adding it rounds to the nearest integer, which lands in the low mantissa bits.
    const ROUND: f64 = 6_755_399_441_055_744.0;
    let x = x.clamp(-708.0, 709.0);
    let t = x * LOG2E + ROUND;
    let n = t - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let mut p = 1.0 / 6_227_020_800.0;
    for &f in INV_FACTORIAL.iter().skip(1).rev() {
        p = p * r + f;
    }
    let p = p * r + 1.0;
    // n is in [-1022, 1023]: the low 32 bits of t hold it (two's complement).
    let n_bits = (t.to_bits() as i64).wrapping_sub(ROUND.to_bits() as i64);
    let scale = f64::from_bits(((n_bits + 1023) as u64) << 52);
    p * scale
}

/// 1 / k! for k = 0..13 (each one division, correctly rounded).
const INV_FACTORIAL: [f64; 13] = [
    1.0,
    1.0,
    1.0 / 2.0,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5_040.0,
    1.0 / 40_320.0,
    1.0 / 362_880.0,
    1.0 / 3_628_800.0,
    1.0 / 39_916_800.0,
    1.0 / 479_001_600.0,
];

#[cfg(test)]
mod tests {
    use super::*;

    struct LargestSquare<'a>(&'a [f32]);

    impl Kernel for LargestSquare<'_> {
        type Output = f32;
        #[inline(always)]
        fn run(self) -> f32 {
            self.0.iter().map(|x| x * x).fold(0.0f32, f32::max)
        }
    }

    #[test]
    fn the_widest_level_gives_the_baseline_answer() {
        let xs: Vec<f32> = (0..1000).map(|i| (i as f32 * 0.37).sin()).collect();
        assert_eq!(widest(LargestSquare(&xs)), LargestSquare(&xs).run());
    }

    #[test]
    fn exp_is_within_two_ulp_of_the_c_library() {
        let mut worst = 0.0f64;
        let mut x = -708.0;
        while x <= 709.0 {
            let (ours, libm) = (exp(x), x.exp());
            worst = worst.max(((ours - libm) / libm).abs());
            x += 0.000_731;
        }
        for x in [0.0, -0.0, 1e-300, -1e-300, 0.5, -0.5, -10.0, 1.0, -1.0] {
            let (ours, libm) = (exp(x), x.exp());
            worst = worst.max(((ours - libm) / libm).abs());
        }
        assert!(
            worst <= 2.0 * f64::EPSILON,
            "worst relative error {worst:e}"
        );
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-1e6), exp(-708.0));
        assert!(exp(-1e6) > 0.0 && exp(-1e6) < 1e-307);
        assert!(exp(f64::NAN).is_nan());
    }
}
