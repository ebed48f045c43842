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
}
