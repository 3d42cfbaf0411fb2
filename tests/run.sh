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
