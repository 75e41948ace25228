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

/// The CPU's model name as the kernel reports it (`model name` in
/// `/proc/cpuinfo`, what `lscpu` prints), with the number of logical
/// CPUs this process may run on; `unknown` where there is no such file.
/// The bench prints it beside its table: its times, and its speed probe's
/// quiet reading, belong to one kind of machine (BENCHMARKS.md "Session
/// 20": the same binary ran half as fast on an AMD EPYC as on the Intel
/// Xeon before it).
pub fn description() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines()
                .find_map(|l| l.strip_prefix("model name"))
                .and_then(|rest| rest.split_once(':'))
                .map(|(_, name)| name.trim().to_string())
        })
        .filter(|name| !name.is_empty())
        .unwrap_or_else(|| "unknown".to_string());
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!("{model}, {cpus} logical CPU(s)")
}

/// Which build of the renderers' hot loops to run. Every choice renders the
/// same image bit for bit; only the instructions differ.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Isa {
    /// The x86-64-v3 build (AVX2, FMA, BMI) when this CPU has it, else the
    /// baseline.
    #[default]
    Detect,
    /// The baseline build (x86-64: SSE2) on any CPU.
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
