"""Read poses straight from shared memory (iceoryx2), without the gateway: the lowest latency,
for a program on the same machine. Needs `pip install iceoryx2==0.10.0` and magtrack_iox.py
(tests/external/magtrack_iox.py, the Pose and Sample layouts) beside this file.

usage: python3 iceoryx2_poses.py [NAMESPACE] [COUNT]   (default: no namespace, 10 poses)
"""

import sys
import time

import iceoryx2 as iox2

from magtrack_iox import Pose

namespace = sys.argv[1] if len(sys.argv) > 1 else ""
count = int(sys.argv[2]) if len(sys.argv) > 2 else 10
name = f"{namespace}/magtrack/poses" if namespace else "magtrack/poses"

iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
deadline = time.monotonic() + 30
while True:  # the tracker creates the service when it starts
    try:
        service = node.service_builder(iox2.ServiceName.new(name)).publish_subscribe(Pose).open()
        break
    except Exception:
        if time.monotonic() > deadline:
            sys.exit(f"{name} not found: is `magtrack up` running (with this namespace)?")
        time.sleep(0.2)
subscriber = service.subscriber_builder().create()
got = 0
while got < count:
    sample = subscriber.receive()
    if sample is None:
        time.sleep(0.005)
        continue
    pose = sample.payload().contents
    got += 1
    if pose.status == 0:  # 0 locked, 1 no lock, 2 invalid sample
        print(f"seq {pose.seq}: r_mm {[round(v, 3) for v in pose.r_mm]}, mode {pose.mode}, rms_nt {pose.rms_nt:.1f}")
    else:
        print(f"seq {pose.seq}: status {pose.status}")
