"""eclipse-zenoh (PyPI) against a running `magtrack up`: the Zenoh outlet is enabled through the
REST API as a peer listening on a loopback port; a subscriber in this process (another Zenoh
session, another process than magtrack's) receives magtrack/<namespace>/poses and …/samples
for 10 s with no gap in `seq`, and the status queryable answers; then the outlet as a client of
a router (a Zenoh session in router mode) reaches a client subscriber of that router with no
gap. Prints one line per check; exit 1 on failure.

usage: zenoh_test.py URL TOKEN NAMESPACE
"""

import json
import socket
import sys
import threading
import time

import zenoh

from magtrack_api import api


def free_tcp_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def gaps(seqs):
    """(missing, not increasing) between consecutive values."""
    missing = sum(b - a - 1 for a, b in zip(seqs, seqs[1:]) if b > a + 1)
    backwards = sum(1 for a, b in zip(seqs, seqs[1:]) if b <= a)
    return missing, backwards


def zenoh_state(url, token):
    return next(o for o in api(url, token, "GET", "/outlets")["outlets"] if o["name"] == "zenoh")


def client_config(mode, endpoint, listen=False):
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints" if listen else "connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def through_a_router(url, token, key):
    """The README's way to many consumers: a router (a Zenoh session in router mode, as zenohd
    is), the outlet its client, and a client subscriber of the router: 5 s of poses, no gap.
    (The outlet publishes only while a subscriber matches, which here it learns via the router.)"""
    router_endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    failures, seqs, lock = [], [], threading.Lock()

    def on_pose(sample):
        with lock:
            seqs.append(json.loads(sample.payload.to_string())["seq"])

    with zenoh.open(client_config("router", router_endpoint, listen=True)):
        state = api(url, token, "PUT", "/outlets/zenoh", {
            "enabled": True, "mode": "client", "connect": [router_endpoint], "listen": [],
            "multicast_scouting": False, "samples": True,
        })
        with zenoh.open(client_config("client", router_endpoint)) as session:
            sub = session.declare_subscriber(key + "poses", on_pose)
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and "subscribers matched" not in state["target"]:
                time.sleep(0.2)
                state = zenoh_state(url, token)
            with lock:
                seqs.clear()
            time.sleep(5)
            sub.undeclare()
    with lock:
        got = list(seqs)
    missing, backwards = gaps(got)
    print(f"through a router: outlet {state['target']}; client subscriber {len(got)} poses in 5 s, "
          f"{missing} missing, {backwards} not increasing")
    if len(got) < 750 or missing or backwards:
        failures.append("through a router: fewer than 750 poses in 5 s, or a gap")
    return failures


def main():
    url, token, namespace = sys.argv[1], sys.argv[2], sys.argv[3]
    key = f"magtrack/{namespace}/"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    failures = []
    state = api(url, token, "PUT", "/outlets/zenoh", {
        "enabled": True, "mode": "peer", "listen": [endpoint], "connect": [],
        "multicast_scouting": False, "samples": True,
    })
    deadline = time.monotonic() + 15
    while not state["enabled"] and time.monotonic() < deadline:
        time.sleep(0.2)
        state = zenoh_state(url, token)
    print(f"zenoh outlet: {state['target']}")
    if not state["enabled"]:
        print(f"FAIL: the Zenoh outlet did not open: {state}")
        return 1

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    poses, samples, lock = [], [], threading.Lock()

    def on_pose(sample):
        with lock:
            poses.append((time.monotonic(), json.loads(sample.payload.to_string()), str(sample.encoding)))

    def on_sample(sample):
        with lock:
            samples.append(json.loads(sample.payload.to_string()))

    with zenoh.open(conf) as session:
        pose_sub = session.declare_subscriber(key + "poses", on_pose)
        sample_sub = session.declare_subscriber(key + "samples", on_sample)
        # Until the outlet sees the subscriber, then 10 s of the stream.
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and "subscribers matched" not in zenoh_state(url, token)["target"]:
            time.sleep(0.2)
        with lock:
            poses.clear()
            samples.clear()
        time.sleep(10)
        pose_sub.undeclare()
        sample_sub.undeclare()
        replies = list(session.get(key + "status"))
        status = json.loads(replies[0].ok.payload.to_string()) if replies and replies[0].ok else None

    with lock:
        got, got_samples = list(poses), list(samples)
    seqs = [p["seq"] for _, p, _ in got]
    missing, backwards = gaps(seqs)
    rate_hz = (len(got) - 1) / (got[-1][0] - got[0][0]) if len(got) > 1 else 0.0
    print(f"zenoh subscriber: {len(got)} poses in 10 s ({rate_hz:.1f}/s), seq {seqs[:1]}…{seqs[-1:]}, "
          f"{missing} missing, {backwards} not increasing; encoding {got[0][2] if got else '?'}")
    if len(got) < 1500 or missing or backwards:
        failures.append("poses: fewer than 1500 in 10 s, or a gap")
    if got and not all({"r_mm", "quaternion_wxyz", "sample_host_utc_ns", "status_name"} <= p.keys() for _, p, _ in got):
        failures.append("poses: a message without the WebSocket's fields")
    if got and "json" not in got[0][2]:
        failures.append(f"poses: encoding {got[0][2]}, expected application/json")
    idx = [s["stream_index"] for s in got_samples]
    s_missing, s_back = gaps(idx)
    print(f"zenoh subscriber: {len(got_samples)} samples, {s_missing} missing, {s_back} not increasing, "
          f"{got_samples[0]['sensor_count'] if got_samples else '?'} sensors each")
    if len(got_samples) < 1500 or s_missing or s_back:
        failures.append("samples: fewer than 1500 in 10 s, or a gap")
    if status is None or not {"acquisition", "tracker", "outlets"} <= status.keys():
        failures.append(f"status queryable: {status!r:.200}")
    else:
        zen = next(o for o in status["outlets"]["outlets"] if o["name"] == "zenoh")
        print(f"zenoh status queryable: acquisition {status['acquisition'].get('measured_rate_hz')} Sa/s, "
              f"zenoh outlet sent {zen['sent']} poses, {zen['samples_sent']} samples, dropped {zen['dropped']}")
    failures += through_a_router(url, token, key)
    off = api(url, token, "PUT", "/outlets/zenoh", {"enabled": False})
    if off["enabled"]:
        failures.append("the outlet did not turn off")
    for f in failures:
        print(f"FAIL: {f}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
