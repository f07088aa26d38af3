//! Instruction-set dispatch for the lock-step batch engine: its loops are compiled for the
//! baseline target, for AVX2 and for AVX-512, and the widest the CPU has is picked at run time.
//! No FMA contraction happens in any build (the compiler never fuses a multiply and an add by
//! itself), so all builds compute the same bits (tested: batched tubes equal single tubes).

/// The widest vector instruction set of this CPU the lane loops are built for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    Baseline,
    Avx2,
    Avx512,
}

/// Detected once (the standard library caches the CPUID answers).
#[inline]
pub fn level() -> Level {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("avx512vl")
        {
            return Level::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return Level::Avx2;
        }
    }
    Level::Baseline
}

/// Define the method `$name` running the `#[inline(always)]` method `$inline` through a copy
/// compiled for each instruction set (the methods `$avx2`, `$avx512`), picked by [`level`].
macro_rules! multiversion {
    ($(#[$doc:meta])* $vis:vis fn $name:ident(&self $(, $arg:ident: $ty:ty)* $(,)?) => $inline:ident, $avx2:ident, $avx512:ident) => {
        $(#[$doc])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name(&self $(, $arg: $ty)*) {
            #[cfg(target_arch = "x86_64")]
            match $crate::simd::level() {
                // SAFETY: the CPU has the instruction set (checked by `level`).
                $crate::simd::Level::Avx512 => return unsafe { self.$avx512($($arg),*) },
                $crate::simd::Level::Avx2 => return unsafe { self.$avx2($($arg),*) },
                $crate::simd::Level::Baseline => {}
            }
            self.$inline($($arg),*)
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        #[allow(clippy::too_many_arguments)]
        unsafe fn $avx2(&self $(, $arg: $ty)*) {
            self.$inline($($arg),*)
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,avx512f,avx512dq,avx512vl")]
        #[allow(clippy::too_many_arguments)]
        unsafe fn $avx512(&self $(, $arg: $ty)*) {
            self.$inline($($arg),*)
        }
    };
}
pub(crate) use multiversion;
