#!/usr/bin/env bash
# Runs every test of magtrack: the Rust workspace (unit, integration and the system tests that
# spawn the real binaries). Usage: tests/run.sh (from anywhere). Exit status non-zero on failure.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo test --workspace"
cargo test --workspace --locked
