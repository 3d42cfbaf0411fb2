//! The outlets together, free of IPC: each pose is offered to every enabled outlet, a failing
//! outlet counts its drops and names its last error without touching the others, and the
//! control requests change them at run time.

use std::path::PathBuf;
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use magtrack_process::SavedSettings;
use magtrack_wire::clock::{monotonic_ns, rfc3339, utc_ns};
use magtrack_wire::control::{ControlError, ErrorKind, Reply};
use magtrack_wire::outlets::{
    LslSettings, OpenTrackSettings, OscSettings, OutletState, OutletsRequest, OutletsSettings, OutletsStatus,
    ZenohMode, ZenohSettings,
};
use magtrack_wire::payload::stream_gap;
use magtrack_wire::saved::SettingSource;
use magtrack_wire::stream_json::{pose_json, sample_json};
use magtrack_wire::{Names, Pose, Sample};
use rosc::{OscMessage, OscPacket, OscType};

use crate::lsl::{Channel, Liblsl, LslOutlet, StreamSpec};
use crate::lsl_pusher::{ClosedPusher, LslPusher, Offered, PushCounts};
use crate::mapping::{lsl_gaze_values, lsl_pose_values, opentrack_datagram, opentrack_values, vrchat_pitch_yaw_deg};
use crate::pose_file::PoseFile;
use crate::udp::UdpTarget;
use crate::zenoh_link::{StatusCell, ZenohKeys, ZenohLink, ZenohStream};

/// What an outlet did with the poses since it was (re)configured.
#[derive(Debug, Default, Clone)]
struct Counters {
    sent: u64,
    dropped: u64,
    not_applicable: u64,
    samples_sent: u64,
    samples_dropped: u64,
    /// The last failure and when: kept, since a UDP destination with no receiver fails only
    /// every other send (the kernel reports the refusal once per datagram it bounced).
    last_error: Option<(String, Instant)>,
}

impl Counters {
    fn count(&mut self, outcome: Option<crate::Result<()>>) {
        match outcome {
            None => self.not_applicable += 1,
            Some(Ok(())) => self.sent += 1,
            Some(Err(e)) => self.failed(e),
        }
    }

    /// A pose the outlet had to send and could not.
    fn failed(&mut self, error: impl std::fmt::Display) {
        self.dropped += 1;
        self.error(error);
    }

    /// A failure that is no pose's (an outlet that cannot open): shown, not counted as a drop.
    fn error(&mut self, error: impl std::fmt::Display) {
        self.last_error = Some((error.to_string(), Instant::now()));
    }

    fn state(&self, name: &str, enabled: bool, target: String) -> OutletState {
        OutletState {
            name: name.into(),
            enabled,
            target,
            sent: self.sent,
            dropped: self.dropped,
            not_applicable: self.not_applicable,
            samples_sent: self.samples_sent,
            samples_dropped: self.samples_dropped,
            last_error: self.last_error.as_ref().map(|(e, _)| e.clone()),
            last_error_age_s: self.last_error.as_ref().map(|(_, at)| at.elapsed().as_secs_f64()),
        }
    }
}

#[derive(Debug)]
struct OpenTrack {
    settings: OpenTrackSettings,
    udp: UdpTarget,
    counters: Counters,
}

impl OpenTrack {
    fn new(settings: OpenTrackSettings) -> Self {
        Self { udp: UdpTarget::new(&settings.address), settings, counters: Counters::default() }
    }

    fn offer(&mut self, pose: &Pose, now: Instant) {
        let outcome = opentrack_values(pose, self.settings.source, self.settings.filtered)
            .map(|v| self.udp.send(&opentrack_datagram(&v), now));
        self.counters.count(outcome);
    }
}

#[derive(Debug)]
struct Osc {
    settings: OscSettings,
    udp: UdpTarget,
    counters: Counters,
    pitch_yaw: OscEncoder,
    eyes_closed: OscEncoder,
    /// When the eyes' closedness (a constant 0) was last sent; None since the last pose without
    /// a gaze, so a gaze regained sends it at once.
    eyes_closed_sent: Option<Instant>,
}

/// How often the constant eyes' closedness is repeated while poses come: VRChat keeps the last
/// value, so once a second keeps a restarted receiver right without a second datagram a pose.
const EYES_CLOSED_EVERY: Duration = Duration::from_secs(1);

/// One OSC address's message of floats, encoded anew for each pose into the same buffer (a new
/// message, address and buffer a pose were most of the OSC outlet's own cost).
#[derive(Debug)]
struct OscEncoder {
    /// Always a message (rosc encodes packets).
    packet: OscPacket,
    bytes: Vec<u8>,
}

impl OscEncoder {
    fn new(address: &str) -> Self {
        let packet = OscPacket::Message(OscMessage { addr: address.to_owned(), args: Vec::new() });
        Self { packet, bytes: Vec::with_capacity(64) }
    }

    /// The message of `values` (as 32-bit floats, OSC's `f`).
    fn encode(&mut self, values: &[f64]) -> &[u8] {
        if let OscPacket::Message(message) = &mut self.packet {
            message.args.clear();
            message.args.extend(values.iter().map(|v| OscType::Float(*v as f32)));
        }
        self.bytes.clear();
        // Encoding into a Vec cannot fail (its error type is Infallible).
        let Ok(_) = rosc::encoder::encode_into(&self.packet, &mut self.bytes);
        &self.bytes
    }
}

impl Osc {
    fn new(settings: OscSettings) -> Self {
        Self {
            udp: UdpTarget::new(&settings.address),
            pitch_yaw: OscEncoder::new(&settings.pitch_yaw_address),
            eyes_closed: OscEncoder::new(&settings.eyes_closed_address),
            settings,
            counters: Counters::default(),
            eyes_closed_sent: None,
        }
    }

