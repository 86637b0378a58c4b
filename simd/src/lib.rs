//! The one SIMD level switch of panoptes.
//!
//! Every kernel that picks its instructions at run time (codec, repr, remap, bev, uvc) asks
//! this crate which [`Level`]s it may use. The level is capped by the environment variable
//! `PANOPTES_SIMD` (`native`, the default: the best level this CPU has; or `avx512`, `avx2`,
//! `neon`, `scalar`), read once per process, or by [`set_cap`] (benchmarks and tests). A
//! level the CPU lacks falls back to the best one below it in the order
//! `scalar < neon < avx2 < avx512`. Every level produces bit-identical results; the switch
//! only changes speed.
//!
//! The x86 levels are the x86-64 micro-architecture levels, so a kernel compiled for a level
//! may use every feature that level guarantees:
//! - [`Level::Avx2`] is x86-64-v3: AVX2, FMA, BMI1, BMI2, LZCNT, POPCNT, F16C, MOVBE;
//! - [`Level::Avx512`] is x86-64-v4: v3 plus AVX-512 F, BW, CD, DQ, VL. A kernel that needs
//!   more (VBMI, VNNI, BITALG, VBMI2) checks those itself with [`x86_has`] and otherwise runs
//!   its AVX2 path.
//!
//! [`Level::Neon`] is baseline on `aarch64` (Advanced SIMD is part of ARMv8-A).
//!
//! Kernels must not use fused multiply-add unless their scalar reference does: the levels
//! differ in speed, never in bytes.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicU8, Ordering};

/// A SIMD instruction-set level, in increasing order of capability.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Level {
    /// Portable scalar code, the reference every other level is tested against.
    Scalar = 0,
    /// aarch64 Advanced SIMD (NEON), 128-bit.
    Neon = 1,
    /// x86-64-v3: AVX2 and its companions (FMA, BMI1/2, LZCNT, POPCNT, F16C).
    Avx2 = 2,
    /// x86-64-v4: AVX-512 F, BW, CD, DQ, VL on top of x86-64-v3.
    Avx512 = 3,
}

impl Level {
    /// Every level, from the least to the most capable.
    pub const ALL: [Level; 4] = [Level::Scalar, Level::Neon, Level::Avx2, Level::Avx512];

    /// The name used by `PANOPTES_SIMD`, `panoptes simd` and status reports.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Level::Scalar => "scalar",
            Level::Neon => "neon",
            Level::Avx2 => "avx2",
            Level::Avx512 => "avx512",
        }
    }

    /// Whether this CPU can run kernels of this level.
    #[must_use]
    pub fn on_cpu(self) -> bool {
        cpu_levels() & (1 << self as u8) != 0
    }

    fn from_u8(v: u8) -> Level {
        match v {
            0 => Level::Scalar,
            1 => Level::Neon,
            2 => Level::Avx2,
            _ => Level::Avx512,
        }
    }
}

impl std::fmt::Display for Level {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A `PANOPTES_SIMD` value that names no level.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("PANOPTES_SIMD={value:?}: expected one of native, avx512, avx2, neon, scalar")]
pub struct SimdError {
    /// The value given.
    pub value: String,
}

/// A requested cap: `native` (no cap) or one level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cap {
    /// The best level this CPU has.
    Native,
    /// At most this level.
    At(Level),
}

impl Cap {
    /// Parses a `PANOPTES_SIMD` value (case-insensitive, surrounding blanks ignored; empty is
    /// `native`).
    pub fn parse(value: &str) -> Result<Cap, SimdError> {
        let v = value.trim().to_ascii_lowercase();
        Ok(match v.as_str() {
            "" | "native" => Cap::Native,
            "avx512" | "avx-512" => Cap::At(Level::Avx512),
            "avx2" => Cap::At(Level::Avx2),
            "neon" => Cap::At(Level::Neon),
            "scalar" => Cap::At(Level::Scalar),
            _ => {
                return Err(SimdError {
                    value: value.to_string(),
                });
            }
        })
    }

    /// The name of this cap (`native` or the level's).
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Cap::Native => "native",
            Cap::At(l) => l.name(),
        }
    }

    /// The level this cap selects on this CPU: the best level the CPU has that is not above
    /// the cap.
    #[must_use]
    pub fn select(self) -> Level {
        let top = match self {
            Cap::Native => Level::Avx512,
            Cap::At(l) => l,
        };
        Level::ALL
            .into_iter()
            .rev()
            .find(|l| *l <= top && l.on_cpu())
            .unwrap_or(Level::Scalar)
    }
}

