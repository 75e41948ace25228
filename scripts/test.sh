#!/usr/bin/env bash
# Runs every check of cloudslice: installs what the tests need when it is
# missing (ffmpeg/ffprobe for the video tests, openexr's exrheader for the
# EXR reader check), then rustfmt, clippy, rustdoc and the whole test suite (both
# crates of the workspace: cloudslice and crates/cloudslice-render) in release
# mode (the renderer tests are heavy in debug builds).
set -euo pipefail
cd "$(dirname "$0")/.."

missing=()
{ command -v ffmpeg >/dev/null && command -v ffprobe >/dev/null; } || missing+=(ffmpeg)
command -v exrheader >/dev/null || missing+=(openexr)
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "installing: ${missing[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  else
    echo "missing: ${missing[*]} (run: sudo apt-get install ${missing[*]})" >&2
    exit 1
  fi
fi
rustup component add rustfmt clippy >/dev/null 2>&1 || true

cargo fmt --all --check
cargo clippy --workspace --release --all-targets -- -D warnings
# Every public item documented, every doc link resolving.
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --quiet
log=$(mktemp)
trap 'rm -f "$log"' EXIT
set +e
cargo test --workspace --release 2>&1 | tee "$log"
status=${PIPESTATUS[0]}
set -e
# One closing line over every test binary.
awk '/^test result:/ { p += $4; f += $6; i += $8 } END { printf "%d passed, %d failed, %d skipped\n", p, f, i }' "$log"
exit "$status"
