//! The `cloudslice` binary: see [`cloudslice::cli`].

fn main() -> std::process::ExitCode {
    match cloudslice::cli::main() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => std::process::ExitCode::from(cloudslice::cli::report(&e)),
    }
}