    fn offer(&mut self, pose: &Pose, now: Instant) {
        let Some(pitch_yaw) = vrchat_pitch_yaw_deg(pose, self.settings.filtered) else {
            self.eyes_closed_sent = None;
            self.counters.count(None);
            return;
        };
        let sent = self.udp.send(self.pitch_yaw.encode(&pitch_yaw), now);
        let due = self.eyes_closed_sent.is_none_or(|t| now.saturating_duration_since(t) >= EYES_CLOSED_EVERY);
        let sent = sent.and_then(|()| {
            if self.settings.eyes_closed_address.is_empty() || !due {
                return Ok(());
            }
            self.eyes_closed_sent = Some(now);
            self.udp.send(self.eyes_closed.encode(&[0.0]), now)
        });
        self.counters.count(Some(sent));
    }
}

/// The LSL outlet: its two streams, opened once liblsl is loaded and the sample rate known.
#[derive(Debug)]
struct Lsl {
    settings: LslSettings,
    source_prefix: String,
    counters: Counters,
    streams: Option<LslStreams>,
    /// Pushers of streams closed that still push what they had queued.
    closing: Vec<ClosedPusher>,
    /// No new attempt to load liblsl or open the streams before this.
    retry_at: Option<Instant>,
    /// One clock per stream: the poses come after their samples, so one clock fed both saw its
    /// device time go back at every pose and started afresh (LSL stamps not forward, false gaps).
    pose_clock: DeviceClock,
    sample_clock: DeviceClock,
}

/// The board's measurement times on the host's monotonic clock: host receive time minus the
/// smallest delay seen (a frame is never received before it is measured, and the least-delayed
/// frames show the link's fixed latency). Receive times alone jitter and bunch: frames read
/// together after a stall share a receive time, which made LSL timestamps stand still.
#[derive(Debug, Default)]
struct DeviceClock {
    /// (host ns − device ns) of the least-delayed frame, and the device time it was updated at.
    offset: Option<(i128, u64)>,
}

impl DeviceClock {
    /// The host-clock time (ns) at which the sample of `device_time_us` received at `host_ns`
    /// was measured. The offset follows the smallest delay at once, and may rise by 100 ppm of
    /// device time (a board clock slower than the host's); a device clock that went backwards
    /// (a restarted board or acquisition) starts it afresh.
    fn host_ns(&mut self, device_time_us: u64, host_ns: u64) -> f64 {
        let device_ns = i128::from(device_time_us) * 1000;
        let seen = i128::from(host_ns) - device_ns;
        let offset = match self.offset {
            Some((offset, since_us)) if device_time_us >= since_us => {
                let step_ns = i128::from(device_time_us - since_us) * 1000;
                let allowance = step_ns / 10_000;
                // A new smallest delay is taken by at most a tenth of the step a frame: frames
                // read together after a hiccup share a receive time, so each lowered it by one
                // whole period and their stamps stood still; so stamps always move forward.
                seen.min(offset + allowance).max(offset - step_ns / 10)
            }
            _ => seen,
        };
        self.offset = Some((offset, device_time_us));
        (device_ns + offset) as f64
    }
}

#[derive(Debug)]
struct LslStreams {
    lib: Arc<Liblsl>,
    /// The thread that pushes to the pose and gaze streams and the field stream.
    pusher: LslPusher,
    /// The field stream's sensor count, once opened at the first sample (which tells the count).
    field_sensors: Option<usize>,
    rate_hz: f64,
    /// LSL's clock minus CLOCK_MONOTONIC, s (0 on Linux, where LSL's clock is the monotonic one).
    clock_offset_s: f64,
}

const fn ch(label: &'static str, unit: &'static str, kind: &'static str) -> Channel {
    Channel { label: std::borrow::Cow::Borrowed(label), unit, kind }
}

/// The stream `what` ("pose", "gaze", "field") of `kind` with `channels`: named "magtrack
/// <what>", its source id "<source_prefix>-<what>".
fn stream_spec(
    source_prefix: &str,
    what: &str,
    kind: &'static str,
    rate_hz: f64,
    channels: Vec<Channel>,
) -> StreamSpec {
    StreamSpec {
        name: format!("magtrack {what}"),
        kind,
        source_id: format!("{source_prefix}-{what}"),
        rate_hz,
        channels,
    }
}

/// The field stream's channels for `sensors` sensors: s1_x, s1_y, s1_z, s2_x, …
fn field_channels(sensors: usize) -> Vec<Channel> {
    (1..=sensors)
        .flat_map(|k| {
            ["x", "y", "z"].map(|axis| Channel {
                label: format!("s{k}_{axis}").into(),
                unit: "microtesla",
                kind: "MagneticField",
            })
        })
        .collect()
}

/// The pose stream's channels (XDF MoCap conventions).
const POSE_CHANNELS: [Channel; 7] = [
    ch("r_x", "millimeters", "PositionX"),
    ch("r_y", "millimeters", "PositionY"),
    ch("r_z", "millimeters", "PositionZ"),
    ch("q_w", "quaternion", "OrientationW"),
    ch("q_x", "quaternion", "OrientationX"),
    ch("q_y", "quaternion", "OrientationY"),
    ch("q_z", "quaternion", "OrientationZ"),
];

/// The gaze stream's channels.
const GAZE_CHANNELS: [Channel; 7] = [
    ch("gaze_x", "normalized", "DirectionX"),
    ch("gaze_y", "normalized", "DirectionY"),
    ch("gaze_z", "normalized", "DirectionZ"),
    ch("torsion", "degrees", "Torsion"),
    ch("head_tilt_pitch", "degrees", "HeadPitch"),
    ch("head_tilt_roll", "degrees", "HeadRoll"),
    ch("confidence", "normalized", "Confidence"),
];

/// How long after a failure to load liblsl or open the streams the LSL outlet tries again.
const LSL_RETRY: std::time::Duration = std::time::Duration::from_secs(5);

/// Adds a pusher's counts to `c`; the later of the two failures is the last.
fn add_pushed(c: &mut Counters, pushed: PushCounts) {
    c.sent += pushed.sent;
    c.dropped += pushed.failed;
    c.samples_sent += pushed.samples_sent;
    c.samples_dropped += pushed.samples_failed;
    if let Some((e, at)) = pushed.last_error
        && c.last_error.as_ref().is_none_or(|(_, ours)| *ours < at)
    {
        c.last_error = Some((e, at));
    }
}

