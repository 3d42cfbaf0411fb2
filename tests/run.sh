#!/usr/bin/env bash
# Runs every test of magtrack: the Rust workspace (unit, integration, and the system tests that
# spawn the real binaries), then the external-client suite (tests/external/run.sh: Python
# iceoryx2, Python websockets, schemathesis, Playwright + Debian chromium), which installs what
# it needs. Usage: tests/run.sh. Exit status non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."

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
