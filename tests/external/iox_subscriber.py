"""A third-party client: subscribe to magtrack/samples and magtrack/poses with the PyPI iceoryx2
package and check what arrives. Prints one JSON summary line; exit 1 on failure.

usage: iox_subscriber.py NAMESPACE [--count N] [--timeout S]
"""

import argparse
import json
import math
import sys
import time

import iceoryx2 as iox2

from magtrack_iox import Pose, Sample


def service(node, name, payload):
    return node.service_builder(iox2.ServiceName.new(name)).publish_subscribe(payload).open()


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("namespace")
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--timeout", type=float, default=20.0)
    args = parser.parse_args()
    prefix = f"{args.namespace}/" if args.namespace else ""
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    deadline = time.monotonic() + args.timeout
    subs = {}
    while time.monotonic() < deadline and len(subs) < 2:
        for key, payload in (("samples", Sample), ("poses", Pose)):
            if key not in subs:
                try:
                    subs[key] = service(node, f"{prefix}magtrack/{key}", payload).subscriber_builder().create()
                except Exception:  # not created yet by its publisher
                    pass
        time.sleep(0.1)
    if len(subs) < 2:
        print(json.dumps({"ok": False, "error": f"services not found: {sorted(set(['samples', 'poses']) - set(subs))}"}))
        return 1
    samples, poses = [], []
    while time.monotonic() < deadline and (len(samples) < args.count or len(poses) < args.count):
        for key, out in (("samples", samples), ("poses", poses)):
            while True:
                s = subs[key].receive()
                if s is None:
                    break
                c = s.payload().contents
                if key == "samples":
                    out.append((c.seq, c.sensor_count, [list(c.field_ut[k]) for k in range(c.sensor_count)]))
                else:
                    out.append((c.seq, c.status, c.mode, list(c.r_mm), list(c.quaternion_wxyz), c.rms_nt))
        time.sleep(0.002)
    locked = [p for p in poses if p[1] == 0]
    ok = len(samples) >= args.count and len(locked) >= args.count // 2
    # Values must be physical: fields within the ±500 µT range and not all equal; quaternions unit.
    fields_ok = all(all(abs(v) < 500 for b in s[2] for v in b) for s in samples) and len({s[2][0][0] for s in samples}) > 1
    quats_ok = all(abs(math.sqrt(sum(q * q for q in p[4])) - 1) < 1e-9 for p in locked)
    seqs = [s[0] for s in samples]
    gaps = sum(1 for a, b in zip(seqs, seqs[1:]) if b != a + 1)
    summary = {
        "ok": bool(ok and fields_ok and quats_ok),
        "samples": len(samples),
        "poses": len(poses),
        "locked": len(locked),
        "sample_gaps": gaps,
        "sensors": samples[0][1] if samples else None,
        "fields_plausible": fields_ok,
        "unit_quaternions": quats_ok,
        "last_r_mm": locked[-1][3] if locked else None,
        "last_rms_nt": locked[-1][5] if locked else None,
    }
    print(json.dumps(summary))
    return 0 if summary["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