/// How long the pushes may be held up before poses are dropped: liblsl's `SyncSendTimeout`
/// (15 s unless lsl_api.cfg says otherwise) bounds one blocked push of a synchronous outlet,
/// then it disconnects the inlet that stopped reading; twice that keeps every sample for the
/// inlets that do read.
const LSL_QUEUE_S: f64 = 30.0;

impl Lsl {
    fn new(settings: LslSettings, source_prefix: &str) -> Self {
        Self {
            settings,
            source_prefix: source_prefix.to_owned(),
            counters: Counters::default(),
            streams: None,
            closing: Vec::new(),
            retry_at: None,
            pose_clock: DeviceClock::default(),
            sample_clock: DeviceClock::default(),
        }
    }

    fn open(&self, rate_hz: f64) -> crate::Result<LslStreams> {
        let lib = Liblsl::load(&self.settings.library)?;
        let pose =
            LslOutlet::open(&lib, &stream_spec(&self.source_prefix, "pose", "MoCap", rate_hz, POSE_CHANNELS.to_vec()))?;
        let gaze =
            LslOutlet::open(&lib, &stream_spec(&self.source_prefix, "gaze", "Gaze", rate_hz, GAZE_CHANNELS.to_vec()))?;
        let clock_offset_s = lib.local_clock() - monotonic_ns() as f64 * 1e-9;
        let pusher = LslPusher::spawn(pose, gaze, (rate_hz * LSL_QUEUE_S).ceil() as usize)?;
        tracing::info!(library = %lib.path, version = lib.version(), sync = lib.sync_outlets(), rate_hz, "LSL streams open");
        Ok(LslStreams { lib, pusher, field_sensors: None, rate_hz, clock_offset_s })
    }

    /// Closes the streams: their pusher pushes what it has queued and destroys them, off this
    /// thread (liblsl waits for a connected inlet's transmission to end, seconds); it is counted
    /// until it is done.
    fn retire(&mut self) {
        if let Some(s) = self.streams.take() {
            self.closing.push(s.pusher.close());
        }
        self.fold_finished();
    }

    /// Keeps the final counts of the pushers that are done, and lets them go.
    fn fold_finished(&mut self) {
        let (done, busy): (Vec<_>, Vec<_>) = self.closing.drain(..).partition(ClosedPusher::finished);
        self.closing = busy;
        for pusher in done {
            add_pushed(&mut self.counters, pusher.counts());
        }
    }

    /// The counts of the streams closed, closing and open.
    fn counters(&self) -> Counters {
        let mut c = self.counters.clone();
        for pusher in &self.closing {
            add_pushed(&mut c, pusher.counts());
        }
        if let Some(s) = &self.streams {
            add_pushed(&mut c, s.pusher.counts());
        }
        c
    }

    /// Counts what became of a pose or sample offered to the pusher (which counts the queued).
    fn count_offered(counters: &mut Counters, offered: Offered, sample: bool) {
        let (sent, dropped) = match sample {
            false => (&mut counters.sent, &mut counters.dropped),
            true => (&mut counters.samples_sent, &mut counters.samples_dropped),
        };
        match offered {
            Offered::Queued => {}
            Offered::NoConsumer => *sent += 1,
            Offered::Full => {
                *dropped += 1;
                counters.error(format!(
                    "LSL: {LSL_QUEUE_S} s of samples queued (an inlet that stopped reading holds the pushes up)"
                ));
            }
        }
    }

    /// Pushes `sample`'s field to the field stream (if asked for), opening it for the sample's
    /// sensor count first (again when the count changes).
    fn offer_sample(&mut self, sample: &Sample) {
        if !self.settings.field {
            return;
        }
        let Some(s) = &mut self.streams else {
            self.counters.samples_dropped += 1;
            return;
        };
        let fields = sample.fields_ut();
        if s.field_sensors != Some(fields.len()) {
            let spec =
                stream_spec(&self.source_prefix, "field", "MagneticField", s.rate_hz, field_channels(fields.len()));
            let handed = LslOutlet::open(&s.lib, &spec).and_then(|outlet| match s.pusher.field_outlet(outlet) {
                true => Ok(()),
                false => Err(crate::Error::Lsl(
                    "LSL: the field stream could not be handed to the pusher (its queue is full)".into(),
                )),
            });
            if let Err(e) = handed {
                self.counters.samples_dropped += 1;
                self.counters.error(e);
                return;
            }
            s.field_sensors = Some(fields.len());
        }
        // The clock follows every frame, read or not.
        let t = self.sample_clock.host_ns(sample.device_time_us, sample.host_monotonic_ns) * 1e-9 + s.clock_offset_s;
        let offered = s.pusher.field(|| (fields.iter().flatten().copied().collect(), t));
        Self::count_offered(&mut self.counters, offered, true);
    }

    /// Opens the streams if enabled and not open at `rate_hz` (none before the rate is known).
    fn ensure_open(&mut self, rate_hz: Option<f64>, now: Instant) {
        if !self.settings.enabled {
            self.retire();
            return;
        }
        let Some(rate_hz) = rate_hz else { return };
        if self.streams.as_ref().is_some_and(|s| s.rate_hz == rate_hz) {
            return;
        }
        // A new rate: the streams are opened again (same source ids: a recorder reconnects).
        self.retire();
        if self.retry_at.is_some_and(|t| now < t) {
            return;
        }
        match self.open(rate_hz) {
            Ok(s) => {
                self.streams = Some(s);
                self.retry_at = None;
            }
            Err(e) => {
                tracing::warn!("LSL: {e}");
                // The poses it misses meanwhile are counted by `offer`.
                self.counters.error(e);
                self.retry_at = Some(now + LSL_RETRY);
            }
        }
    }

