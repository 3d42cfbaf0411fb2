"""ctypes mirrors of magtrack's iceoryx2 payloads (shared/wire/src/payload.rs) for Python clients.

Field order, types and sizes match the Rust `#[repr(C)]` structs exactly; the type names are
the ones the Rust side declares, so `publish_subscribe(Pose)` opens `magtrack/poses`.
"""

import ctypes

MAX_SENSORS = 8
Vec3 = ctypes.c_double * 3


class Sample(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("device_time_us", ctypes.c_uint64),
        ("host_monotonic_ns", ctypes.c_uint64),
        ("host_utc_ns", ctypes.c_uint64),
        ("published_monotonic_ns", ctypes.c_uint64),
        ("stream_index", ctypes.c_uint64),
        ("field_ut", Vec3 * MAX_SENSORS),
        ("raw_counts", (ctypes.c_int16 * 3) * MAX_SENSORS),
        ("sensor_status", ctypes.c_uint8 * MAX_SENSORS),
        ("config_epoch", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("rate_hz", ctypes.c_uint16),
        ("range_ut", ctypes.c_uint16),
        ("averaging", ctypes.c_uint16),
        ("sensor_count", ctypes.c_uint16),
    ]

    @staticmethod
    def type_name() -> str:
        return "magtrack::Sample"


class Pose(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("device_time_us", ctypes.c_uint64),
        ("sample_host_monotonic_ns", ctypes.c_uint64),
        ("sample_host_utc_ns", ctypes.c_uint64),
        ("sample_published_monotonic_ns", ctypes.c_uint64),
        ("fit_done_monotonic_ns", ctypes.c_uint64),
        ("sample_stream_index", ctypes.c_uint64),
        ("skipped", ctypes.c_uint64),
        ("r_mm", Vec3),
        ("r2_mm", Vec3),
        ("d_mm", Vec3),
        ("m1_mam2", Vec3),
        ("m2_mam2", Vec3),
        ("b_geo_ut", Vec3),
        ("quaternion_wxyz", ctypes.c_double * 4),
        ("euler_zxz_mrad", Vec3),
        ("sd", ctypes.c_double * 15),
        ("rms_nt", ctypes.c_double),
        ("residual_sigma", ctypes.c_double),
        ("e", ctypes.c_double),
        ("f", ctypes.c_double),
        ("gaze", Vec3),
        ("torsion_deg", ctypes.c_double),
        ("head_tilt_deg", ctypes.c_double * 2),
        ("gaze_vs_field_deg", ctypes.c_double * 2),
        ("filtered_r_mm", Vec3),
        ("filtered_quaternion_wxyz", ctypes.c_double * 4),
        ("filtered_gaze", Vec3),
        ("filtered_torsion_deg", ctypes.c_double),
        ("iterations", ctypes.c_uint32),
        ("status", ctypes.c_uint8),
        ("mode", ctypes.c_uint8),
        ("flags", ctypes.c_uint16),
    ]

    @staticmethod
    def type_name() -> str:
        return "magtrack::Pose"


assert ctypes.sizeof(Sample) == 312, ctypes.sizeof(Sample)
assert ctypes.sizeof(Pose) == 576, ctypes.sizeof(Pose)
