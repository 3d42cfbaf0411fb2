"""What OpenTrack's "UDP over network" input receives from magtrack: turn on the OpenTrack
outlet towards a UDP port and print the six values of each datagram (x, y, z in cm, then yaw,
pitch, roll in degrees). With OpenTrack itself, point the outlet at its port (4242) instead and
do not run this receiver on the same port. TOKEN is the one `magtrack up` prints.

usage: python3 opentrack_receiver.py URL TOKEN [PORT] [COUNT]   (default 4242; 10 datagrams)
"""

import socket
import struct
import sys

from magtrack_rest import gaze_reference, rest

url, token = sys.argv[1], sys.argv[2]
port = int(sys.argv[3]) if len(sys.argv) > 3 else 4242
count = int(sys.argv[4]) if len(sys.argv) > 4 else 10
receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
receiver.bind(("127.0.0.1", port))  # port 0: one the system chooses
receiver.settimeout(10)
port = receiver.getsockname()[1]
gaze_reference(url, token)  # source "gaze" (the default) sends gaze yaw/pitch and torsion as roll
print("outlet:", rest(url, token, "PUT", "/outlets/opentrack", {"enabled": True, "address": f"127.0.0.1:{port}"})["target"])
for _ in range(count):
    x, y, z, yaw, pitch, roll = struct.unpack("<6d", receiver.recv(48))
    print(f"x {x:.3f} y {y:.3f} z {z:.3f} cm, yaw {yaw:.2f} pitch {pitch:.2f} roll {roll:.2f} deg")
rest(url, token, "PUT", "/outlets/opentrack", {"enabled": False})
