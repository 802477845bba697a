//! Whether the CPU running this build has the instruction-set extensions the build
//! was compiled to use. The workspace builds x86-64 code for x86-64-v3 (AVX2, FMA,
//! BMI1/2, ...; `.cargo/config.toml`), which runs the simulator faster than baseline
//! x86-64 (BENCHMARKS.md) and gives the same bits: without fast-math flags (Rust has
//! none, and never fuses a multiply and an add by itself) LLVM only picks
//! instructions with the same IEEE results, and the simulation's transcendental
//! functions are the pure-Rust `libm`'s, not the C library's (whose variants are
//! chosen by CPU at run time). A CPU without the extensions would stop at the first
//! such instruction with SIGILL; the binaries ask here first and refuse with
//! [`REFUSAL`].
//!
//! `is_x86_feature_detected!` cannot answer this: it is `true` at compile time for
//! every feature the build enables. So this reads CPUID (and XGETBV, for the
//! operating system's support of the AVX registers) itself, and is written so that
//! it compiles to plain scalar code, which any x86-64 runs (checked under QEMU with
//! older CPU models: `tests/cpu_check.rs`). It knows the features of the
//! x86-64 levels v1 to v4, so it covers builds for any of them; a build for a
//! particular CPU (`-C target-cpu=native`) may use more than it checks.

/// The instruction-set level this build was compiled for, for benchmark records:
/// the highest x86-64 level (v2, v3, v4) whose features it enables, `x86-64` for
/// the baseline, or the architecture's name elsewhere.
pub fn build_level() -> &'static str {
    if cfg!(target_arch = "x86_64") {
        let v2 = cfg!(all(target_feature = "sse4.2", target_feature = "popcnt", target_feature = "cmpxchg16b"));
        let v3 = v2 && cfg!(all(target_feature = "avx2", target_feature = "fma", target_feature = "bmi2"));
        let v4 = v3 && cfg!(all(target_feature = "avx512f", target_feature = "avx512bw", target_feature = "avx512vl"));
        match (v2, v3, v4) {
            (_, _, true) => "x86-64-v4",
            (_, true, _) => "x86-64-v3",
            (true, _, _) => "x86-64-v2",
            _ => "x86-64",
        }
    } else {
        std::env::consts::ARCH
    }
}

/// What a binary prints after its name, and exits with status 1, when
/// [`lacks_build_features`] is true.
pub const REFUSAL: &str = "this build uses CPU instruction-set extensions that this CPU lacks (the workspace \
     builds for x86-64-v3: AVX2, FMA, BMI1/2, set in .cargo/config.toml, unless RUSTFLAGS chose others); \
     rebuild with RUSTFLAGS=\"-C target-cpu=x86-64\" cargo build --release --workspace, which runs on any x86-64 \
     (the same results, slower)\n";

#[cfg(target_arch = "x86_64")]
const fn bit(enabled: bool, position: u32) -> u32 {
    if enabled { 1 << position } else { 0 }
}

/// The bits CPUID must show for the features this build enables, by register:
/// leaf 1 ECX, leaf 7 EBX, leaf 0x8000_0001 ECX. (SSE and SSE2, the rest of
/// x86-64-v1, every x86-64 has.)
#[cfg(target_arch = "x86_64")]
const LEAF_1_ECX: u32 = bit(cfg!(target_feature = "sse3"), 0)
    | bit(cfg!(target_feature = "ssse3"), 9)
    | bit(cfg!(target_feature = "fma"), 12)
    | bit(cfg!(target_feature = "cmpxchg16b"), 13)
    | bit(cfg!(target_feature = "sse4.1"), 19)
    | bit(cfg!(target_feature = "sse4.2"), 20)
    | bit(cfg!(target_feature = "movbe"), 22)
    | bit(cfg!(target_feature = "popcnt"), 23)
    | bit(cfg!(target_feature = "xsave"), 26)
    | bit(cfg!(target_feature = "avx"), 28)
    | bit(cfg!(target_feature = "f16c"), 29);
#[cfg(target_arch = "x86_64")]
const LEAF_7_EBX: u32 = bit(cfg!(target_feature = "bmi1"), 3)
    | bit(cfg!(target_feature = "avx2"), 5)
    | bit(cfg!(target_feature = "bmi2"), 8)
    | bit(cfg!(target_feature = "avx512f"), 16)
    | bit(cfg!(target_feature = "avx512dq"), 17)
    | bit(cfg!(target_feature = "avx512cd"), 28)
    | bit(cfg!(target_feature = "avx512bw"), 30)
    | bit(cfg!(target_feature = "avx512vl"), 31);
#[cfg(target_arch = "x86_64")]
const LEAF_EXT_ECX: u32 = bit(cfg!(target_feature = "lahfsahf"), 0) | bit(cfg!(target_feature = "lzcnt"), 5);
/// The register state the operating system must save for the vector registers the
/// build uses (XCR0): SSE and AVX; AVX-512's three.
#[cfg(target_arch = "x86_64")]
const XCR0: u32 = if cfg!(target_feature = "avx512f") {
    0b1110_0110
} else if cfg!(target_feature = "avx") {
    0b110
} else {
    0
};

/// Whether this CPU (or its operating system) lacks an extension this build was
/// compiled to use. Always false off x86-64.
#[inline(never)]
pub fn lacks_build_features() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use core::arch::x86_64::{__cpuid, __cpuid_count, _xgetbv};
        #[allow(unused_unsafe)]
        let (max_leaf, leaf_1, max_ext) = unsafe { (__cpuid(0).eax, __cpuid(1).ecx, __cpuid(0x8000_0000).eax) };
        if !has_all(leaf_1, LEAF_1_ECX) {
            return true;
        }
        if LEAF_7_EBX != 0 {
            #[allow(unused_unsafe)]
            let leaf_7 = if max_leaf >= 7 { unsafe { __cpuid_count(7, 0).ebx } } else { 0 };
            if !has_all(leaf_7, LEAF_7_EBX) {
                return true;
            }
        }
        if LEAF_EXT_ECX != 0 {
            #[allow(unused_unsafe)]
            let ext = if max_ext >= 0x8000_0001 { unsafe { __cpuid(0x8000_0001).ecx } } else { 0 };
            if !has_all(ext, LEAF_EXT_ECX) {
                return true;
            }
        }
        if XCR0 != 0 {
            // XGETBV exists when the OS has enabled XSAVE (OSXSAVE, leaf 1 ECX bit 27).
            if leaf_1 & (1 << 27) == 0 {
                return true;
            }
            // SAFETY: OSXSAVE is set, so XGETBV with ECX = 0 is defined on this CPU.
            let xcr0 = unsafe { _xgetbv(0) } as u32;
            if !has_all(xcr0, XCR0) {
                return true;
            }
        }
    }
    false
}

/// Whether `value` has every bit of `mask`. The AND is written in assembly: as Rust,
/// `value & mask == mask` becomes `andn` (BMI1) in a build for x86-64-v3, which the
/// CPUs this check exists for lack.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn has_all(value: u32, mask: u32) -> bool {
    let masked: u32;
    // SAFETY: one AND of two registers; no memory, no stack, no flags read later.
    unsafe {
        core::arch::asm!("and {v:e}, {m:e}", v = inout(reg) value => masked, m = in(reg) mask, options(pure, nomem, nostack));
    }
    masked == mask
}
