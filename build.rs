//! Records the `-C target-cpu` the crate is compiled for, and whether it
//! is compiled with a profile (`-C profile-use`, `scripts/pgo.sh`) or for
//! one (`-C profile-generate`), from cargo's `CARGO_ENCODED_RUSTFLAGS`,
//! which `.cargo/config.toml` or `RUSTFLAGS` fill, so that `cloudslice
//! bench` can say which build it measured ([`cloudslice::cpu::TARGET_CPU`],
//! [`cloudslice::cpu::PROFILE`]).

fn main() {
    println!("cargo:rerun-if-env-changed=CARGO_ENCODED_RUSTFLAGS");
    let flags = std::env::var("CARGO_ENCODED_RUSTFLAGS").unwrap_or_default();
    let mut cpu = target_cpu(flags.split('\u{1f}')).unwrap_or_else(|| "default".to_string());
    if cpu == "native" {
        // What `native` resolves to on the building host, as rustc says:
        // "native - Select the CPU of the current host (currently znver3)."
        let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".to_string());
        let host_cpu = std::process::Command::new(rustc)
            .args(["--print", "target-cpus"])
            .output()
            .ok()
            .and_then(|out| {
                let text = String::from_utf8_lossy(&out.stdout).into_owned();
                let line = text
                    .lines()
                    .find(|l| l.trim_start().starts_with("native"))?;
                let (_, rest) = line.split_once("(currently ")?;
                Some(rest.split_once(')')?.0.to_string())
            });
        if let Some(host_cpu) = host_cpu {
            cpu = format!("native ({host_cpu})");
        }
    }
    println!("cargo:rustc-env=CLOUDSLICE_TARGET_CPU={cpu}");
    let profile = profile_guidance(flags.split('\u{1f}'));
    println!("cargo:rustc-env=CLOUDSLICE_PROFILE={profile}");
}

/// How `flags` use profile-guided optimisation: `profile-guided` with `-C
/// profile-use=…`, `instrumented` with `-C profile-generate[=…]`, else
/// `none` (either spelling of `-C`, the last such flag winning).
pub(crate) fn profile_guidance<'a>(flags: impl Iterator<Item = &'a str>) -> &'static str {
    codegen_options(flags).fold("none", |found, option| {
        if option.starts_with("profile-use=") {
            "profile-guided"
        } else if option == "profile-generate" || option.starts_with("profile-generate=") {
            "instrumented"
        } else {
            found
        }
    })
}

/// The value of the last `-C target-cpu=…` (or `-Ctarget-cpu=…`) among
/// `flags`, as rustc takes the last one given.
pub(crate) fn target_cpu<'a>(flags: impl Iterator<Item = &'a str>) -> Option<String> {
    codegen_options(flags)
        .filter_map(|option| option.strip_prefix("target-cpu="))
        .last()
        .map(str::to_string)
}

/// The codegen options among `flags`, in order: what follows each `-C`,
/// given as one flag (`-Cname=value`) or two (`-C`, `name=value`).
fn codegen_options<'a>(flags: impl Iterator<Item = &'a str>) -> impl Iterator<Item = &'a str> {
    let mut after_c = false;
    flags.filter_map(move |flag| {
        let option = if after_c {
            Some(flag)
        } else {
            flag.strip_prefix("-C").filter(|rest| !rest.is_empty())
        };
        after_c = flag == "-C";
        option
    })
}
