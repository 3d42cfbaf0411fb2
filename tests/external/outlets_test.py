"""Third-party receivers of magtrack's outlets against a running `magtrack up`: a UDP receiver
that parses each datagram as OpenTrack's UDP tracker does (six little-endian doubles), and a
python-osc server on VRChat's addresses. Both must receive every locked pose with values that
match the WebSocket stream's, an outlet pointed at nothing must say so while the others carry
on, and the file outlet's CSV must download with its rows. Prints one line per check; exit 1
on failure.

usage: outlets_test.py URL TOKEN
"""

import asyncio
import csv
import io
import json
import math
import socket
import struct
import sys
import threading
import time

import websockets
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import ThreadingOSCUDPServer

from magtrack_api import api


def free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def yaw_pitch(g):
    """The documented mapping: yaw positive right (−y), pitch positive up (+x), forward −z."""
    x, y, z = g
    return math.degrees(math.atan2(-y, -z)), math.degrees(math.atan2(x, math.hypot(y, z)))


def expected_opentrack(pose):
    """OpenTrack's six values from a WebSocket pose (source "gaze", filtered values preferred)."""
    if pose["status"] != 0 or pose.get("gaze") is None:
        return None
    f = pose.get("filtered")
    r = f["r_mm"] if f else pose["r_mm"]
    g = f["gaze"] if f and f.get("gaze") else pose["gaze"]
    t = f["torsion_deg"] if f and f.get("torsion_deg") is not None else pose["torsion_deg"]
    yaw, pitch = yaw_pitch(g)
    return [-r[1] / 10, r[0] / 10, -r[2] / 10, yaw, pitch, t]


async def collect_ws(url, seconds):
    poses = []
    ws_url = url.replace("http://", "ws://") + "/api/v1/stream/poses"
    async with websockets.connect(ws_url, max_size=2**22) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                poses.append(json.loads(await asyncio.wait_for(ws.recv(), timeout=1)))
            except asyncio.TimeoutError:
                pass
    return poses


def close(a, b, tol):
    return all(abs(x - y) <= tol for x, y in zip(a, b))


