//! Instruction-set dispatch for the lock-step batch engine: its loops are compiled for the
//! baseline target and again for AVX2, picked at run time. AVX2 without FMA: the compiler never
//! fuses a multiply and an add by itself, so both builds compute the same bits (tested).

/// Whether the AVX2 build of the lane loops runs (detected once, then a cached flag).
#[cfg(target_arch = "x86_64")]
#[inline]
pub fn has_avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}
