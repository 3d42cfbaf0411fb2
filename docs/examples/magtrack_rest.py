"""magtrack's REST API in a few lines (standard library only): the examples beside this file
import it. `rest(url, token, "PUT", "/outlets/osc", {"enabled": True})` returns the reply's JSON."""

import json
import urllib.request


def rest(url, token, method, path, body=None):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url.rstrip("/") + "/api/v1" + path, data=data, method=method)
    req.add_header("Authorization", f"Bearer {token}")
    if data is not None:
        req.add_header("Content-Type", "application/json")
    with urllib.request.urlopen(req, timeout=30) as reply:
        return json.loads(reply.read())


def gaze_reference(url, token, samples=50):
    """Take the next `samples` poses as a fixation straight ahead (−z, the array's forward):
    gaze, torsion and the outlets that send them need one."""
    return rest(url, token, "POST", "/tracker/gaze-reference", {"samples": samples, "direction": [0, 0, -1]})