/// Not yet decided: the first query reads `PANOPTES_SIMD`.
const UNSET: u8 = u8::MAX;
/// `native` in [`CAP`].
const NATIVE: u8 = 254;

/// The cap in force ([`UNSET`], [`NATIVE`] or a level).
static CAP: AtomicU8 = AtomicU8::new(UNSET);
/// The level [`CAP`] selects on this CPU ([`UNSET`] until decided).
static SELECTED: AtomicU8 = AtomicU8::new(UNSET);
/// What `PANOPTES_SIMD` said, read once.
static ENV: OnceLock<Result<Cap, SimdError>> = OnceLock::new();

fn env_cap() -> &'static Result<Cap, SimdError> {
    ENV.get_or_init(|| match std::env::var("PANOPTES_SIMD") {
        Ok(v) => Cap::parse(&v),
        Err(std::env::VarError::NotPresent) => Ok(Cap::Native),
        Err(std::env::VarError::NotUnicode(v)) => Err(SimdError {
            value: v.to_string_lossy().into_owned(),
        }),
    })
}

fn encode(cap: Cap) -> u8 {
    match cap {
        Cap::Native => NATIVE,
        Cap::At(l) => l as u8,
    }
}

/// The cap in force: the one [`set_cap`] set last, else `PANOPTES_SIMD` (an invalid value
/// counts as `native`; [`env_error`] reports it).
#[must_use]
pub fn cap() -> Cap {
    match CAP.load(Ordering::Relaxed) {
        UNSET => {
            let c = env_cap().clone().unwrap_or(Cap::Native);
            // Only the first decision sticks: a concurrent set_cap wins over the environment.
            let _ = CAP.compare_exchange(UNSET, encode(c), Ordering::Relaxed, Ordering::Relaxed);
            cap()
        }
        NATIVE => Cap::Native,
        v => Cap::At(Level::from_u8(v)),
    }
}

/// The error of an invalid `PANOPTES_SIMD`, for binaries to report at start-up (kernels then
/// run at `native`).
#[must_use]
pub fn env_error() -> Option<SimdError> {
    env_cap().clone().err()
}

/// Sets the cap for the whole process, overriding `PANOPTES_SIMD` (benchmarks compare levels
/// through this; every level gives the same results). Kernels that cache their choice at
/// construction (such as a remapper) see it when they are next built.
pub fn set_cap(cap: Cap) {
    CAP.store(encode(cap), Ordering::Relaxed);
    SELECTED.store(cap.select() as u8, Ordering::Relaxed);
}

/// The level in force: the best level of this CPU that the cap allows. A few loads after the
/// first call; cheap enough to ask once per kernel call.
#[inline]
#[must_use]
pub fn selected() -> Level {
    match SELECTED.load(Ordering::Relaxed) {
        UNSET => {
            let l = cap().select();
            let _ = SELECTED.compare_exchange(UNSET, l as u8, Ordering::Relaxed, Ordering::Relaxed);
            Level::from_u8(SELECTED.load(Ordering::Relaxed))
        }
        v => Level::from_u8(v),
    }
}

/// Whether kernels of `level` may run: the CPU has it and the cap allows it.
#[inline]
#[must_use]
pub fn allows(level: Level) -> bool {
    level <= selected() && level.on_cpu()
}

/// The levels this CPU has, best first (always ending with `scalar`).
#[must_use]
pub fn available() -> Vec<Level> {
    Level::ALL
        .into_iter()
        .rev()
        .filter(|l| l.on_cpu())
        .collect()
}

/// Bit `l` set for every level `l` this CPU runs.
fn cpu_levels() -> u8 {
    static LEVELS: OnceLock<u8> = OnceLock::new();
    *LEVELS.get_or_init(detect)
}

#[cfg(target_arch = "x86_64")]
fn detect() -> u8 {
    use std::arch::is_x86_feature_detected as has;
    let v3 = has!("avx2")
        && has!("fma")
        && has!("bmi1")
        && has!("bmi2")
        && has!("lzcnt")
        && has!("popcnt")
        && has!("f16c")
        && has!("movbe");
    let v4 = v3
        && has!("avx512f")
        && has!("avx512bw")
        && has!("avx512cd")
        && has!("avx512dq")
        && has!("avx512vl");
    1 | (u8::from(v3) << Level::Avx2 as u8) | (u8::from(v4) << Level::Avx512 as u8)
}

