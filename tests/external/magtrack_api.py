"""The gateway's REST API as the external tests call it: one JSON request with the bearer token."""

import json
import urllib.request


def api(url, token, method, path, body=None):
    """`method` `path` (under /api/v1) with `body` as JSON; the reply as JSON, or its bytes."""
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url + "/api/v1" + path, data=data, method=method)
    req.add_header("Authorization", f"Bearer {token}")
    if data is not None:
        req.add_header("Content-Type", "application/json")
    with urllib.request.urlopen(req, timeout=30) as r:
        raw = r.read()
        return json.loads(raw) if r.headers.get_content_type() == "application/json" else raw
