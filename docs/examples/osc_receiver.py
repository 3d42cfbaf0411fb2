"""What VRChat receives from magtrack over OSC: turn on the OSC outlet towards a UDP port and
print the eye-tracking messages (/tracking/eye/CenterPitchYaw: pitch, yaw in degrees; and
/tracking/eye/EyesClosedAmount). With VRChat itself, leave the outlet's default address
(127.0.0.1:9000, VRChat's port) and do not run this. Needs `pip install python-osc`.

usage: python3 osc_receiver.py URL TOKEN [PORT] [COUNT]   (default 9000; 10 messages)
"""

import sys
import threading

from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import ThreadingOSCUDPServer

from magtrack_rest import gaze_reference, rest

url, token = sys.argv[1], sys.argv[2]
port = int(sys.argv[3]) if len(sys.argv) > 3 else 9000
count = int(sys.argv[4]) if len(sys.argv) > 4 else 10
got, done = [], threading.Event()


def on_message(address, *values):
    got.append((address, values))
    if len(got) >= count:
        done.set()


dispatcher = Dispatcher()
dispatcher.map("/tracking/eye/*", on_message)
server = ThreadingOSCUDPServer(("127.0.0.1", port), dispatcher)  # port 0: one the system chooses
port = server.server_address[1]
threading.Thread(target=server.serve_forever, daemon=True).start()
gaze_reference(url, token)  # CenterPitchYaw is sent only with a gaze reference
print("outlet:", rest(url, token, "PUT", "/outlets/osc", {"enabled": True, "address": f"127.0.0.1:{port}"})["target"])
done.wait(10)
rest(url, token, "PUT", "/outlets/osc", {"enabled": False})
server.shutdown()
for address, values in got[:count]:
    print(address, [round(v, 3) for v in values])
sys.exit(0 if len(got) >= count else f"{len(got)} of {count} messages within 10 s")
