#!/usr/bin/env bash
# Runs every test of magtrack: formatting (rustfmt --check), the Rust workspace (unit,
# integration, and the system tests that
# spawn the real binaries), then the external-client suite (tests/external/run.sh: Python
# iceoryx2, Python websockets, schemathesis, Playwright + Debian chromium), which installs what
# it needs. Usage: tests/run.sh. Exit status non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."

# rustfmt comes with the toolchain (rustup's default profile); a toolchain without it skips the
# check outside CI and fails in it. Clippy is not run here: from scratch it is a second full build
# of every dependency (21 min on this VM in a slow session); `cargo clippy --workspace
# --all-targets -- -D warnings` is clean and is the lint command for developers.
if cargo fmt --version >/dev/null 2>&1; then
  echo "== cargo fmt --check"
  cargo fmt --all -- --check
elif [ -n "${CI:-}" ]; then
  echo "rustfmt is missing from the toolchain (rustup component add rustfmt)" >&2
  exit 1
else
  echo "SKIPPED: cargo fmt --check (rustfmt is not in this toolchain: rustup component add rustfmt)"
fi
echo "== cargo test --workspace"
cargo test --workspace --locked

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
