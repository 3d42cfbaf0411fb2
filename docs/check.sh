#!/usr/bin/env bash
# The guide's check (tests/run.sh runs it before the external clients): the workspace's
# layering (docs/check_layers.py), then the guide builds with mdBook, no internal link or
# #anchor is broken, and every ```sh,runnable block runs (docs/check_docs.py). It uses the
# debug binaries the workspace tests built. mdBook: the one on PATH if it is this version, else
# PyPI's wheel of it, pinned by hash, in target/pyenv (Debian 12 has no package of it, and
# building it costs minutes: docs/decisions/2026-12-19-mdbook.md).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
mdbook_version=0.5.4

echo "== layering (docs/check_layers.py)"
python3 docs/check_layers.py "$root"

mdbook="$(command -v mdbook || true)"
if [ -z "$mdbook" ] || ! "$mdbook" --version | grep -q "v$mdbook_version"; then
  # The Python environment the external suite uses (tests/external/run.sh) holds mdBook too.
  venv="$root/target/pyenv"
  mdbook="$venv/bin/mdbook"
  if ! [ -x "$mdbook" ] || ! "$mdbook" --version | grep -q "v$mdbook_version"; then
    echo "== installing mdBook $mdbook_version into target/pyenv (docs/requirements.txt)"
    { [ -x "$venv/bin/python" ] || python3 -m venv "$venv"; } &&
      "$venv/bin/pip" install --quiet --disable-pip-version-check --require-hashes -r docs/requirements.txt || {
        if [ -n "${CI:-}" ]; then echo "docs: cannot install mdBook (CI=true)" >&2; exit 1; fi
        echo "SKIPPED: the guide's build and checks — install with: python3 -m venv target/pyenv && target/pyenv/bin/pip install --require-hashes -r docs/requirements.txt"
        exit 0
      }
  fi
fi
echo "== the guide: $("$mdbook" --version), build, links, runnable blocks"
book="$root/target/guide"
rm -rf "$book"
mkdir -p "$root/target"
if ! "$mdbook" build docs --dest-dir "$book" >"$root/target/guide-build.log" 2>&1 || ! [ -f "$book/index.html" ]; then
  cat "$root/target/guide-build.log"
  echo "docs: the guide did not build" >&2
  exit 1
fi
# A warning (an unresolved include, a missing chapter file) is a failure too.
if grep -E 'WARN|ERROR' "$root/target/guide-build.log"; then
  echo "docs: mdBook warned (above)" >&2
  exit 1
fi
python3 docs/check_docs.py "$root" "$book"
