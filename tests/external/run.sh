#!/usr/bin/env bash
# The external-client suite: third-party clients against the real system.
#  1. Against a running `magtrack up` (simulated board): Python's iceoryx2 (PyPI) subscribes to
#     magtrack/samples and magtrack/poses and checks the values; an OpenTrack-style UDP receiver
#     and python-osc receive the outlets' poses (checked against the WebSocket stream) and the
#     file outlet's CSV downloads; pylsl reads the LSL streams; eclipse-zenoh subscribes to the
#     Zenoh outlet; Playwright drives the page (its readouts, gaze reference, filter), and the
#     page's calibration wizard on a second `magtrack up --scenario calibration`.
#  2. The gateway's suite (services/gateway/tests/external/run.sh): Python websockets,
#     schemathesis against /api/openapi.json, Playwright driving Debian's chromium.
# It installs what it needs: a Python virtual environment under target/pyenv, and chromium
# from Debian when missing. With CI=true a part that cannot run is a failure; otherwise it is
# skipped with the command that would install it.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
venv="$root/target/pyenv"
ci="${CI:-}"
failed=0
passed=0

skip_or_fail() { # $1: what, $2: how to install
  if [ -n "$ci" ]; then echo "FAIL: $1 cannot run (CI=true): $2"; exit 1; fi
  echo "SKIPPED: $1 — install with: $2"
}

"$root/tests/external/setup.sh" || skip_or_fail "the Python clients or chromium" "tests/external/setup.sh (its output names the part)"