    fn offer(&mut self, pose: &Pose) {
        let Some(s) = &self.streams else {
            self.counters.dropped += 1;
            return;
        };
        // The clock follows every pose, read or not.
        let t = self.pose_clock.host_ns(pose.device_time_us, pose.sample_host_monotonic_ns) * 1e-9 + s.clock_offset_s;
        let filtered = self.settings.filtered;
        let offered = s.pusher.pose(|| (lsl_pose_values(pose, filtered), lsl_gaze_values(pose, filtered), t));
        Self::count_offered(&mut self.counters, offered, false);
    }

    fn target(&self) -> String {
        let p = &self.source_prefix;
        match &self.streams {
            Some(s) => format!(
                "{} (streams {p}-pose, {p}-gaze{} at {} Hz; {}{})",
                s.lib.path,
                match s.field_sensors {
                    Some(n) => format!(", {p}-field ({n} sensors)"),
                    None if self.settings.field => format!(", {p}-field (at the first sample)"),
                    None => String::new(),
                },
                s.rate_hz,
                if s.lib.sync_outlets() { "synchronous; " } else { "" },
                if s.pusher.consumers() { "consumers connected" } else { "no consumer" },
            ),
            None => format!("{}-pose, {}-gaze (not open)", self.source_prefix, self.source_prefix),
        }
    }
}

/// How long after a failure to open a Zenoh session the outlet tries again.
const ZENOH_RETRY: std::time::Duration = std::time::Duration::from_secs(5);

/// The Zenoh outlet: its session is opened on a thread of its own (a peer waits for scouting, a
/// client for its router) and closed on one (closing waits for the network).
#[derive(Debug)]
struct Zenoh {
    settings: ZenohSettings,
    keys: ZenohKeys,
    status: StatusCell,
    counters: Counters,
    link: Option<ZenohLink>,
    opening: Option<mpsc::Receiver<crate::Result<ZenohLink>>>,
    /// No new attempt to open before this.
    retry_at: Option<Instant>,
    /// (a subscriber matches the poses, peers, routers), as of the last `refresh_reach`.
    reach: (bool, usize, usize),
    /// Publications offered and not yet put (`flush`).
    pending: Vec<(ZenohStream, String)>,
}

fn retire_link(link: Option<ZenohLink>) {
    if let Some(l) = link {
        let _ = std::thread::Builder::new().name("zenoh-close".into()).spawn(move || drop(l));
    }
}

impl Drop for Zenoh {
    fn drop(&mut self) {
        retire_link(self.link.take());
    }
}

impl Zenoh {
    fn new(settings: ZenohSettings, keys: ZenohKeys, status: StatusCell) -> Self {
        Self {
            settings,
            keys,
            status,
            counters: Counters::default(),
            link: None,
            opening: None,
            retry_at: None,
            reach: (false, 0, 0),
            pending: Vec::with_capacity(4),
        }
    }

    /// Takes the session the opening thread made, or starts one if enabled and none is open.
    fn ensure_open(&mut self, now: Instant) {
        if !self.settings.enabled {
            retire_link(self.link.take());
            self.opening = None;
            return;
        }
        if let Some(rx) = &self.opening {
            match rx.try_recv() {
                Err(mpsc::TryRecvError::Empty) => return,
                Ok(Ok(link)) => {
                    tracing::info!(key = %self.keys.poses, "zenoh session open");
                    self.link = Some(link);
                    self.retry_at = None;
                }
                Ok(Err(e)) => {
                    tracing::warn!("{e}");
                    self.counters.error(e);
                    self.retry_at = Some(now + ZENOH_RETRY);
                }
                Err(mpsc::TryRecvError::Disconnected) => {
                    self.counters.error("zenoh: the session's opening thread ended without a session");
                    self.retry_at = Some(now + ZENOH_RETRY);
                }
            }
            self.opening = None;
        }
        if self.link.is_some() || self.retry_at.is_some_and(|t| now < t) {
            return;
        }
        let (tx, rx) = mpsc::channel();
        let (settings, keys, status) = (self.settings.clone(), self.keys.clone(), self.status.clone());
        let spawned = std::thread::Builder::new().name("zenoh-open".into()).spawn(move || {
            // A receiver gone (the outlet reconfigured meanwhile) drops the session here.
            let _ = tx.send(ZenohLink::open(&settings, &keys, status));
        });
        match spawned {
            Ok(_) => self.opening = Some(rx),
            Err(e) => {
                self.counters.error(format!("zenoh: no thread to open the session: {e}"));
                self.retry_at = Some(now + ZENOH_RETRY);
            }
        }
    }

    fn offer(&mut self, pose: &Pose) {
        match &self.link {
            // Enabled and not (yet) open: a pose it had to send.
            None => self.counters.dropped += 1,
            Some(link) if link.wants(ZenohStream::Poses) => self.pending.push((ZenohStream::Poses, pose_json(pose))),
            // Nobody subscribes: Zenoh would drop it, as any unwatched publication.
            Some(_) => self.counters.sent += 1,
        }
    }

    fn offer_sample(&mut self, sample: &Sample) {
        if !self.settings.samples {
            return;
        }
        match &self.link {
            None => self.counters.samples_dropped += 1,
            Some(link) if link.wants(ZenohStream::Samples) => {
                self.pending.push((ZenohStream::Samples, sample_json(sample)));
            }
            // As for the poses: unwatched, Zenoh would drop it.
            Some(_) => self.counters.samples_sent += 1,
        }
    }

    /// Puts the publications offered since the last call, back to back: Zenoh's transmit thread,
    /// woken by the first, mostly finds the next in the same batch (one TCP write for a pose and
    /// its sample more often than not).
    fn flush(&mut self) {
        let Some(link) = &self.link else {
            for (stream, _) in self.pending.drain(..) {
                match stream {
                    ZenohStream::Poses => self.counters.dropped += 1,
                    ZenohStream::Samples => self.counters.samples_dropped += 1,
                }
            }
            return;
        };
        for (stream, json) in self.pending.drain(..) {
            match (stream, link.put(stream, json)) {
                (ZenohStream::Poses, outcome) => self.counters.count(Some(outcome)),
                (ZenohStream::Samples, Ok(())) => self.counters.samples_sent += 1,
                (ZenohStream::Samples, Err(e)) => {
                    self.counters.samples_dropped += 1;
                    self.counters.error(e);
                }
            }
        }
    }

