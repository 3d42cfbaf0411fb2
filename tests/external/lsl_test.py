"""A Lab Streaming Layer consumer (pylsl, whose wheel ships liblsl) against a running `magtrack up`
with the LSL outlet enabled (and its raw-field stream): the three streams resolve by type, the channel metadata is as documented,
and the pose stream gives >= 2,000 samples at the nominal rate with no gap, timestamps monotonic
and within 10 ms of local_clock() at arrival (p99; the maximum is printed). Prints one line per check; exit 1 on failure.
LSLAPICFG must name a configuration with ResolveScope = machine (no traffic off this machine).

usage: lsl_test.py URL TOKEN
"""

import sys

import pylsl

from magtrack_api import api


def channels(info):
    out = []
    ch = info.desc().child("channels").child("channel")
    while not ch.empty():
        out.append((ch.child_value("label"), ch.child_value("unit"), ch.child_value("type")))
        ch = ch.next_sibling("channel")
    return out


def main():
    url, token = sys.argv[1], sys.argv[2]
    failures = []
    state = api(url, token, "PUT", "/outlets/lsl", {"enabled": True, "field": True})
    print(f"lsl outlet: {state['target']}")
    infos = {}
    for kind in ("MoCap", "Gaze", "MagneticField"):
        found = pylsl.resolve_byprop("type", kind, minimum=1, timeout=10)
        if not found:
            failures.append(f"no {kind} stream resolved")
            continue
        infos[kind] = found[0]
    if failures:
        print("FAILED:", failures, api(url, token, "GET", "/outlets")["outlets"][0])
        return 1
    mocap, gaze = infos["MoCap"], infos["Gaze"]
    want_pose = [("r_x", "millimeters", "PositionX"), ("r_y", "millimeters", "PositionY"), ("r_z", "millimeters", "PositionZ"),
                 ("q_w", "quaternion", "OrientationW"), ("q_x", "quaternion", "OrientationX"),
                 ("q_y", "quaternion", "OrientationY"), ("q_z", "quaternion", "OrientationZ")]
    inlet = pylsl.StreamInlet(mocap, max_buflen=30)
    gaze_inlet = pylsl.StreamInlet(gaze, max_buflen=30)
    full_pose, full_gaze = inlet.info(timeout=5), gaze_inlet.info(timeout=5)
    got_pose, got_gaze = channels(full_pose), channels(full_gaze)
    rate = full_pose.nominal_srate()
    print(f"streams: {full_pose.name()} ({full_pose.source_id()}, {rate} Hz, {full_pose.channel_count()} ch), "
          f"{full_gaze.name()} ({full_gaze.source_id()}, {full_gaze.channel_count()} ch: {[c[0] for c in got_gaze]})")
    if got_pose != want_pose:
        failures.append(f"pose channels {got_pose}")
    if [c[0] for c in got_gaze] != ["gaze_x", "gaze_y", "gaze_z", "torsion", "head_tilt_pitch", "head_tilt_roll", "confidence"]:
        failures.append(f"gaze channels {got_gaze}")
    if rate <= 0:
        failures.append(f"nominal rate {rate}")
    want = max(2000, int(rate * 10))
    stamps, lags = [], []
    deadline = pylsl.local_clock() + want / max(rate, 1) + 20
    inlet.open_stream(timeout=5)
    # The first samples may be the outlet's buffer: read from the live edge on.
    inlet.pull_chunk(timeout=0.5, max_samples=100000)
    while len(stamps) < want and pylsl.local_clock() < deadline:
        sample, ts = inlet.pull_sample(timeout=1.0)
        if sample is None:
            continue
        lags.append(pylsl.local_clock() - ts)
        stamps.append(ts)
    gsample, _ = gaze_inlet.pull_sample(timeout=2.0)
    # The raw field: 3 channels a sensor in µT, at the pose stream's rate.
    field_inlet = pylsl.StreamInlet(infos["MagneticField"], max_buflen=30)
    full_field = field_inlet.info(timeout=5)
    got_field = channels(full_field)
    field_inlet.open_stream(timeout=5)
    field_inlet.pull_chunk(timeout=0.5, max_samples=100000)
    fsamples, fstamps = [], []
    fdeadline = pylsl.local_clock() + 3
    while pylsl.local_clock() < fdeadline:
        chunk, ts = field_inlet.pull_chunk(timeout=0.2, max_samples=1000)
        fsamples += chunk
        fstamps += ts
    fsteps = [b - a for a, b in zip(fstamps, fstamps[1:])]
    fgaps = sum(1 for d in fsteps if d > 2.5 / rate or d <= 0)
    sensors = full_field.channel_count() // 3
    want_field = [(f"s{k}_{a}", "microtesla", "MagneticField") for k in range(1, sensors + 1) for a in "xyz"]
    magnitudes = [sum(v * v for v in s[:3]) ** 0.5 for s in fsamples]
    print(f"field stream: {full_field.name()} ({full_field.source_id()}, {full_field.channel_count()} ch, "
          f"{full_field.nominal_srate()} Hz): {len(fsamples)} samples in 3 s, {fgaps} gaps or steps not forward, "
          f"|B| of sensor 1 {min(magnitudes, default=0):.1f}–{max(magnitudes, default=0):.1f} µT")
    if full_field.channel_count() != 24 or got_field != want_field:
        failures.append(f"field channels {got_field}")
    if len(fsamples) < 2.5 * rate or fgaps or not all(10 < m < 1000 for m in magnitudes):
        failures.append(f"field stream: {len(fsamples)} samples, {fgaps} gaps, |B| {magnitudes[:3]}")
    steps = [b - a for a, b in zip(stamps, stamps[1:])]
    # A lost sample shows as a count short of span × rate and as a step of two periods or more.
    expected = (stamps[-1] - stamps[0]) * rate + 1 if len(stamps) > 1 else 0
    gaps = sum(1 for d in steps if d > 2.5 / rate) + (1 if len(stamps) < expected * 0.995 - 2 else 0)
    backward = [d for d in steps if d <= 0]
    monotonic = not backward
    span = stamps[-1] - stamps[0] if len(stamps) > 1 else 0
    lags.sort()
    p99 = lags[int(0.99 * (len(lags) - 1))] if lags else float("inf")
    print(f"pose stream: {len(stamps)} samples over {span:.2f} s ({(len(stamps) - 1) / span if span else 0:.1f} Sa/s), "
          f"{gaps} gaps, monotonic {monotonic} ({len(backward)} steps not forward, worst {min(backward, default=0) * 1e3:.3f} ms), "
          f"arrival − timestamp median {lags[len(lags) // 2] * 1e3:.2f} ms, "
          f"p99 {p99 * 1e3:.2f} ms, max {lags[-1] * 1e3:.2f} ms; a gaze sample {gsample}")
    # The stamps are the board's measurement times on the host clock (receive times bunched
    # after a stall gave equal stamps and false gaps before): any step not forward, any gap fails.
    if len(stamps) < want or gaps or backward:
        failures.append(f"{len(stamps)} samples, {gaps} gaps, {len(backward)} steps not forward")
    if p99 > 0.010:
        failures.append(f"1 % of the samples arrived more than {p99 * 1e3:.1f} ms after their timestamps")
    if gsample is None or len(gsample) != 7:
        failures.append(f"gaze sample {gsample}")
    api(url, token, "PUT", "/outlets/lsl", {"enabled": False})
    for f in failures:
        print("FAILED:", f)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