#[cfg(target_arch = "aarch64")]
fn detect() -> u8 {
    // Advanced SIMD is mandatory in ARMv8-A and enabled in every aarch64 Rust target.
    1 | (u8::from(std::arch::is_aarch64_feature_detected!("neon")) << Level::Neon as u8)
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
fn detect() -> u8 {
    1
}

/// Whether this x86 CPU has an extension beyond its level's baseline, by `cpuid` name
/// (`"avx512vbmi"`, `"avx512vnni"`, `"avx512bitalg"`, `"avx512vbmi2"`, `"gfni"`); `false` on
/// other architectures or for a name this function does not know.
#[must_use]
pub fn x86_has(feature: &str) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        match feature {
            "avx512vbmi" => has!("avx512vbmi"),
            "avx512vbmi2" => has!("avx512vbmi2"),
            "avx512vnni" => has!("avx512vnni"),
            "avx512bitalg" => has!("avx512bitalg"),
            "avx512vpopcntdq" => has!("avx512vpopcntdq"),
            "avx512ifma" => has!("avx512ifma"),
            "gfni" => has!("gfni"),
            "vpclmulqdq" => has!("vpclmulqdq"),
            _ => false,
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = feature;
        false
    }
}

/// The CPU this process runs on, for reports and bug reports.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CpuInfo {
    /// `x86_64`, `aarch64`, ...
    pub arch: &'static str,
    /// Vendor (`GenuineIntel`, `AuthenticAMD`, an ARM implementer such as `ARM` or `NVIDIA`),
    /// or `unknown`.
    pub vendor: String,
    /// Model name as the kernel reports it, or `unknown`.
    pub model: String,
}

/// Reads [`CpuInfo`] from `/proc/cpuinfo` (on Linux; `unknown` fields elsewhere).
#[must_use]
pub fn cpu_info() -> CpuInfo {
    let text = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    parse_cpuinfo(&text)
}

fn parse_cpuinfo(text: &str) -> CpuInfo {
    let field = |name: &str| {
        text.lines().find_map(|l| {
            let (k, v) = l.split_once(':')?;
            (k.trim() == name).then(|| v.trim().to_string())
        })
    };
    let vendor = field("vendor_id")
        .or_else(|| field("CPU implementer").map(|i| arm_implementer(&i).to_string()))
        .unwrap_or_else(|| "unknown".into());
    let model = field("model name")
        .or_else(|| field("Model"))
        .or_else(|| field("CPU part").map(|p| format!("CPU part {p}")))
        .unwrap_or_else(|| "unknown".into());
    CpuInfo {
        arch: std::env::consts::ARCH,
        vendor,
        model,
    }
}

fn arm_implementer(code: &str) -> &'static str {
    match code.trim().to_ascii_lowercase().as_str() {
        "0x41" => "ARM",
        "0x42" => "Broadcom",
        "0x43" => "Cavium",
        "0x4e" => "NVIDIA",
        "0x51" => "Qualcomm",
        "0x61" => "Apple",
        "0xc0" => "Ampere",
        _ => "unknown",
    }
}

/// Hints the cache to load the line holding `p` into L1 (`prefetcht0` on x86-64,
/// `prfm pldl1keep` on aarch64, nothing elsewhere). A hint: `p` is never dereferenced, so any
/// address will do, including one past the end of a buffer.
#[inline(always)]
pub fn prefetch_l1<T>(p: *const T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE is part of every x86-64 target; a prefetch never faults and reads nothing,
    // whatever the address.
    #[allow(unsafe_code)]
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(p.cast::<i8>());
    }
    #[cfg(target_arch = "aarch64")]
    // SAFETY: `prfm` is a hint in every ARMv8-A profile: it never faults, whatever the
    // address, writes no register and touches no memory the program can observe.
    #[allow(unsafe_code)]
    unsafe {
        std::arch::asm!("prfm pldl1keep, [{0}]", in(reg) p, options(nostack, readonly, preserves_flags));
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    let _ = p;
}

/// As [`prefetch_l1`], into L2 (`prefetcht1`, `prfm pldl2keep`).
#[inline(always)]
pub fn prefetch_l2<T>(p: *const T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: as in `prefetch_l1`.
    #[allow(unsafe_code)]
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T1 }>(p.cast::<i8>());
    }
    #[cfg(target_arch = "aarch64")]
    // SAFETY: as in `prefetch_l1`.
    #[allow(unsafe_code)]
    unsafe {
        std::arch::asm!("prfm pldl2keep, [{0}]", in(reg) p, options(nostack, readonly, preserves_flags));
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    let _ = p;
}