    fn refresh_reach(&mut self) {
        if let Some(link) = &self.link {
            self.reach = link.reach();
        }
    }

    fn target(&self) -> String {
        let mode = match self.settings.mode {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
        };
        let listen =
            if self.settings.listen.is_empty() { "Zenoh's default".into() } else { self.settings.listen.join(", ") };
        let state = match (&self.link, &self.opening) {
            (Some(_), _) => {
                let (matching, peers, routers) = self.reach;
                format!(
                    "open; {peers} peers, {routers} routers; {}",
                    if matching { "subscribers matched" } else { "no subscriber" }
                )
            }
            (None, Some(_)) => "opening".into(),
            (None, None) => "not open".into(),
        };
        format!("{mode} {} (listen {listen}; {state})", self.keys.poses)
    }
}

#[derive(Debug)]
struct FileOutlet {
    folder: PathBuf,
    open: Option<PoseFile>,
    counters: Counters,
}

/// Every outlet and the settings in effect.
#[derive(Debug)]
pub struct Outlets {
    settings: OutletsSettings,
    /// The sample rate in effect (the acquisition's), for the LSL streams' nominal rate.
    rate_hz: Option<f64>,
    lsl: Lsl,
    received: u64,
    missed: u64,
    last_index: Option<u64>,
    samples_received: u64,
    samples_missed: u64,
    last_sample_index: Option<u64>,
    opentrack: OpenTrack,
    osc: Osc,
    zenoh: Zenoh,
    file: FileOutlet,
    /// The settings the configuration gave (the source of those not saved).
    configured: OutletsSettings,
    /// The settings changed at run time, saved and restored (`restore`).
    saved: SavedSettings,
}

/// The outlets whose settings are saved (the file outlet's folder is the configuration's; a
/// poses file is started by a request, not a setting).
const SAVED_OUTLETS: [&str; 4] = ["lsl", "opentrack", "osc", "zenoh"];

impl Outlets {
    /// The outlets of `settings` (already validated) for the system of `names`: its LSL source
    /// ids (stable across restarts: a recorder reconnects by them) and Zenoh keys.
    pub fn new(settings: OutletsSettings, names: &Names) -> Self {
        Self {
            zenoh: Zenoh::new(settings.zenoh.clone(), ZenohKeys::of(names), Arc::new(Mutex::new("{}".into()))),
            rate_hz: None,
            lsl: Lsl::new(settings.lsl.clone(), &names.id_prefix()),
            opentrack: OpenTrack::new(settings.opentrack.clone()),
            osc: Osc::new(settings.osc.clone()),
            file: FileOutlet {
                folder: PathBuf::from(&settings.file.folder),
                open: None,
                counters: Counters::default(),
            },
            configured: settings.clone(),
            saved: SavedSettings::open(None, "outlets"),
            settings,
            received: 0,
            missed: 0,
            last_index: None,
            samples_received: 0,
            samples_missed: 0,
            last_sample_index: None,
        }
    }

    /// Offers `pose` to every enabled outlet (`field_model`: the tracker's, for the file).
    pub fn offer(&mut self, pose: &Pose, field_model: &str, now: Instant) {
        self.received += 1;
        if let Some(last) = self.last_index {
            // The samples between the last pose and this one, less those the tracker itself
            // did not fit: poses this service did not receive.
            self.missed += stream_gap(last, pose.sample_stream_index).saturating_sub(pose.skipped);
        }
        self.last_index = Some(pose.sample_stream_index);
        // The datagrams first: they are the outlets whose latency is counted, and the LSL offer
        // wakes its pusher, which could run before them (Zenoh's puts wait for `flush`).
        if self.settings.opentrack.enabled {
            self.opentrack.offer(pose, now);
        }
        if self.settings.osc.enabled {
            self.osc.offer(pose, now);
        }
        if self.settings.lsl.enabled {
            self.lsl.ensure_open(self.rate_hz, now);
            self.lsl.offer(pose);
        }
        if self.settings.zenoh.enabled {
            self.zenoh.ensure_open(now);
            self.zenoh.offer(pose);
        }
        if let Some(file) = &mut self.file.open {
            match file.push(pose, field_model, now) {
                Ok(()) => self.file.counters.count(Some(Ok(()))),
                Err(e) => self.file_failed(&e, now),
            }
        }
    }

    /// Offers `sample` to the outlets that take samples (Zenoh, LSL's field stream).
    pub fn offer_sample(&mut self, sample: &Sample, now: Instant) {
        self.samples_received += 1;
        if let Some(last) = self.last_sample_index {
            self.samples_missed += stream_gap(last, sample.stream_index);
        }
        self.last_sample_index = Some(sample.stream_index);
        if self.settings.zenoh.enabled {
            self.zenoh.ensure_open(now);
            self.zenoh.offer_sample(sample);
        }
        if self.settings.lsl.enabled {
            self.lsl.ensure_open(self.rate_hz, now);
            self.lsl.offer_sample(sample);
        }
    }

    /// Sends what the outlets held back of the poses and samples offered since the last call
    /// (Zenoh's publications, put together so that they share a write): call it once the
    /// poses and samples at hand are offered.
    pub fn flush(&mut self) {
        self.zenoh.flush();
    }

    /// The document the Zenoh status queryable replies with from now on.
    pub fn set_queryable_status(&mut self, text: String) {
        if let Ok(mut s) = self.zenoh.status.lock() {
            *s = text;
        }
    }

    /// The sample rate in effect (from the acquisition's status).
    pub fn set_rate_hz(&mut self, rate_hz: f64) {
        if rate_hz > 0.0 && rate_hz.is_finite() {
            self.rate_hz = Some(rate_hz);
        }
    }

