#!/usr/bin/env bash
# External clients against the gateway binary and the fakes (examples/fake_services.rs):
# (a) a Python websockets client, (b) schemathesis on the OpenAPI document, (c) Playwright
# driving Debian's chromium through the page. Exits non-zero on any failure.
set -euo pipefail
root="$(cd "$(dirname "$0")/../../../.." && pwd)"
cd "$root"
target="${CARGO_TARGET_DIR:-$root/target}"
venv="$target/pyenv"
artifacts="$target/artifacts"
mkdir -p "$artifacts"
if [ ! -x /usr/bin/chromium ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
fi
if [ ! -x "$venv/bin/schemathesis" ] || [ ! -x "$venv/bin/playwright" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q websockets schemathesis==4.32.5 playwright
fi
# The workspace's test build (as tests/run.sh made it: nothing is rebuilt), which has the
# gateway binary and the fake_services example.
cargo test -q --locked --workspace --no-run 2>/dev/null
ns="gw-external-$$"
work="$(mktemp -d)"
port="${GATEWAY_PORT:-18750}"
token="$(head -c 16 /dev/urandom | od -An -tx1 | tr -d ' \n')"
pids=()
cleanup() {
    for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done
    wait 2>/dev/null || true
    rm -rf "$work"
}
trap cleanup EXIT
"$target/debug/examples/fake_services" "$ns" "$work/recordings" 100 > "$work/fakes.log" 2>&1 &
pids+=($!)
for _ in $(seq 100); do grep -q "fakes ready" "$work/fakes.log" && break; sleep 0.1; done
MAGTRACK_TOKEN="$token" RUST_LOG=warn "$target/debug/magtrack-gateway" --listen "127.0.0.1:$port" \
    --namespace "$ns" --recordings "$work/recordings" --poses "$work/recordings/poses" > "$work/gateway.log" 2>&1 &
gateway=$!
pids+=($gateway)
for _ in $(seq 100); do grep -q "listening http://" "$work/gateway.log" && break; sleep 0.1; done
base="http://127.0.0.1:$port"
curl -fsS "$base/api/v1/status" > /dev/null
failed=0

echo "== (a) websockets client"
"$venv/bin/python" services/gateway/tests/external/ws_client.py "$base" "$token" || failed=1

echo "== (b) schemathesis"
# Every phase, every check, the token on every request. The stateful phase follows the
# document's OpenAPI links (`api::openapi::links()`): a recording started → downloaded while
# written, stopped → downloaded, refined; a refinement job → its progress, cancelled,
# installed; a calibration session → its progress, cancelled or finished → the document it
# returned re-installed → removed; identify → the structure read, installed, cancel; a poses
# file → downloaded, listed, stopped; and read → write → read round trips of the settings
# (acquisition, mode, filter, each outlet). It runs on its own for 60 s (the other phases
# would spend a shared --max-time too) with scenarios of up to 25 steps
# (schemathesis.toml), and has to follow at least 4 in 5 of the links it may (links are
# chosen at random: which ones are left out varies; the router test
# `openapi_links_state_the_flows_and_they_work` follows each flow deterministically).
# Excluded: the WebSocket routes (schemathesis speaks no WebSocket), and on four operations
# the one check that schema-valid data is accepted, as rules that span fields are not in
# their schema, so schema-valid data is rightly refused with 400: the gaze reference (a zero
# `direction` is schema-valid; JSON Schema as utoipa emits it cannot say "not all zero"), the
# structure (each entry's range is in its schema, but not |D| from r12 and r22, |m2| from
# r13, r23, r33, nor "not coplanar": physics::structure::check_plausible), the calibration
# (each offset and matrix entry's range is in its schema, but not the matrix's gains and
# condition number, nor "each sensor index once": physics::calibration::check_correction,
# Calibration::from_doc), and installing a refinement document (its schema is the
# acquisition's type, but not "one correction per sensor position, in sensor order, each
# invertible": RefinementDoc::from_value). Those four get every other check, every phase,
# in a third run with the operations their links lead to. (The filter's document has its
# whole rule in its schema: every check.)
st=("$venv/bin/schemathesis" --config-file services/gateway/tests/external/schemathesis.toml run
    "$base/api/openapi.json" --checks all -H "Authorization: Bearer $token" --no-color)
rest='^(put_structure|set_gaze|calibration_put|refine_install|poses|samples)$'
"${st[@]}" --phases examples,coverage,fuzzing --max-examples 30 --exclude-operation-id-regex "$rest" \
    > "$artifacts/schemathesis.txt" 2>&1 || failed=1
tail -n 20 "$artifacts/schemathesis.txt"
# The profiles' five operations are fuzzed above with every check; in the stateful phase their
# inferred links (PUT, GET, DELETE and apply of one {name}) took its 60 s from the others: 38 of
# 48 links were followed (the rule is 4 in 5). The router test follows their flow
# (`profiles_are_kept_applied_and_deleted_with_the_token`).
profiles='list|get_profile|put_profile|delete_profile|apply_profile'
"${st[@]}" --phases stateful --max-time 60 --exclude-operation-id-regex "^(put_structure|set_gaze|calibration_put|refine_install|poses|samples|$profiles)$" \
    > "$artifacts/schemathesis-stateful.txt" 2>&1 || failed=1
tail -n 20 "$artifacts/schemathesis-stateful.txt"
"${st[@]}" --phases examples,coverage,fuzzing,stateful --max-examples 30 --exclude-checks positive_data_acceptance \
    --include-operation-id-regex '^(put_structure|set_gaze|calibration_put|refine_install|get_structure|clear_gaze|identify|calibration_get|calibration_delete|calibration_finish|calibration_start)$' \
    > "$artifacts/schemathesis-gaze.txt" 2>&1 || failed=1
tail -n 20 "$artifacts/schemathesis-gaze.txt"
for f in schemathesis-stateful schemathesis-gaze; do
    links="$(grep -m1 'API Links:' "$artifacts/$f.txt" || true)"
    echo "$f: ${links:-no API Links line}"
    counts="$(echo "$links" | sed -nE 's/.*API Links: *([0-9]+) covered \/ ([0-9]+) selected.*/\1 \2/p')"
    read -r covered selected <<< "${counts:-0 1}"
    [ $((covered * 5)) -ge $((selected * 4)) ] || { echo "$f: only $covered of $selected links followed"; failed=1; }
done

echo "== (c) playwright + chromium"
"$venv/bin/python" services/gateway/tests/external/page_test.py "$base" "$token" "$artifacts/page.png" || failed=1
cp "$work/fakes.log" "$artifacts/fakes.log"
grep -qE 'set_config.*"rate_hz":50[,}]' "$work/fakes.log" && echo "fake acquisition saw set_config rate_hz=50" || { echo "set_config not seen by the fake"; failed=1; }

echo "== graceful shutdown"
ws_pid=""
"$venv/bin/python" - "$base" "$token" > "$work/close.txt" 2>&1 <<'PY' &
import asyncio, sys, websockets
async def main():
    async with websockets.connect(sys.argv[1].replace("http://", "ws://") + "/api/v1/stream/poses") as ws:
        print("connected", flush=True)
        try:
            while True:
                await ws.recv()
        except websockets.exceptions.ConnectionClosed as e:
            print("closed", e.rcvd.code if e.rcvd else None, flush=True)
asyncio.run(main())
PY
ws_pid=$!
for _ in $(seq 50); do grep -q connected "$work/close.txt" && break; sleep 0.1; done
start=$(date +%s.%N)
kill -TERM "$gateway"
wait "$gateway" || true
end=$(date +%s.%N)
wait "$ws_pid" || true
elapsed=$(echo "$end - $start" | bc)
echo "gateway exited ${elapsed}s after SIGTERM; client saw: $(tail -n1 "$work/close.txt")"
grep -q "closed 1001" "$work/close.txt" || { echo "client not closed with 1001"; failed=1; }
[ "$(echo "$elapsed < 5" | bc)" = 1 ] || { echo "shutdown too slow"; failed=1; }

if [ "$failed" != 0 ]; then echo "external tests FAILED"; exit 1; fi
echo "external tests passed"
