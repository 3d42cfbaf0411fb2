#!/usr/bin/env bash
# Installs what the external-client suite and the guide's check need, idempotently: Debian's
# chromium (as root, when missing), the Python clients and mdBook in target/pyenv. tests/run.sh
# starts it in the background beside the build; tests/external/run.sh runs it again (a no-op
# then). Exit non-zero if a part failed.
set -uo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
venv="$root/target/pyenv"
# Pinned where a test depends on the version: iceoryx2's payload layout, Zenoh's protocol,
# schemathesis's CLI and config file (services/gateway/tests/external/schemathesis.toml).
packages=(iceoryx2==0.10.0 websockets schemathesis==4.32.5 playwright python-osc pylsl eclipse-zenoh==1.10.2)
status=0
if [ ! -x /usr/bin/chromium ] && [ "$(id -u)" = 0 ]; then
  echo "== installing Debian's chromium (for the page test)"
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } || status=1
fi
if [ ! -x "$venv/bin/python" ]; then
  mkdir -p "$root/target"
  python3 -m venv "$venv" || { echo "cannot create $venv: apt-get install -y python3-venv" >&2; exit 1; }
fi
"$venv/bin/pip" install --quiet --disable-pip-version-check "${packages[@]}" || status=1
# mdBook for docs/check.sh, pinned by hash (docs/requirements.txt).
"$venv/bin/pip" install --quiet --disable-pip-version-check --require-hashes -r "$root/docs/requirements.txt" || status=1
exit $status
