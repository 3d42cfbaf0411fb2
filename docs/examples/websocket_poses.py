"""Print poses from magtrack's WebSocket stream: position (mm), gaze and torsion (degrees).
Needs `pip install websockets`. The stream needs no token on loopback.

usage: python3 websocket_poses.py [URL] [COUNT]     (default http://127.0.0.1:8750, 10 poses)
"""

import asyncio
import json
import sys

import websockets


async def main(url, count):
    stream = url.replace("http://", "ws://").rstrip("/") + "/api/v1/stream/poses?decimate=20"
    async with websockets.connect(stream) as ws:
        for _ in range(count):
            pose = json.loads(await ws.recv())
            if pose["status_name"] != "locked":
                print(f"seq {pose['seq']}: {pose['status_name']}")
                continue
            print(f"seq {pose['seq']}: r_mm {[round(v, 3) for v in pose['r_mm']]}, gaze {pose['gaze']}, "
                  f"torsion_deg {pose['torsion_deg']}, missed {pose['missed']}")


url = sys.argv[1] if len(sys.argv) > 1 else "http://127.0.0.1:8750"
asyncio.run(main(url, int(sys.argv[2]) if len(sys.argv) > 2 else 10))
