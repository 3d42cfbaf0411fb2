#!/usr/bin/env bash
# Runs every test of magtrack: formatting and lints (rustfmt, clippy -D warnings), the Rust
# workspace (unit, integration, and the system tests that
# spawn the real binaries), then the external-client suite (tests/external/run.sh: Python
# iceoryx2, Python websockets, schemathesis, Playwright + Debian chromium), which installs what
# it needs. Usage: tests/run.sh. Exit status non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."

# rustfmt and clippy come with the toolchain (rustup's default profile); a toolchain without
# them skips the check outside CI and fails in it.
if cargo fmt --version >/dev/null 2>&1 && cargo clippy --version >/dev/null 2>&1; then
  echo "== cargo fmt --check"
  cargo fmt --all -- --check
  echo "== cargo clippy (warnings are errors)"
  cargo clippy --workspace --all-targets --locked -- -D warnings
elif [ -n "${CI:-}" ]; then
  echo "rustfmt or clippy is missing from the toolchain (rustup component add rustfmt clippy)" >&2
  exit 1
else
  echo "SKIPPED: fmt and clippy (not in this toolchain: rustup component add rustfmt clippy)"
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
