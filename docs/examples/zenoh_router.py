"""A Zenoh router for trying the router recipe without installing zenohd: a Zenoh session in
router mode listening on ENDPOINT until Ctrl-C (zenohd does the same, and more, in production:
`zenohd --listen tcp/0.0.0.0:7447`). Needs `pip install eclipse-zenoh==1.10.2`.

usage: python3 zenoh_router.py [ENDPOINT]    (default tcp/127.0.0.1:7447)
"""

import json
import sys
import time

import zenoh

endpoint = sys.argv[1] if len(sys.argv) > 1 else "tcp/127.0.0.1:7447"
conf = zenoh.Config()
conf.insert_json5("mode", '"router"')
conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
with zenoh.open(conf):
    print(f"router listening on {endpoint}", flush=True)
    while True:
        time.sleep(1)