def main():
    url, token = sys.argv[1], sys.argv[2]
    failures = []
    # A gaze reference, so the gaze outlets have something to send.
    api(url, token, "POST", "/tracker/gaze-reference", {"samples": 50, "direction": [0, 0, -1]})

    # OpenTrack: a plain UDP socket, read as OpenTrack's UDP tracker reads it.
    ot_port = free_udp_port()
    ot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ot.bind(("127.0.0.1", ot_port))
    ot.settimeout(0.2)
    datagrams = []
    # OSC: python-osc's server with VRChat's addresses.
    osc_got = {"pitch_yaw": [], "closed": []}
    dispatcher = Dispatcher()
    dispatcher.map("/tracking/eye/CenterPitchYaw", lambda _a, *args: osc_got["pitch_yaw"].append(args))
    dispatcher.map("/tracking/eye/EyesClosedAmount", lambda _a, *args: osc_got["closed"].append(args))
    osc_port = free_udp_port()
    server = ThreadingOSCUDPServer(("127.0.0.1", osc_port), dispatcher)
    threading.Thread(target=server.serve_forever, daemon=True).start()

    stop = threading.Event()

    def read_opentrack():
        while not stop.is_set():
            try:
                data = ot.recv(1024)
            except socket.timeout:
                continue
            if len(data) == 48:
                datagrams.append(struct.unpack("<6d", data))

    reader = threading.Thread(target=read_opentrack, daemon=True)
    reader.start()
    api(url, token, "PUT", "/outlets/opentrack", {"enabled": True, "address": f"127.0.0.1:{ot_port}", "source": "gaze"})
    api(url, token, "PUT", "/outlets/osc", {"enabled": True, "address": f"127.0.0.1:{osc_port}"})
    time.sleep(0.5)
    datagrams.clear()
    osc_got["pitch_yaw"].clear()
    poses = asyncio.run(collect_ws(url, 4.0))
    time.sleep(0.3)
    expected = [e for e in (expected_opentrack(p) for p in poses) if e is not None]
    # The receivers ran a little longer than the WebSocket: find the WebSocket's first locked
    # pose among the datagrams, then every following one must match in order.
    start = next((i for i, d in enumerate(datagrams) if expected and close(d, expected[0], 1e-9)), None)
    if start is None or len(expected) < 300:
        failures.append(f"opentrack: {len(datagrams)} datagrams, {len(expected)} locked poses, no alignment")
    else:
        matched = sum(1 for d, e in zip(datagrams[start:], expected) if close(d, e, 1e-9))
        print(f"opentrack: {len(datagrams)} datagrams; {matched}/{len(expected)} of the WebSocket's locked poses matched exactly, in order")
        if matched < len(expected) - 2:  # the last one or two may have left after the receiver stopped
            failures.append(f"opentrack: only {matched}/{len(expected)} matched")
    osc = osc_got["pitch_yaw"]
    want = [(-yaw_pitch(p["filtered"]["gaze"] if p.get("filtered") and p["filtered"].get("gaze") else p["gaze"])[1],
             yaw_pitch(p["filtered"]["gaze"] if p.get("filtered") and p["filtered"].get("gaze") else p["gaze"])[0])
            for p in poses if p["status"] == 0 and p.get("gaze") is not None]
    ostart = next((i for i, m in enumerate(osc) if want and close(m, want[0], 1e-3)), None)
    if ostart is None:
        failures.append(f"osc: {len(osc)} messages, none matches the first locked pose")
    else:
        matched = sum(1 for m, w in zip(osc[ostart:], want) if close(m, w, 1e-3))
        rate = len(osc) / 4.3
        print(f"osc: {len(osc)} CenterPitchYaw messages ({rate:.0f}/s), {matched}/{len(want)} matched the WebSocket's gaze (f32); "
              f"{len(osc_got['closed'])} EyesClosedAmount")
        if matched < len(want) - 2:
            failures.append(f"osc: only {matched}/{len(want)} matched")

    # An outlet pointed at nothing: its state says so; the others and the WebSocket carry on.
    dead = free_udp_port()
    api(url, token, "PUT", "/outlets/opentrack", {"enabled": True, "address": f"127.0.0.1:{dead}"})
    before = len(osc_got["pitch_yaw"])
    poses2 = asyncio.run(collect_ws(url, 1.5))
    status = api(url, token, "GET", "/outlets")
    ot_state = next(o for o in status["outlets"] if o["name"] == "opentrack")
    osc_after = len(osc_got["pitch_yaw"]) - before
    print(f"dead address: opentrack {ot_state['dropped']} dropped, last error {ot_state['last_error']!r}; "
          f"osc +{osc_after} messages, WebSocket {len(poses2)} poses")
    if "nothing listens" not in (ot_state["last_error"] or "") or osc_after < 200 or len(poses2) < 250:
        failures.append("dead address: " + json.dumps(ot_state))
    api(url, token, "PUT", "/outlets/opentrack", {"enabled": False})
    api(url, token, "PUT", "/outlets/osc", {"enabled": False})

    # The file outlet: start, 2 s, stop, download.
    name = f"ext-{int(time.time())}.csv"
    api(url, token, "POST", "/outlets/file/start", {"name": name})
    time.sleep(2.0)
    stopped = api(url, token, "POST", "/outlets/file/stop")
    text = api(url, token, "GET", f"/outlets/file/files/{name}").decode()
    rows = list(csv.DictReader(io.StringIO(text)))
    utc = [int(r["host_utc_ns"]) for r in rows if r["host_utc_ns"]]
    now_ns = time.time_ns()
    print(f"file: {len(rows)} rows downloaded (stop said {stopped['rows']}); UTC column within "
          f"{(now_ns - max(utc)) / 1e9:.1f} s of now" if utc else f"file: {len(rows)} rows, no UTC")
    if len(rows) != stopped["rows"] or len(rows) < 300 or not utc or abs(now_ns - max(utc)) > 10e9:
        failures.append(f"file: {len(rows)} rows, stop said {stopped['rows']}")
    stop.set()
    server.shutdown()
    for f in failures:
        print("FAILED:", f)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
