//! CPU dispatch: the crate's one mechanism for its hot loops.
//!
//! A kernel is written once as an `#[inline(always)]` function that takes
//! `fma: bool` (whether it may use fused multiply-adds, which round
//! differently) and is called through [`dispatch`] with an
//! `#[inline(always)]` closure: `dispatch(#[inline(always)] |fma| k(fma, ..))`.
//! On x86-64 CPUs with AVX2 and FMA the closure is inlined into a function
//! compiled for those features, so the kernel's loops vectorise four lanes
//! wide; elsewhere it runs as plain code with `fma = false`. (Without the
//! attribute the closure, called from both branches, stays a function of
//! its own, compiled without the features.) The kernel stays a function of
//! its own with the slices as parameters, rather than a body inside the
//! closure: a function's `&mut` parameters keep their `noalias` when it
//! is inlined, a closure's captures do not. Kernels that must give the plain
//! build's results bit for bit ignore `fma` (Rust never contracts `a * b + c`
//! on its own).

/// Whether the CPU runs the AVX2 + FMA builds of the hot loops (detected once).
#[inline]
pub(crate) fn fast_cpu() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use std::sync::OnceLock;
        static FAST: OnceLock<bool> = OnceLock::new();
        *FAST.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `kernel(true)` compiled for AVX2 + FMA when the CPU has them, else
/// `kernel(false)`.
#[inline(always)]
pub(crate) fn dispatch<R>(kernel: impl FnOnce(bool) -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    if fast_cpu() {
        // SAFETY: the CPU has the features `avx2_fma` is compiled for.
        return unsafe { avx2_fma(kernel) };
    }
    kernel(false)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn avx2_fma<R>(kernel: impl FnOnce(bool) -> R) -> R {
    kernel(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dispatch_runs_the_kernel_once_with_the_cpu_s_choice() {
        let mut calls = Vec::new();
        let r = dispatch(|fma| {
            calls.push(fma);
            41 + 1
        });
        assert_eq!(r, 42);
        assert_eq!(calls, vec![fast_cpu()]);
    }
}
