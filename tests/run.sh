#!/usr/bin/env bash
# Runs every test of magtrack: formatting (rustfmt --check), lints (clippy -D warnings, in the
# one test build), the Rust workspace (unit, integration, and the system tests that spawn the
# real binaries), the reliability suite, then the external-client suite (tests/external/run.sh:
# Python iceoryx2, websockets, schemathesis, Playwright + Debian chromium; tests/external/setup.sh
# installs what it needs, beside the build).
# Usage: tests/run.sh. Exit status non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."

# Each phase's wall time and the reliability figures, printed at the end (docs: the build-and-test-time table).
times=target/phase-times.txt
mkdir -p target
: > "$times"
phase_start=$SECONDS
phase_done() { # $1: the phase that has just ended
  echo "$1: $((SECONDS - phase_start)) s" >>"$times"
  phase_start=$SECONDS
}
figures=target/reliability-figures.txt
: > "$figures"
print_summary() {
  if [ -s "$figures" ]; then
    echo "== reliability figures"
    cat "$figures"
  fi
  echo "== phase times"
  cat "$times"
}
trap print_summary EXIT

# rustfmt and clippy come with the toolchain (rustup's default profile); a toolchain without
# one of them skips its check outside CI and fails in it.
missing() { # $1: the component
  if [ -n "${CI:-}" ]; then
    echo "$1 is missing from the toolchain (rustup component add $1)" >&2
    exit 1
  fi
  echo "SKIPPED: $1 (not in this toolchain)"
}
if cargo fmt --version >/dev/null 2>&1; then
  echo "== cargo fmt --check"
  cargo fmt --all -- --check
else
  missing rustfmt
fi
phase_done "fmt"

# The external suite's installs (chromium, target/pyenv) are network and disk, not CPU: they run
# beside the build, and the external step waits for them.
external=1
if [ "${MAGTRACK_SKIP_EXTERNAL:-}" = 1 ] && [ -z "${CI:-}" ]; then external=0; fi
if [ $external = 1 ]; then
  tests/external/setup.sh >target/external-setup.log 2>&1 &
  setup_pid=$!
fi

# Lints and the test build are one build: clippy-driver is rustc with clippy's lints, and run
# as the workspace's compiler it lints each of our targets while compiling it (`cargo clippy`
# does the same over `cargo check`, which would build every dependency a second time, as
# metadata). CLIPPY_ARGS is how cargo-clippy hands the driver its `-- -D warnings`. Exported, so
# every later cargo command here and in tests/external/run.sh reuses this build.
clippy_driver="$(rustc --print sysroot)/bin/clippy-driver"
if [ -x "$clippy_driver" ] && cargo clippy --version >/dev/null 2>&1; then
  export RUSTC_WORKSPACE_WRAPPER="$clippy_driver"
  export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"
  echo "== cargo test --workspace --all-targets --no-run, linted by clippy-driver (-D warnings)"
else
  missing clippy
  echo "== cargo test --workspace --all-targets --no-run"
fi
# --timings: each crate's compile time, in target/cargo-timings/cargo-timing.html (docs:
# performance.md, build and test time).
cargo test --workspace --all-targets --locked --no-run --timings
phase_done "build and lint (the tests, benches and binaries)"

# The reliability suite (issue 14) runs on its own with its output shown; each case prints one
# figure line, and they are all repeated at the end of this script.
reliability=(
  "magtrack-system-tests:system:losses::under_load_every_published_sample_gets_a_pose_or_is_counted"
  "magtrack-system-tests:system:kills::every_child_killed_ten_times_with_a_recording_active"
  "magtrack-system-tests:system:recording::a_full_disk_stops_the_recording_cleanly_and_the_stream_goes_on"
  "magtrack-system-tests:system:link::board_faults_show_in_the_link_state"
  "magtrack-acquisition:acquisition:sigkill::a_recording_survives_sigkills_in_segments"
  "magtrack-gateway:gateway:streams::fifty_clients_keep_up_and_a_stalled_one_is_closed"
  "magtrack-gateway:gateway:crowd::two_hundred_clients_then_a_thousand_connects"
)
skips=()
for case in "${reliability[@]}"; do skips+=(--skip "${case##*:}"); done
echo "== cargo test --workspace (the reliability suite after it)"
cargo test --workspace --locked -- "${skips[@]}"
phase_done "workspace tests"

echo "== the reliability suite"
for case in "${reliability[@]}"; do
  IFS=: read -r package test name <<<"$case"
  case_name="${name%%::*}"
  log="target/reliability-$case_name.log"
  # --workspace, not -p "$package": -p resolves features for that package alone and rebuilt
  # ~4 min of dependencies in CI; the test names are unique in the workspace.
  cargo test --locked --workspace --test "$test" -- --exact "$name" --nocapture >"$log" 2>&1 || {
    cat "$log"
    echo "reliability case $case_name ($package) FAILED (log above)" >&2
    exit 1
  }
  grep -E '^(losses|kills|disk full|link|reliability|crowd|50 clients)' "$log" | sed "s/^/[$case_name] /" >>"$figures" || true
done
phase_done "reliability suite"

if [ $external = 1 ]; then
  wait "$setup_pid" || { echo "tests/external/setup.sh failed:"; cat target/external-setup.log; }
fi
docs/check.sh # the layering; the guide builds, its links resolve, its runnable blocks run
phase_done "docs"
if [ $external = 0 ]; then
  echo "SKIPPED: the external-client suite (MAGTRACK_SKIP_EXTERNAL=1); run tests/external/run.sh"
  exit 0
fi
echo "== external clients"
tests/external/run.sh
phase_done "external clients"
