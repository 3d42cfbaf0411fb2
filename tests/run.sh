#!/usr/bin/env bash
# Runs every test of magtrack: formatting (rustfmt --check), lints (clippy -D warnings), the
# Rust workspace (unit, integration, and the system tests that spawn the real binaries), then
# the external-client suite (tests/external/run.sh: Python iceoryx2, Python websockets,
# schemathesis, Playwright + Debian chromium), which installs what it needs.
# Usage: tests/run.sh. Exit status non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."

# rustfmt and clippy come with the toolchain (rustup's default profile); a toolchain without
# one of them skips its check outside CI and fails in it.
for tool in fmt clippy; do
  if ! cargo "$tool" --version >/dev/null 2>&1; then
    if [ -n "${CI:-}" ]; then
      echo "cargo $tool is missing from the toolchain (rustup component add $( [ $tool = fmt ] && echo rustfmt || echo clippy ))" >&2
      exit 1
    fi
    echo "SKIPPED: cargo $tool (not in this toolchain)"
    continue
  fi
  if [ "$tool" = fmt ]; then
    echo "== cargo fmt --check"
    cargo fmt --all -- --check
  else
    echo "== cargo clippy --workspace --all-targets -- -D warnings"
    cargo clippy --workspace --all-targets --locked -- -D warnings
  fi
done
# The reliability suite (issue 14) runs on its own with its output shown; each case prints one
# figure line, and they are all repeated at the end of this script.
reliability=(
  "magtrack-system-tests:losses:under_load_every_published_sample_gets_a_pose_or_is_counted"
  "magtrack-system-tests:kills:every_child_killed_ten_times_with_a_recording_active"
  "magtrack-system-tests:recording:a_full_disk_stops_the_recording_cleanly_and_the_stream_goes_on"
  "magtrack-system-tests:link:board_faults_show_in_the_link_state"
  "magtrack-acquisition:sigkill:a_recording_survives_sigkills_in_segments"
  "magtrack-gateway:streams:fifty_clients_keep_up_and_a_stalled_one_is_closed"
  "magtrack-gateway:crowd:two_hundred_clients_then_a_thousand_connects"
)
skips=()
for case in "${reliability[@]}"; do skips+=(--skip "${case##*:}"); done
echo "== cargo test --workspace (the reliability suite after it)"
cargo test --workspace --locked -- "${skips[@]}"

mkdir -p target
figures=target/reliability-figures.txt
: > "$figures"
print_figures() {
  if [ -s "$figures" ]; then
    echo "== reliability figures"
    cat "$figures"
  fi
}
trap print_figures EXIT
echo "== the reliability suite"
for case in "${reliability[@]}"; do
  IFS=: read -r package test name <<<"$case"
  log="target/reliability-$test.log"
  # --workspace, not -p "$package": -p resolves features for that package alone and rebuilt
  # ~4 min of dependencies in CI; the test names are unique in the workspace.
  cargo test --locked --workspace --test "$test" -- --exact "$name" --nocapture >"$log" 2>&1 || {
    cat "$log"
    echo "reliability case $test ($package) FAILED (log above)" >&2
    exit 1
  }
  grep -E '^(losses|kills|disk full|link|reliability|crowd|50 clients)' "$log" | sed "s/^/[$test] /" >>"$figures" || true
done

if [ "${MAGTRACK_SKIP_EXTERNAL:-}" = 1 ] && [ -z "${CI:-}" ]; then
  echo "SKIPPED: the external-client suite (MAGTRACK_SKIP_EXTERNAL=1); run tests/external/run.sh"
  exit 0
fi
if [ ! -x /usr/bin/chromium ] && [ "$(id -u)" = 0 ]; then
  echo "== installing Debian's chromium (for the page test)"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi
echo "== external clients"
tests/external/run.sh
