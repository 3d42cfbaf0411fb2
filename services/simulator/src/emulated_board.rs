//! The emulated board, the simulator's device: answers commands through
//! `magtrack_board::BoardState`, streams DATA on absolute deadlines of a device clock running
//! `speed` × real time, and applies the faults (drops, corrupted bytes, stalls, dropouts, disconnects).

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::Context;
use magtrack_board::{BoardInfo, BoardState, Decoded, Decoder, Packet, encode};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serialport::TTYPort;
use tracing::{debug, info, warn};

use crate::link::{Pty, point_link, remove_link};
use crate::sampler::Sampler;
use crate::scenario::FaultSpec;
use crate::sensor::data_frame;
use crate::truth::{TruthEvent, TruthLine, TruthWriter};

const FAULT_STREAM: u64 = 0x6661_756c_7473_0003;
/// Frames the transmit queue holds before DATA is dropped (a host that does not read).
const TX_QUEUE_FRAMES: usize = 256;
/// Longest the loop sleeps without looking at the shutdown flag and the fault windows.
const MAX_WAIT: Duration = Duration::from_millis(50);

/// What the live board needs besides the sampler.
#[derive(Clone, Debug)]
pub struct BoardOptions {
    /// Device time per real time (1 = real time).
    pub speed: f64,
    pub faults: FaultSpec,
    /// Stable symlink to the current pty slave.
    pub link: Option<PathBuf>,
    pub info: BoardInfo,
    /// Seeds the fault decisions (drops, corrupted bytes).
    pub seed: u64,
}

/// Things a caller of `run` is told as they happen.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SimEvent {
    /// A pty is up at this path (first at start, again after every disconnect).
    Device(PathBuf),
    /// The pty was closed (disconnect fault).
    Disconnected,
}

/// Counters of a run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RunSummary {
    /// Samples produced while streaming (= sequence numbers used).
    pub samples: u64,
    pub frames_sent: u64,
    /// Samples not sent: drop fault, stall, disconnect or a full transmit queue.
    pub frames_dropped: u64,
    /// Command frames received (good or corrupt), each answered once.
    pub commands: u64,
    /// Ptys opened (1 + reconnects).
    pub connections: u64,
}

/// The device clock: µs since power-up, running `speed` times real time.
#[derive(Clone, Copy, Debug)]
struct Clock {
    power_up: Instant,
    speed: f64,
}

impl Clock {
    fn now_us(&self) -> u64 {
        (self.power_up.elapsed().as_nanos() as f64 * self.speed / 1000.0).floor() as u64
    }

    /// The real instant at which the device clock reads `us`.
    fn instant_at(&self, us: u64) -> Instant {
        self.power_up + Duration::from_nanos((us as f64 * 1000.0 / self.speed).ceil() as u64)
    }
}

/// A streaming run since START: trigger k is at t0 + k·10⁶/rate µs (exact, no accumulation);
/// a sample is sent when its conversions are complete, one period after its trigger.
#[derive(Clone, Copy, Debug)]
struct Stream {
    t0_us: u64,
    k: u64,
    rate_hz: u16,
}

impl Stream {
    fn trigger_us(&self, k: u64) -> u64 {
        self.t0_us + k * 1_000_000 / u64::from(self.rate_hz)
    }

    fn next_emit_us(&self) -> u64 {
        self.trigger_us(self.k + 1)
    }
}