# 1. Against the real system, `magtrack up` on the simulated board: Python's iceoryx2
#    subscribes to samples and poses; Playwright drives the page in chromium, and a rate change
#    made there must reach the simulated board (the acquisition then measures the new rate).
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c "import iceoryx2" 2>/dev/null; then
  # The workspace's test build (the one tests/run.sh made, so nothing is rebuilt: a narrower
  # build would resolve other features and compile much of the workspace again).
  cargo test --quiet --locked --workspace --no-run 2>/dev/null
  work="$(mktemp -d)"
  ns="ext-up-$$"
  # LSL: the liblsl that the pylsl wheel ships, for magtrack's outlet and the inlet alike, both
  # resolving on this machine only (no multicast or broadcast beyond it).
  printf '[multicast]\nResolveScope = machine\n[ports]\nIPv6 = disable\n' > "$work/lsl_api.cfg"
  export LSLAPICFG="$work/lsl_api.cfg"
  MAGTRACK_LIBLSL="$("$venv/bin/python" -c 'import os, pylsl; print(os.path.join(os.path.dirname(pylsl.__file__), "lib", "liblsl.so"))' 2>/dev/null || true)"
  export MAGTRACK_LIBLSL
  (cd "$work" && XDG_STATE_HOME="$work/state" exec "$root/target/debug/magtrack" up --namespace "$ns" --listen 127.0.0.1:0 >"$work/up.out" 2>"$work/up.err") &
  up_pid=$!
  trap 'kill -INT $up_pid 2>/dev/null || true; wait $up_pid 2>/dev/null || true' EXIT
  if out="$(cd tests/external && "$venv/bin/python" iox_subscriber.py "$ns" --count 400 --timeout 40)"; then
    echo "python iceoryx2 subscriber: $out"; passed=$((passed + 1))
  else
    echo "python iceoryx2 subscriber FAILED: $out"; tail -20 "$work/up.err"; failed=$((failed + 1))
  fi
  for _ in $(seq 100); do grep -q "^magtrack: token " "$work/up.out" && break; sleep 0.1; done
  url="$(sed -n 's|^magtrack: page \(http://[^/]*\)/.*|\1|p' "$work/up.out" | head -1)"
  token="$(sed -n 's/^magtrack: token //p' "$work/up.out" | head -1)"
  # The outlets (before the page test, which lowers the rate): an OpenTrack-style UDP receiver
  # and python-osc against the running system, values checked against the WebSocket stream.
  if [ -n "$url" ] && "$venv/bin/python" -c "import pythonosc, websockets" 2>/dev/null; then
    if (cd tests/external && "$venv/bin/python" outlets_test.py "$url" "$token"); then
      passed=$((passed + 1))
    else
      echo "outlets test FAILED"; tail -20 "$work/up.err"; failed=$((failed + 1))
    fi
  else
    skip_or_fail "the outlets test" "$venv/bin/pip install python-osc websockets"
  fi
  # Lab Streaming Layer: pylsl resolves both streams and reads 10 s of poses (after the outlets
  # test, which set the gaze reference the gaze stream needs).
  if [ -n "$url" ] && [ -f "$MAGTRACK_LIBLSL" ] && "$venv/bin/python" -c "import pylsl" 2>/dev/null; then
    if (cd tests/external && "$venv/bin/python" lsl_test.py "$url" "$token"); then
      passed=$((passed + 1))
    else
      echo "LSL test FAILED"; tail -20 "$work/up.err"; failed=$((failed + 1))
    fi
  else
    skip_or_fail "the LSL test" "$venv/bin/pip install pylsl"
  fi
  # Zenoh: a subscriber of eclipse-zenoh (PyPI) in this process receives the poses and samples.
  if [ -n "$url" ] && "$venv/bin/python" -c "import zenoh" 2>/dev/null; then
    if (cd tests/external && "$venv/bin/python" zenoh_test.py "$url" "$token" "$ns"); then
      passed=$((passed + 1))
    else
      echo "Zenoh test FAILED"; tail -20 "$work/up.err"; failed=$((failed + 1))
    fi
  else
    skip_or_fail "the Zenoh test" "$venv/bin/pip install eclipse-zenoh==1.10.2"
  fi
  # The guide's recipes, run as written (docs/examples/, included in the guide's pages): each
  # turns its outlet on over REST, prints a few poses as a user would see them, and exits 0.
  free_port() { "$venv/bin/python" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
  recipe() { # $1: what it needs importable, then the command (run in docs/examples)
    local needs="$1"; shift
    if [ -z "$url" ] || ! "$venv/bin/python" -c "import $needs" 2>/dev/null; then
      skip_or_fail "the recipe $1" "$venv/bin/pip install $needs"; return
    fi
    if out="$(cd docs/examples && PYTHONPATH="$root/tests/external" timeout 60 "$venv/bin/python" "$@" 2>&1)"; then
      echo "recipe $1: $(echo "$out" | tail -1)"; passed=$((passed + 1))
    else
      echo "recipe $1 FAILED:"; echo "$out" | tail -20; failed=$((failed + 1))
    fi
  }
  recipe websockets websocket_poses.py "$url" 5
  recipe iceoryx2 iceoryx2_poses.py "$ns" 5
  recipe pythonosc osc_receiver.py "$url" "$token" 0 5
  recipe websockets opentrack_receiver.py "$url" "$token" 0 5
  if [ -f "$MAGTRACK_LIBLSL" ]; then recipe pylsl lsl_poses.py "$url" "$token" 5; else skip_or_fail "the recipe lsl_poses.py" "$venv/bin/pip install pylsl"; fi
  recipe zenoh zenoh_poses.py "$url" "$token" "tcp/127.0.0.1:$(free_port)" 5
  if "$venv/bin/python" -c "import zenoh" 2>/dev/null; then
    router="tcp/127.0.0.1:$(free_port)"
    (cd docs/examples && exec "$venv/bin/python" zenoh_router.py "$router" >/dev/null 2>&1) &
    router_pid=$!
    sleep 1
    recipe zenoh zenoh_poses.py "$url" "$token" "$router" --router 5
    kill $router_pid 2>/dev/null || true; wait $router_pid 2>/dev/null || true
  fi
  if [ -x /usr/bin/chromium ] && "$venv/bin/python" -c "import playwright" 2>/dev/null && [ -n "$url" ]; then
    mkdir -p target/artifacts
    if "$venv/bin/python" services/gateway/tests/external/page_test.py "$url" "$token" target/artifacts/page-live.png --real; then
      sleep 3
      if "$venv/bin/python" - "$url" <<'PY'
import json, sys, urllib.request
status = json.load(urllib.request.urlopen(sys.argv[1] + "/api/v1/status"))
acq = status["acquisition"]["status"]
rate = acq["measured_rate_hz"]
print(f"the simulated board now streams at {rate:.1f} Sa/s (config {acq['config']})")
sys.exit(0 if 45 <= rate <= 55 and acq["config"]["rate_hz"] == 50 else 1)
PY
      then passed=$((passed + 1)); else echo "the rate change did not reach the simulated board"; failed=$((failed + 1)); fi
    else
      echo "page test against the real system FAILED"; tail -20 "$work/up.err"; failed=$((failed + 1))
    fi
  else
    skip_or_fail "the page test against magtrack up" "apt-get install -y chromium; $venv/bin/pip install playwright"
  fi
  kill -INT $up_pid; wait $up_pid || true
  trap - EXIT
  rm -rf "$work"
  # `magtrack up` of the simulator's SCENARIO at 4× in $work (its state folder there too), its
  # page's address in $url and token in $token.
  page_up() {
    (cd "$work" && XDG_STATE_HOME="$work/state" exec "$root/target/debug/magtrack" up --namespace "ext-$1-$$" --listen 127.0.0.1:0 --scenario "$1" --speed 4 \
      >"$work/up.out" 2>"$work/up.err") &
    up_pid=$!
    trap 'kill -INT $up_pid 2>/dev/null || true; wait $up_pid 2>/dev/null || true' EXIT
    for _ in $(seq 200); do grep -q "^magtrack: page " "$work/up.out" && break; sleep 0.1; done
    url="$(sed -n 's|^magtrack: page \(http://[^/]*\)/.*|\1|p' "$work/up.out" | head -1)"
    token="$(sed -n 's/^magtrack: token //p' "$work/up.out" | head -1)"
  }
  page_down() {
    kill -INT $up_pid; wait $up_pid || true
    trap - EXIT
    rm -rf "$work"
  }
  # The page's calibration wizard, on a second, short `magtrack up` of the simulator's
  # calibration motion (no magnets, the array tumbling in a uniform field), the board's clock
  # 4× real time so the orientations a finish needs come within seconds: one session run to the
  # end from the page, a second one cancelled.
  if [ -x /usr/bin/chromium ] && "$venv/bin/python" -c "import playwright" 2>/dev/null; then
    work="$(mktemp -d)"
    page_up calibration
    if [ -n "$url" ] && timeout 180 "$venv/bin/python" services/gateway/tests/external/page_test.py "$url" "$token" \
        target/artifacts/page-wizard.png --wizard; then
      passed=$((passed + 1))
    else
      echo "page wizard test against magtrack up --scenario calibration FAILED"; tail -20 "$work/up.err"; failed=$((failed + 1))
    fi
    page_down
    # The page's self-calibration wizard on the simulator's `refine` board (residues its factory
    # calibration does not know): record with the excitation shown, refine, install; then
    # `magtrack up` again on the same state folder, where the refinement must be in effect again.
    work="$(mktemp -d)"
    page_up refine
    if [ -n "$url" ] && timeout 420 "$venv/bin/python" services/gateway/tests/external/page_test.py "$url" "$token" \
        target/artifacts/page-selfcal.png --selfcal; then
      kill -INT $up_pid; wait $up_pid || true
      page_up refine
      if [ -n "$url" ] && timeout 120 "$venv/bin/python" services/gateway/tests/external/page_test.py "$url" "$token" \
          target/artifacts/page-selfcal.png --selfcal-restarted; then
        passed=$((passed + 1))
      else
        echo "the self-calibration installed from the page was not in effect after a restart"; tail -20 "$work/up.err"; failed=$((failed + 1))
      fi
    else
      echo "page self-calibration test against magtrack up --scenario refine FAILED"; tail -20 "$work/up.err"; failed=$((failed + 1))
    fi
    page_down
  else
    skip_or_fail "the page wizard tests against magtrack up" "apt-get install -y chromium; $venv/bin/pip install playwright"
  fi
else
  skip_or_fail "the Python iceoryx2 subscriber" "$venv/bin/pip install iceoryx2==0.10.0"
fi

# 2. The analysis report in headless chromium (a screenshot kept in target/artifacts).
if [ -x /usr/bin/chromium ]; then
  cargo test --quiet --locked --workspace --no-run 2>/dev/null
  work="$(mktemp -d)"
  mkdir -p target/artifacts
  target/debug/magtrack-simulator --scenario helical --csv "$work/samples.csv" --samples 3000 --rate 100 2>/dev/null
  target/debug/magtrack analyze "$work/samples.csv" --out "$work/report" 2>/dev/null
  chromium --headless --no-sandbox --disable-gpu --disable-background-networking --disable-component-update \
    --disable-sync --no-first-run --user-data-dir="$work/chrome" --window-size=1400,2000 \
    --screenshot="$root/target/artifacts/analyze-report.png" "file://$work/report/index.html" >/dev/null 2>&1 || true
  size=$(stat -c %s target/artifacts/analyze-report.png 2>/dev/null || echo 0)
  if [ "$size" -gt 50000 ]; then
    echo "analysis report rendered in chromium: target/artifacts/analyze-report.png ($size bytes)"; passed=$((passed + 1))
  else
    echo "analysis report screenshot FAILED ($size bytes)"; failed=$((failed + 1))
  fi
  rm -rf "$work"
else
  skip_or_fail "the report screenshot" "apt-get install -y chromium"
fi

# 3. The gateway's clients against its fakes (every route and error path, schemathesis).
if [ -x services/gateway/tests/external/run.sh ]; then
  if services/gateway/tests/external/run.sh; then passed=$((passed + 1)); else failed=$((failed + 1)); fi
fi
echo "external: $passed passed, $failed failed"
[ "$failed" = 0 ]
