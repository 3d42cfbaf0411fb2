"""Turn on magtrack's Lab Streaming Layer outlet and read its streams as LabRecorder would.
Needs `pip install pylsl` (its wheel ships liblsl, which magtrack's outlet loads too: see the
LSL recipe). TOKEN is the one `magtrack up` prints.

usage: python3 lsl_poses.py URL TOKEN [COUNT]    (default 10 samples of each stream)
"""

import sys

import pylsl

from magtrack_rest import gaze_reference, rest

url, token = sys.argv[1], sys.argv[2]
count = int(sys.argv[3]) if len(sys.argv) > 3 else 10
print("outlet:", rest(url, token, "PUT", "/outlets/lsl", {"enabled": True})["target"])
gaze_reference(url, token)  # the gaze stream is NaN (confidence 0) until one is set
for kind in ("MoCap", "Gaze"):  # streams "magtrack pose" and "magtrack gaze"
    streams = pylsl.resolve_byprop("type", kind, minimum=1, timeout=10)
    if not streams:
        sys.exit(f"no {kind} stream: see the outlet's last_error in GET /api/v1/outlets")
    inlet = pylsl.StreamInlet(streams[0])
    info = inlet.info(timeout=5)
    ch = info.desc().child("channels").child("channel")
    labels = []
    while not ch.empty():
        labels.append(f"{ch.child_value('label')} ({ch.child_value('unit')})")
        ch = ch.next_sibling("channel")
    print(f"{info.name()}: {info.nominal_srate()} Hz, channels {', '.join(labels)}")
    for _ in range(count):
        sample, timestamp = inlet.pull_sample(timeout=5)
        if sample is None:
            sys.exit(f"{info.name()}: no sample within 5 s")
        print(f"  {timestamp:.4f}: {[round(v, 4) for v in sample]}")
# A demonstration ends here; for LabRecorder, leave the outlet on (or enable it in the
# configuration file) instead.
rest(url, token, "PUT", "/outlets/lsl", {"enabled": False})