/// As [`prefetch_l1`], for data about to be written (`prefetchw` where the CPU has it, else
/// `prefetcht0`; `prfm pstl1keep`).
#[inline(always)]
pub fn prefetch_write<T>(p: *const T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: as in `prefetch_l1` (`_MM_HINT_ET0` is `prefetchw`, a NOP hint on CPUs without
    // it).
    #[allow(unsafe_code)]
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_ET0 }>(p.cast::<i8>());
    }
    #[cfg(target_arch = "aarch64")]
    // SAFETY: as in `prefetch_l1`.
    #[allow(unsafe_code)]
    unsafe {
        std::arch::asm!("prfm pstl1keep, [{0}]", in(reg) p, options(nostack, readonly, preserves_flags));
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    let _ = p;
}

/// The level each named kernel of a crate runs at now, as reported by `panoptes simd`.
pub type KernelLevels = Vec<(&'static str, Level)>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_name() {
        assert_eq!(Cap::parse("native"), Ok(Cap::Native));
        assert_eq!(Cap::parse(""), Ok(Cap::Native));
        assert_eq!(Cap::parse(" AVX2 "), Ok(Cap::At(Level::Avx2)));
        assert_eq!(Cap::parse("avx512"), Ok(Cap::At(Level::Avx512)));
        assert_eq!(Cap::parse("neon"), Ok(Cap::At(Level::Neon)));
        assert_eq!(Cap::parse("scalar"), Ok(Cap::At(Level::Scalar)));
        let e = Cap::parse("sse9").expect_err("sse9 is no level");
        assert!(e.to_string().contains("\"sse9\""), "{e}");
        for l in Level::ALL {
            assert_eq!(Cap::parse(l.name()), Ok(Cap::At(l)));
        }
    }

    #[test]
    fn a_missing_level_falls_back_below() {
        assert!(Level::Scalar.on_cpu());
        assert_eq!(Cap::At(Level::Scalar).select(), Level::Scalar);
        for l in Level::ALL {
            let s = Cap::At(l).select();
            assert!(s <= l && s.on_cpu());
            // Nothing between the selection and the cap is on this CPU.
            assert!(
                Level::ALL
                    .iter()
                    .all(|m| !(*m > s && *m <= l && m.on_cpu()))
            );
        }
        let best = available()[0];
        assert_eq!(Cap::Native.select(), best);
        #[cfg(target_arch = "x86_64")]
        {
            assert!(!Level::Neon.on_cpu());
            assert_eq!(Cap::At(Level::Neon).select(), Level::Scalar);
        }
        #[cfg(target_arch = "aarch64")]
        {
            assert_eq!(best, Level::Neon);
            assert_eq!(Cap::At(Level::Avx2).select(), Level::Neon);
        }
    }

    #[test]
    fn set_cap_caps_selected() {
        let before = cap();
        set_cap(Cap::At(Level::Scalar));
        assert_eq!(selected(), Level::Scalar);
        assert!(allows(Level::Scalar));
        assert!(!allows(Level::Neon) && !allows(Level::Avx2) && !allows(Level::Avx512));
        set_cap(Cap::Native);
        assert_eq!(selected(), available()[0]);
        set_cap(before);
    }

    #[test]
    fn cpuinfo_fields() {
        let x86 = "processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC 7B13\n";
        let c = parse_cpuinfo(x86);
        assert_eq!(
            (c.vendor.as_str(), c.model.as_str()),
            ("AuthenticAMD", "AMD EPYC 7B13")
        );
        let arm = "processor\t: 0\nCPU implementer\t: 0x41\nCPU part\t: 0xd42\n";
        let c = parse_cpuinfo(arm);
        assert_eq!(
            (c.vendor.as_str(), c.model.as_str()),
            ("ARM", "CPU part 0xd42")
        );
        assert_eq!(parse_cpuinfo("").model, "unknown");
    }

    #[test]
    fn prefetch_takes_any_address() {
        let v = [1u8; 64];
        prefetch_l1(v.as_ptr());
        prefetch_l2(v.as_ptr().wrapping_add(1 << 20));
        prefetch_write(std::ptr::null::<u32>());
    }
}