/// An open pty with its reader thread (bytes → `Decoded` items) and writer thread (whole
/// frames from a bounded queue, so a frame is sent in full or not at all).
struct Connection {
    pty: Pty,
    items: Receiver<Decoded>,
    out: SyncSender<Vec<u8>>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Connection {
    fn open() -> anyhow::Result<Connection> {
        let pty = Pty::open()?;
        let reader = pty.master.try_clone_native().context("cannot clone the pty master")?;
        let writer = pty.master.try_clone_native().context("cannot clone the pty master")?;
        let stop = Arc::new(AtomicBool::new(false));
        let (item_tx, items) = mpsc::channel();
        let (out, out_rx) = mpsc::sync_channel::<Vec<u8>>(TX_QUEUE_FRAMES);
        let threads = vec![
            std::thread::Builder::new().name("sim-rx".into()).spawn({
                let stop = stop.clone();
                move || read_loop(reader, item_tx, &stop)
            })?,
            std::thread::Builder::new().name("sim-tx".into()).spawn({
                let stop = stop.clone();
                move || write_loop(writer, out_rx, &stop)
            })?,
        ];
        Ok(Connection { pty, items, out, stop, threads })
    }

    fn close(self) {
        self.stop.store(true, Ordering::Relaxed);
        drop(self.out);
        for t in self.threads {
            let _ = t.join();
        }
        drop(self.pty);
    }
}

fn read_loop(mut port: TTYPort, items: mpsc::Sender<Decoded>, stop: &AtomicBool) {
    let mut decoder = Decoder::new();
    let mut buf = [0u8; 512];
    while !stop.load(Ordering::Relaxed) {
        match port.read(&mut buf) {
            Ok(0) => std::thread::sleep(Duration::from_millis(10)),
            Ok(n) => {
                let mut closed = false;
                decoder.push_each(&buf[..n], |item| closed |= items.send(item).is_err());
                if closed {
                    return;
                }
            }
            Err(e) if is_transient(&e) => {}
            Err(e) => {
                debug!("pty read: {e}");
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
}

fn write_loop(mut port: TTYPort, frames: Receiver<Vec<u8>>, stop: &AtomicBool) {
    loop {
        match frames.recv_timeout(Duration::from_millis(100)) {
            Ok(bytes) => {
                let mut off = 0;
                while off < bytes.len() {
                    match port.write(&bytes[off..]) {
                        Ok(n) => off += n,
                        Err(e) if is_transient(&e) => {
                            if stop.load(Ordering::Relaxed) {
                                return;
                            }
                        }
                        Err(e) => {
                            debug!("pty write: {e}");
                            return;
                        }
                    }
                }
            }
            Err(RecvTimeoutError::Timeout) if !stop.load(Ordering::Relaxed) => {}
            Err(_) => return,
        }
    }
}

fn is_transient(e: &std::io::Error) -> bool {
    matches!(e.kind(), std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted)
}

/// The running board.
struct Board<'a> {
    sampler: &'a mut Sampler,
    options: &'a BoardOptions,
    truth: Option<&'a mut TruthWriter>,
    clock: Clock,
    state: BoardState,
    sequence: u32,
    stream: Option<Stream>,
    conn: Option<Connection>,
    stalled: bool,
    /// What the board's last silence was: "stall" or "dropout" (for the truth's events).
    silence: &'static str,
    held_replies: VecDeque<Vec<u8>>,
    rng: ChaCha8Rng,
    summary: RunSummary,
}

/// Runs the board until `shutdown` is set. `on_event` hears of every pty opened and closed.
pub fn run_board(
    sampler: &mut Sampler,
    options: &BoardOptions,
    truth: Option<&mut TruthWriter>,
    shutdown: &AtomicBool,
    on_event: &mut dyn FnMut(&SimEvent),
) -> anyhow::Result<RunSummary> {
    anyhow::ensure!(options.speed.is_finite() && options.speed > 0.0, "speed must be positive");
    anyhow::ensure!(
        sampler.geometry().len() == magtrack_board::SENSORS,
        "the board protocol carries {} sensors; the geometry has {}",
        magtrack_board::SENSORS,
        sampler.geometry().len()
    );
    let mut board = Board {
        sampler,
        options,
        truth,
        clock: Clock { power_up: Instant::now(), speed: options.speed },
        state: BoardState::new(options.info),
        sequence: 0,
        stream: None,
        conn: None,
        stalled: false,
        silence: "stall",
        held_replies: VecDeque::new(),
        rng: ChaCha8Rng::seed_from_u64(options.seed ^ FAULT_STREAM),
        summary: RunSummary::default(),
    };
    board.connect(on_event)?;
    let result = board.run(shutdown, on_event);
    if let Some(conn) = board.conn.take() {
        conn.close();
    }
    if let Some(link) = &options.link {
        remove_link(link);
    }
    result.map(|()| board.summary)
}

impl Board<'_> {
    fn run(&mut self, shutdown: &AtomicBool, on_event: &mut dyn FnMut(&SimEvent)) -> anyhow::Result<()> {
        while !shutdown.load(Ordering::Relaxed) {
            let now = self.clock.now_us();
            self.apply_faults(now, on_event)?;
            self.emit_due(now)?;
            let mut next = now + (MAX_WAIT.as_secs_f64() * 1e6 * self.options.speed) as u64;
            if let Some(s) = &self.stream {
                next = next.min(s.next_emit_us());
            }
            if let Some(b) = self.next_fault_boundary_us(now) {
                next = next.min(b);
            }
            let timeout = self.clock.instant_at(next).saturating_duration_since(Instant::now());
            let received = match &self.conn {
                Some(conn) => match conn.items.recv_timeout(timeout) {
                    Ok(item) => Some(item),
                    Err(RecvTimeoutError::Timeout) => None,
                    Err(RecvTimeoutError::Disconnected) => anyhow::bail!("the pty reader stopped"),
                },
                None => {
                    std::thread::sleep(timeout);
                    None
                }
            };
            if let Some(item) = received {
                let now = self.clock.now_us();
                self.emit_due(now)?;
                self.handle(&item, now);
            }
        }
        Ok(())
    }

    fn connect(&mut self, on_event: &mut dyn FnMut(&SimEvent)) -> anyhow::Result<()> {
        let conn = Connection::open()?;
        let device = conn.pty.device().to_path_buf();
        if let Some(link) = &self.options.link {
            point_link(link, &device)?;
        }
        info!(device = %device.display(), "pty up");
        self.summary.connections += 1;
        self.conn = Some(conn);
        on_event(&SimEvent::Device(device.clone()));
        Ok(())
    }

    fn event(&mut self, time_us: u64, event: &str, device: Option<&Path>) -> anyhow::Result<()> {
        if let Some(truth) = self.truth.as_deref_mut() {
            truth.write(&TruthLine::Event(TruthEvent {
                time_us,
                event: event.to_owned(),
                device: device.map(|d| d.display().to_string()),
            }))?;
        }
        Ok(())
    }

    fn apply_faults(&mut self, now: u64, on_event: &mut dyn FnMut(&SimEvent)) -> anyhow::Result<()> {
        let t = now as f64 * 1e-6;
        let faults = &self.options.faults;
        let disconnected = faults.disconnects.iter().any(|w| w.contains(t));
        if disconnected && self.conn.is_some() {
            if let Some(conn) = self.conn.take() {
                let device = conn.pty.device().to_path_buf();
                conn.close();
                if let Some(link) = &self.options.link {
                    remove_link(link);
                }
                self.held_replies.clear();
                info!(device = %device.display(), "disconnect fault: pty closed");
                self.event(now, "disconnect", Some(&device))?;
                on_event(&SimEvent::Disconnected);
            }
        } else if !disconnected && self.conn.is_none() {
            self.connect(on_event)?;
            let device = self.conn.as_ref().map(|c| c.pty.device().to_path_buf());
            self.event(now, "reconnect", device.as_deref())?;
        }
        // A dropout is a stall after which the assembly is elsewhere (the motion's part).
        let kind = if faults.dropouts.iter().any(|w| w.contains(t)) { "dropout" } else { "stall" };
        let stalled = faults.silent(t);
        if stalled != self.stalled {
            self.stalled = stalled;
            if stalled {
                self.silence = kind;
            }
            info!(stalled, kind = self.silence, "stall fault");
            self.event(now, &format!("{}_{}", self.silence, if stalled { "start" } else { "end" }), None)?;
            if !stalled {
                while let Some(bytes) = self.held_replies.pop_front() {
                    self.send(bytes);
                }
            }
        }
        Ok(())
    }

    fn next_fault_boundary_us(&self, now: u64) -> Option<u64> {
        let faults = &self.options.faults;
        faults
            .stalls
            .iter()
            .chain(&faults.disconnects)
            .chain(&faults.dropouts)
            .flat_map(|w| [w.at_s, w.end_s()])
            .map(|s| (s * 1e6).ceil() as u64)
            .filter(|&us| us > now)
            .min()
    }

    /// Produces every sample whose conversions are complete by device time `now`.
    fn emit_due(&mut self, now: u64) -> anyhow::Result<()> {
        while let Some(stream) = self.stream {
            if stream.next_emit_us() > now {
                break;
            }
            let trigger_us = stream.trigger_us(stream.k);
            let period_us = (stream.trigger_us(stream.k + 1) - trigger_us) as f64;
            let config = self.state.config;
            let sequence = self.sequence;
            self.summary.samples += 1;
            let faults = &self.options.faults;
            let drop_fault = faults.drop_rate > 0.0 && self.rng.random_bool(faults.drop_rate);
            let mut sent = false;
            if !drop_fault && !self.stalled && self.conn.is_some() {
                let averaging = config.averaging().samples();
                let m = self.sampler.measure(u64::from(sequence), trigger_us, period_us, averaging);
                let frame = data_frame(sequence, trigger_us, &m.reading_ut, config.range());
                let mut bytes = encode(&Packet::Data(frame));
                let corrupted = self.corrupt(&mut bytes);
                if self.send(bytes) {
                    sent = true;
                    if let Some(truth) = self.truth.as_deref_mut() {
                        let raw = config.to_raw();
                        truth.write(&TruthLine::Frame(m.truth(raw.rate_hz, raw.range_ut, averaging, corrupted)))?;
                    }
                }
            }
            if sent {
                self.summary.frames_sent += 1;
            } else {
                self.summary.frames_dropped += 1;
            }
            self.sequence = sequence.wrapping_add(1);
            if let Some(s) = &mut self.stream {
                s.k += 1;
            }
        }
        Ok(())
    }

    /// Replaces bytes at the fault's rate; true if any was changed.
    fn corrupt(&mut self, bytes: &mut [u8]) -> bool {
        let rate = self.options.faults.corrupt_byte_rate;
        if rate <= 0.0 {
            return false;
        }
        let mut changed = false;
        for b in bytes.iter_mut() {
            if self.rng.random_bool(rate) {
                *b ^= self.rng.random_range(1..=255u8);
                changed = true;
            }
        }
        changed
    }

    /// Queues a whole frame for the wire; false if the transmit queue is full or gone.
    fn send(&mut self, bytes: Vec<u8>) -> bool {
        let Some(conn) = &self.conn else { return false };
        match conn.out.try_send(bytes) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                debug!("transmit queue full: frame dropped");
                false
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    }

    fn handle(&mut self, item: &Decoded, now: u64) {
        self.summary.commands += 1;
        let before = self.state.config;
        let reply = self.state.handle_decoded(item);
        let after = self.state.config;
        if !before.streaming() && after.streaming() {
            self.stream = Some(Stream { t0_us: now, k: 0, rate_hz: after.rate_hz() });
        } else if before.streaming() && !after.streaming() {
            self.stream = None;
        }
        debug!(?item, ?reply, "command");
        if let Packet::Nack { code, .. } = reply {
            info!(?code, ?item, "NACK");
        }
        let mut bytes = encode(&reply);
        self.corrupt(&mut bytes);
        if self.stalled {
            self.held_replies.push_back(bytes);
        } else if !self.send(bytes) {
            warn!("transmit queue full: reply dropped");
        }
    }
}
