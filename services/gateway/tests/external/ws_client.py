"""Reads 100 poses from the gateway with the `websockets` library and checks their shape."""
import asyncio, json, sys

async def main(base, token):
    url = base.replace("http://", "ws://") + "/api/v1/stream/poses?token=" + token
    seqs = []
    async with websockets.connect(url) as ws:
        while len(seqs) < 100:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
            for key in ("missed", "seq", "fit_done_monotonic_ns", "r_mm", "b_geo_ut", "euler_zxz_mrad", "rms_nt", "status"):
                assert key in msg, f"{key} missing: {msg}"
            assert len(msg["r_mm"]) == 3
            seqs.append(msg["seq"])
    gaps = sum(1 for a, b in zip(seqs, seqs[1:]) if b != a + 1)
    print(f"ws_client: 100 poses, seq {seqs[0]}..{seqs[-1]}, gaps {gaps}")
    assert gaps == 0, "gaps in the stream"
    # A wrong token is refused at the handshake.
    try:
        async with websockets.connect(base.replace("http://", "ws://") + "/api/v1/stream/poses?token=wrong"):
            raise AssertionError("wrong token accepted")
    except websockets.exceptions.InvalidStatus as e:
        assert e.response.status_code == 401, e
    # A foreign Origin is refused.
    try:
        async with websockets.connect(base.replace("http://", "ws://") + "/api/v1/stream/poses", origin="http://evil.example"):
            raise AssertionError("foreign origin accepted")
    except websockets.exceptions.InvalidStatus as e:
        assert e.response.status_code == 403, e
    print("ws_client: wrong token → 401, foreign Origin → 403")

import websockets
asyncio.run(main(sys.argv[1], sys.argv[2]))
