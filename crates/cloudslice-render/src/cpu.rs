//! What the CPU running us can do, detected once at run time: which
//! specialised builds of the hot loops ([`crate::fast`], [`crate::classic`])
//! may run.

/// Whether this CPU has the x86-64-v3 features the specialised builds are
/// compiled for: AVX, AVX2, FMA, BMI1, BMI2, LZCNT and POPCNT. (The std
/// macro caches the CPUID reading, so this is a few loads.)
#[cfg(target_arch = "x86_64")]
#[inline]
pub fn has_x86_64_v3() -> bool {
    std::is_x86_feature_detected!("avx")
        && std::is_x86_feature_detected!("avx2")
        && std::is_x86_feature_detected!("fma")
        && std::is_x86_feature_detected!("bmi1")
        && std::is_x86_feature_detected!("bmi2")
        && std::is_x86_feature_detected!("lzcnt")
        && std::is_x86_feature_detected!("popcnt")
}

/// No x86-64-v3 builds off x86-64.
#[cfg(not(target_arch = "x86_64"))]
#[inline]
pub fn has_x86_64_v3() -> bool {
    false
}

/// Which build of the renderers' hot loops to run. Every choice renders the
/// same image bit for bit; only the instructions differ.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Isa {
    /// The x86-64-v3 build (AVX2, FMA, BMI) when this CPU has it, else the
    /// baseline.
    #[default]
    Detect,
    /// The baseline build (x86-64: SSE2 lane code) on any CPU, compiled
    /// for the crate's target CPU like the rest of it (`cloudslice`'s
    /// `cpu::TARGET_CPU` names it).
    Baseline,
}

impl Isa {
    /// Whether the x86-64-v3 build runs under this choice on this CPU.
    #[inline]
    pub fn wide(self) -> bool {
        self == Isa::Detect && has_x86_64_v3()
    }

    /// The build that runs under this choice on this CPU: `x86-64-v3` or
    /// `baseline`.
    pub fn build_name(self) -> &'static str {
        if self.wide() {
            "x86-64-v3"
        } else {
            "baseline"
        }
    }
}