    /// Writes what is due (the file's pending rows), opens what waits for its time.
    pub fn tick(&mut self, now: Instant) {
        self.lsl.ensure_open(self.rate_hz, now);
        self.zenoh.ensure_open(now);
        if let Some(file) = &mut self.file.open
            && let Err(e) = file.write_if_due(now)
        {
            self.file_failed(&e, now);
        }
    }

    /// A write failed (a full disk): the file is closed with what it has, and the error shown.
    fn file_failed(&mut self, e: &std::io::Error, now: Instant) {
        let Some(file) = self.file.open.take() else { return };
        let path = file.path().display().to_string();
        let _ = file.close(now);
        self.file.counters.failed(format!("{path}: {e}; the file was closed"));
        tracing::error!("poses file {path}: {e}; closed");
    }

    /// Closes the open file, if any (at shutdown).
    pub fn close(&mut self, now: Instant) {
        if let Some(file) = self.file.open.take() {
            let path = file.path().display().to_string();
            match file.close(now) {
                Ok(rows) => tracing::info!(rows, "poses file {path} closed"),
                Err(e) => tracing::error!("poses file {path}: {e}"),
            }
        }
    }

    /// Every outlet's state, in `OUTLET_NAMES` order.
    pub fn states(&self) -> Vec<OutletState> {
        let file_target = match &self.file.open {
            Some(f) => f.path().display().to_string(),
            None => self.file.folder.display().to_string(),
        };
        vec![
            self.lsl.counters().state("lsl", self.lsl.streams.is_some(), self.lsl.target()),
            self.opentrack.counters.state(
                "opentrack",
                self.settings.opentrack.enabled,
                self.opentrack.udp.address().into(),
            ),
            self.osc.counters.state("osc", self.settings.osc.enabled, self.osc.udp.address().into()),
            self.zenoh.counters.state("zenoh", self.zenoh.link.is_some(), self.zenoh.target()),
            self.file.counters.state("file", self.file.open.is_some(), file_target),
        ]
    }

    /// The status document (refreshing what the Zenoh session sees of its network).
    pub fn status(&mut self) -> OutletsStatus {
        self.zenoh.refresh_reach();
        OutletsStatus {
            time_monotonic_ns: monotonic_ns(),
            pid: std::process::id(),
            poses_received: self.received,
            poses_missed: self.missed,
            samples_received: self.samples_received,
            samples_missed: self.samples_missed,
            outlets: self.states(),
            settings: self.settings.clone(),
            saved_state: self.saved.status(|key| {
                let configured = Self::saved_values(&self.configured);
                let default = Self::saved_values(&OutletsSettings::default());
                let of =
                    |all: &[(&str, serde_json::Value)]| all.iter().find(|(k, _)| *k == key).map(|(_, v)| v.clone());
                if of(&configured) == of(&default) { SettingSource::Default } else { SettingSource::File }
            }),
        }
    }

    /// Each saved outlet's settings, by name.
    fn saved_values(settings: &OutletsSettings) -> Vec<(&'static str, serde_json::Value)> {
        let values = [
            serde_json::to_value(&settings.lsl),
            serde_json::to_value(&settings.opentrack),
            serde_json::to_value(&settings.osc),
            serde_json::to_value(&settings.zenoh),
        ];
        SAVED_OUTLETS.into_iter().zip(values.map(Result::unwrap_or_default)).collect()
    }

    /// Restores the settings saved in state folder `dir` through the requests that set them (so
    /// a saved value is checked as one from the API is), and saves every later change there.
    pub fn restore(&mut self, dir: Option<&std::path::Path>, now: Instant) {
        self.saved = SavedSettings::open(dir, "outlets");
        for (key, value) in self.saved.restored() {
            let request = match key.as_str() {
                "lsl" => serde_json::from_value(value).map(|settings| OutletsRequest::PutLsl { settings }),
                "opentrack" => serde_json::from_value(value).map(|settings| OutletsRequest::PutOpentrack { settings }),
                "osc" => serde_json::from_value(value).map(|settings| OutletsRequest::PutOsc { settings }),
                "zenoh" => serde_json::from_value(value).map(|settings| OutletsRequest::PutZenoh { settings }),
                _ => {
                    self.saved.reject(&key, "not an outlet whose settings are saved");
                    continue;
                }
            };
            match request.map_err(|e| e.to_string()).map(|r| self.apply(r, now)) {
                Ok(Reply::Error(e)) => self.saved.reject(&key, &e.detail),
                Err(e) => self.saved.reject(&key, &e),
                Ok(_) => tracing::info!(outlet = key.as_str(), "settings restored"),
            }
        }
        self.saved.observe(Self::saved_values(&self.settings));
    }

    /// Carries out a control request (see `apply`); a change of settings is saved before the
    /// reply, so a setting acknowledged survives a kill.
    pub fn request(&mut self, request: OutletsRequest, now: Instant) -> Reply {
        let reply = self.apply(request, now);
        self.saved.observe(Self::saved_values(&self.settings));
        reply
    }

