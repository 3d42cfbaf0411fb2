"""Subscribe to magtrack's poses over Zenoh, on this machine or another one. Turns on the Zenoh
outlet (peer mode listening on ENDPOINT, or with --router a client of that Zenoh router) and
prints poses as a subscriber elsewhere would get them. Needs `pip install eclipse-zenoh==1.10.2`.

usage: python3 zenoh_poses.py URL TOKEN ENDPOINT [--router] [COUNT]
  e.g. python3 zenoh_poses.py http://127.0.0.1:8750 TOKEN tcp/127.0.0.1:7447
  (across machines: listen on tcp/0.0.0.0:7447 there, and connect to tcp/THAT_HOST:7447 here)
"""

import json
import sys
import threading
import time

import zenoh

from magtrack_rest import rest

url, token, endpoint = sys.argv[1], sys.argv[2], sys.argv[3]
router = "--router" in sys.argv
rest_args = [a for a in sys.argv[4:] if a != "--router"]
count = int(rest_args[0]) if rest_args else 10
outlet = {"enabled": True, "multicast_scouting": False, "samples": False}
# Peer: magtrack listens on ENDPOINT and we connect to it. Router: both connect to the router,
# which sends every subscriber its copy (many consumers, other networks).
outlet.update({"mode": "client", "connect": [endpoint], "listen": []} if router
              else {"mode": "peer", "listen": [endpoint], "connect": []})
print("outlet:", rest(url, token, "PUT", "/outlets/zenoh", outlet)["target"])
time.sleep(1)  # a peer's session opens in about 0.5 s

conf = zenoh.Config()
conf.insert_json5("mode", '"client"' if router else '"peer"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
got, done = [], threading.Event()


def on_pose(sample):
    got.append(json.loads(sample.payload.to_string()))
    if len(got) >= count:
        done.set()


with zenoh.open(conf) as session:
    subscriber = session.declare_subscriber("magtrack/*/poses", on_pose)  # every system's poses
    done.wait(15)
    subscriber.undeclare()
    status = list(session.get("magtrack/*/status"))
for pose in got[:count]:
    r_mm = [round(v, 3) for v in pose['r_mm']] if pose['r_mm'] else None
    print(f"seq {pose['seq']}: {pose['status_name']}, r_mm {r_mm}")
print("status queryable answered:", bool(status and status[0].ok))
rest(url, token, "PUT", "/outlets/zenoh", {"enabled": False})
sys.exit(0 if len(got) >= count else f"{len(got)} of {count} poses within 15 s")
