//! What the binary was built for and what it runs on: the target CPU and
//! profile guidance of the build, and the CPU's name. What the CPU can do
//! (which build of the hot loops runs, [`Isa`]) is the renderer crate's
//! (`cloudslice_render::cpu`), re-exported here.

pub use cloudslice_render::cpu::{has_x86_64_v3, Isa};

/// The `-C target-cpu` this crate was compiled for, as `build.rs` read it
/// from cargo's flags: `native (znver5)` under the repository's
/// `.cargo/config.toml` (what `native` meant on the building host),
/// `default` when no target CPU was given (generic x86-64). Both crates
/// of the workspace are compiled for it (the flags are the workspace's),
/// the renderers' baseline build of the hot loops included; the x86-64-v3 build adds its features on top (BENCHMARKS.md
/// "Session 21" for what the target CPU is worth).
pub const TARGET_CPU: &str = env!("CLOUDSLICE_TARGET_CPU");

/// Whether this crate was compiled with profile-guided optimisation, as
/// `build.rs` read it from cargo's flags: `profile-guided` (`-C
/// profile-use`, the build `scripts/pgo.sh` makes), `instrumented` (`-C
/// profile-generate`, the build that records a profile, much slower) or
/// `none` (a plain `cargo build --release`). The images are the same bit
/// for bit in every build; only the code's layout and inlining differ
/// (BENCHMARKS.md "Session 24").
pub const PROFILE: &str = env!("CLOUDSLICE_PROFILE");

/// The CPU's model name as the kernel reports it (`model name` in
/// `/proc/cpuinfo`, what `lscpu` prints), with the number of logical
/// CPUs this process may run on; `unknown` where there is no such file.
/// The bench prints it beside its table: its times, and its speed probe's
/// quiet reading, belong to one kind of machine (BENCHMARKS.md "Session
/// 20": the same binary ran half as fast on an AMD EPYC as on the Intel
/// Xeon before it). Read once per process: the bench asks for every row.
pub fn description() -> String {
    static DESCRIPTION: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    DESCRIPTION.get_or_init(read_description).clone()
}

/// [`description`], read from `/proc/cpuinfo` and the affinity mask.
fn read_description() -> String {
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

/// `build.rs` itself, for its flag parser's tests.
#[cfg(test)]
#[path = "../build.rs"]
#[allow(dead_code)]
mod build_script;

#[cfg(test)]
mod tests {
    use super::*;

    /// The target CPU is read from cargo's flags in both spellings, the
    /// last one winning as in rustc, and is absent when none is given.
    #[test]
    fn target_cpu_is_read_from_the_flags() {
        let read = |flags: &[&str]| build_script::target_cpu(flags.iter().copied());
        assert_eq!(read(&["-C", "target-cpu=native"]), Some("native".into()));
        assert_eq!(read(&["-Ctarget-cpu=x86-64-v3"]), Some("x86-64-v3".into()));
        assert_eq!(
            read(&[
                "-C",
                "target-cpu=x86-64",
                "-C",
                "opt-level=3",
                "-Ctarget-cpu=znver3"
            ]),
            Some("znver3".into())
        );
        assert_eq!(read(&["-C", "opt-level=3", "--cfg", "target-cpu=x"]), None);
        assert_eq!(read(&[]), None);
    }

    /// Profile guidance is read from cargo's flags in both spellings, the
    /// last such flag winning, and is `none` without one.
    #[test]
    fn profile_guidance_is_read_from_the_flags() {
        let read = |flags: &[&str]| build_script::profile_guidance(flags.iter().copied());
        assert_eq!(
            read(&["-C", "profile-use=/tmp/p/merged.profdata"]),
            "profile-guided"
        );
        assert_eq!(read(&["-Cprofile-use=x.profdata"]), "profile-guided");
        assert_eq!(read(&["-Cprofile-generate=/tmp/p"]), "instrumented");
        assert_eq!(read(&["-C", "profile-generate"]), "instrumented");
        assert_eq!(
            read(&[
                "-Cprofile-generate=/tmp/p",
                "-C",
                "target-cpu=native",
                "-Cprofile-use=a"
            ]),
            "profile-guided"
        );
        assert_eq!(read(&["-C", "target-cpu=native"]), "none");
        assert_eq!(read(&["--cfg", "profile-use=x"]), "none");
        assert_eq!(read(&[]), "none");
        assert!(["none", "profile-guided", "instrumented"].contains(&PROFILE));
    }

    /// A crate compiled for the host has the host's features everywhere,
    /// not only in the x86-64-v3 build of the hot loops: the flags that
    /// [`TARGET_CPU`] names were the ones applied.
    #[test]
    fn a_native_build_has_the_hosts_features() {
        #[cfg(target_arch = "x86_64")]
        if TARGET_CPU.starts_with("native") {
            assert_eq!(
                cfg!(target_feature = "avx2"),
                std::is_x86_feature_detected!("avx2")
            );
            assert_eq!(
                cfg!(target_feature = "fma"),
                std::is_x86_feature_detected!("fma")
            );
        }
    }
}