    /// Carries out a control request; the reply's value is the status (`Get`), the outlet's
    /// state after it (`Put…`, `FileStart`), or the closed file (`FileStop`).
    fn apply(&mut self, request: OutletsRequest, now: Instant) -> Reply {
        if let Err(e) = request.validate() {
            return Reply::Error(e);
        }
        let state = |outlets: &Self, i: usize| Reply::done(&outlets.states()[i]);
        match request {
            OutletsRequest::Get => Reply::done(self.status()),
            OutletsRequest::PutLsl { mut settings } => {
                if settings.library.is_empty() {
                    settings.library = self.settings.lsl.library.clone();
                } else if settings.library != self.settings.lsl.library {
                    return Reply::Error(ControlError::invalid(
                        "library",
                        "only the configuration file ([outlets.lsl] library) chooses liblsl; leave it out",
                    ));
                }
                let prefix = self.lsl.source_prefix.clone();
                self.lsl = Lsl::new(settings.clone(), &prefix);
                self.settings.lsl = settings;
                self.lsl.ensure_open(self.rate_hz, now);
                state(self, 0)
            }
            OutletsRequest::PutOpentrack { settings } => {
                // New settings start afresh: new address, new counters.
                self.opentrack = OpenTrack::new(settings.clone());
                self.settings.opentrack = settings;
                state(self, 1)
            }
            OutletsRequest::PutOsc { settings } => {
                self.osc = Osc::new(settings.clone());
                self.settings.osc = settings;
                state(self, 2)
            }
            OutletsRequest::PutZenoh { settings } => {
                let (keys, status) = (self.zenoh.keys.clone(), self.zenoh.status.clone());
                self.zenoh = Zenoh::new(settings.clone(), keys, status);
                self.settings.zenoh = settings;
                self.zenoh.ensure_open(now);
                state(self, 3)
            }
            OutletsRequest::FileStart { name } => {
                if let Some(open) = &self.file.open {
                    return Reply::Error(ControlError::new(
                        ErrorKind::Conflict,
                        format!("already writing {}; stop it first", open.path().display()),
                    ));
                }
                let name = name.unwrap_or_else(|| {
                    let stamp = rfc3339(utc_ns()).replace([':', '-'], "").replace('.', "_");
                    format!("poses-{stamp}.csv")
                });
                match PoseFile::create(&self.file.folder, &name, now) {
                    Ok(f) => {
                        tracing::info!("poses file {} started", f.path().display());
                        self.file.open = Some(f);
                        self.file.counters = Counters::default();
                        state(self, 4)
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Reply::Error(ControlError::new(
                        ErrorKind::Conflict,
                        format!("{name} exists in {}; choose another name", self.file.folder.display()),
                    )),
                    Err(e) => Reply::Error(ControlError::new(
                        ErrorKind::Internal,
                        format!("cannot create {name} in {}: {e}", self.file.folder.display()),
                    )),
                }
            }
            OutletsRequest::FileStop => match self.file.open.take() {
                None => Reply::Error(ControlError::new(ErrorKind::Conflict, "no poses file is being written")),
                Some(f) => {
                    let path = f.path().display().to_string();
                    match f.close(now) {
                        Ok(rows) => Reply::done(serde_json::json!({"path": path, "rows": rows})),
                        Err(e) => Reply::Error(ControlError::new(ErrorKind::Internal, format!("{path}: {e}"))),
                    }
                }
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use std::net::UdpSocket;

    use magtrack_wire::payload::{POSE_GAZE, POSE_LOCKED};

    use super::*;

    /// A locked pose with a gaze 10° up, at sample index `i`.
    fn pose(i: u64) -> Pose {
        Pose {
            seq: i,
            device_time_us: i * 5000,
            sample_stream_index: i,
            r_mm: [1.0, 2.0, -25.0],
            quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
            rms_nt: 30.0,
            gaze: [10f64.to_radians().sin(), 0.0, -10f64.to_radians().cos()],
            torsion_deg: 2.0,
            iterations: 3,
            status: POSE_LOCKED,
            flags: POSE_GAZE,
            ..Pose::unfitted(9)
        }
    }

    #[test]
    fn a_pushers_counts_add_up_and_its_later_failure_is_the_last() {
        let t0 = Instant::now();
        let mut c = Counters { sent: 5, dropped: 1, last_error: Some(("ours".into(), t0)), ..Counters::default() };
        let later = t0 + std::time::Duration::from_millis(1);
        let pushed = PushCounts {
            sent: 7,
            failed: 2,
            samples_sent: 3,
            samples_failed: 1,
            last_error: Some(("the pusher's".into(), later)),
        };
        add_pushed(&mut c, pushed.clone());
        assert_eq!((c.sent, c.dropped, c.samples_sent, c.samples_dropped), (12, 3, 3, 1));
        assert_eq!(c.last_error.as_ref().map(|(e, _)| e.as_str()), Some("the pusher's"));
        // An older failure of the pusher's does not replace a newer one of ours.
        let mut c = Counters { last_error: Some(("ours".into(), later)), ..Counters::default() };
        add_pushed(&mut c, PushCounts { last_error: Some(("old".into(), t0)), ..pushed });
        assert_eq!(c.last_error.as_ref().map(|(e, _)| e.as_str()), Some("ours"));
    }

    #[test]
    fn a_failing_outlet_is_shown_and_the_others_carry_on() {
        let osc_rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        osc_rx.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        // A port nothing listens on: bound then closed.
        let closed = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let mut settings = OutletsSettings::default();
        settings.opentrack.enabled = true;
        settings.opentrack.address = closed.to_string();
        settings.osc.enabled = true;
        settings.osc.address = osc_rx.local_addr().unwrap().to_string();
        settings.osc.eyes_closed_address = String::new();
        settings.file.folder = dir.path().display().to_string();
        let mut outlets = Outlets::new(settings, &Names::new("outlets-unit"));
        let t0 = Instant::now();
        let started = outlets.request(OutletsRequest::FileStart { name: Some("p.csv".into()) }, t0);
        assert!(matches!(started, Reply::Done { .. }), "{started:?}");
        for i in 0..20 {
            // Index 10 is missing: one pose this consumer did not receive.
            if i != 10 {
                outlets.offer(&pose(i), "finite", t0);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let mut buf = [0u8; 256];
        for _ in 0..19 {
            let n = osc_rx.recv(&mut buf).unwrap();
            let (_, packet) = rosc::decoder::decode_udp(&buf[..n]).unwrap();
            let OscPacket::Message(m) = packet else { panic!("not a message") };
            assert_eq!(m.addr, "/tracking/eye/CenterPitchYaw");
            let [OscType::Float(pitch), OscType::Float(yaw)] = m.args[..] else { panic!("{:?}", m.args) };
            assert!((pitch + 10.0).abs() < 1e-4 && yaw.abs() < 1e-4, "{pitch} {yaw}");
        }
        let status = outlets.status();
        let [lsl, opentrack, osc, zenoh, file] = &status.outlets[..] else { panic!() };
        assert_eq!((zenoh.enabled, zenoh.sent, zenoh.dropped), (false, 0, 0));
        assert_eq!((lsl.enabled, lsl.sent), (false, 0));
        assert_eq!((osc.sent, osc.dropped, osc.last_error.as_deref()), (19, 0, None));
        assert!(opentrack.dropped > 0, "{opentrack:?}");
        assert!(opentrack.last_error.as_deref().unwrap().contains("nothing listens"), "{opentrack:?}");
        assert_eq!(opentrack.sent + opentrack.dropped, 19);
        assert_eq!((file.sent, file.enabled), (19, true));
        assert_eq!((status.poses_received, status.poses_missed), (19, 1));
        let stopped = outlets.request(OutletsRequest::FileStop, t0);
        assert!(matches!(&stopped, Reply::Done { value } if value["rows"] == 19), "{stopped:?}");
        let text = std::fs::read_to_string(dir.path().join("p.csv")).unwrap();
        assert_eq!(text.lines().count(), 20);
    }

    #[test]
    fn the_constant_eyes_closedness_is_sent_at_the_first_pose_then_once_a_second() {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(Duration::from_millis(500))).unwrap();
        let mut settings = OutletsSettings::default();
        settings.osc.enabled = true;
        settings.osc.address = rx.local_addr().unwrap().to_string();
        let mut outlets = Outlets::new(settings, &Names::new("outlets-unit-eyes"));
        let t0 = Instant::now();
        let unlocked = Pose { status: 1, ..pose(5) };
        // 0.0–0.5 s: 3 poses; 1.0 s: due again; a pose without a gaze; 1.1 s: sent at once.
        let offers = [(0, pose(0)), (250, pose(1)), (500, pose(2)), (1000, pose(3)), (1050, unlocked), (1100, pose(6))];
        for (ms, p) in offers {
            outlets.offer(&p, "finite", t0 + Duration::from_millis(ms));
        }
        let mut buf = [0u8; 256];
        let mut addresses = Vec::new();
        while let Ok(n) = rx.recv(&mut buf) {
            let (_, packet) = rosc::decoder::decode_udp(&buf[..n]).unwrap();
            let OscPacket::Message(m) = packet else { panic!("not a message") };
            addresses.push(m.addr.rsplit('/').next().unwrap().to_owned());
        }
        let (p, c) = ("CenterPitchYaw", "EyesClosedAmount");
        assert_eq!(addresses, [p, c, p, p, p, c, p, c], "five poses with a gaze, one without");
        let osc = outlets.status().outlets.into_iter().find(|o| o.name == "osc").unwrap();
        assert_eq!((osc.sent, osc.not_applicable), (5, 1), "{osc:?}");
    }

    #[test]
    fn a_smaller_delay_found_late_never_makes_stamps_stand_still() {
        let mut clock = DeviceClock::default();
        // The first frames come 20 ms late and bunched (frames 1–4 read together at 25 ms: each
        // one period less delayed than the last), then every frame 1 ms after it was measured.
        let mut received: Vec<u64> = vec![20_000_000, 25_000_000, 25_000_000, 25_000_000, 25_000_000];
        received.extend((5..100u64).map(|i| i * 5_000_000 + 1_000_000));
        let times: Vec<f64> = received.iter().enumerate().map(|(i, h)| clock.host_ns(i as u64 * 5000, *h)).collect();
        // Every step forward by at least 0.9 periods (one clock taking each new minimum at once
        // gave 4 equal stamps here), none long enough to look like a lost sample.
        assert!(times.windows(2).all(|w| w[1] - w[0] >= 4.5e6 - 1.0 && w[1] - w[0] < 5.1e6), "{times:?}");
        // And the 1 ms latency is reached: the stamps end on the measurement times.
        assert!((times[99] - (99.0 * 5e6 + 1e6)).abs() < 1e3, "{}", times[99]);
    }

    #[test]
    fn measurement_times_follow_the_device_clock_not_the_bunched_receive_times() {
        let mut clock = DeviceClock::default();
        // 5 ms frames with 1 ms link latency; frames 3 and 4 arrive together 9 ms late.
        let received = [1_000_000, 6_000_000, 11_000_000, 25_000_000, 25_000_000, 26_000_000];
        let times: Vec<f64> = received.iter().enumerate().map(|(i, h)| clock.host_ns(i as u64 * 5000, *h)).collect();
        // Within the 100 ppm the offset may rise by while frames come late.
        for (i, t) in times.iter().enumerate() {
            assert!((t - (i as f64 * 5e6 + 1e6)).abs() < 5e3, "{i}: {t}");
        }
        assert!(times.windows(2).all(|w| w[1] - w[0] > 4.9e6), "{times:?}");
        // A restarted board (device time back at 0) starts the offset afresh.
        assert!((clock.host_ns(0, 100_000_000) - 100_000_000.0).abs() < 1.0);
    }

    #[test]
    fn requests_are_checked_and_a_second_file_conflicts() {
        let dir = tempfile::tempdir().unwrap();
        let mut settings = OutletsSettings::default();
        settings.file.folder = dir.path().display().to_string();
        let mut outlets = Outlets::new(settings, &Names::new("outlets-unit"));
        let now = Instant::now();
        let osc = OscSettings { pitch_yaw_address: "no-slash".into(), ..OscSettings::default() };
        let Reply::Error(e) = outlets.request(OutletsRequest::PutOsc { settings: osc }, now) else { panic!() };
        assert_eq!(e.field.as_deref(), Some("pitch_yaw_address"));
        assert!(matches!(outlets.request(OutletsRequest::FileStart { name: None }, now), Reply::Done { .. }));
        let Reply::Error(e) = outlets.request(OutletsRequest::FileStart { name: None }, now) else { panic!() };
        assert_eq!(e.kind, ErrorKind::Conflict);
        assert!(matches!(outlets.request(OutletsRequest::FileStop, now), Reply::Done { .. }));
        let Reply::Error(e) = outlets.request(OutletsRequest::FileStop, now) else { panic!() };
        assert_eq!(e.kind, ErrorKind::Conflict);
    }
}
