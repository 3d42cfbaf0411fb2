//! Test host: spawns the simulator binary, parses its `device` lines, and talks protocol v1
//! to it over the real serialport crate with magtrack-board's `Decoder`.
#![allow(dead_code)]

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use magtrack_board::{DataFrame, Decoded, Decoder, Packet, RawConfig, encode};
use serialport::TTYPort;

/// The simulator process and its stdout lines.
pub struct Sim {
    pub child: Child,
    lines: mpsc::Receiver<String>,
}

impl Sim {
    pub fn spawn(args: &[&str]) -> (Sim, PathBuf) {
        let mut child = Command::new(env!("CARGO_BIN_EXE_magtrack-simulator"))
            .args(args)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn the simulator");
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut sim = Sim { child, lines };
        let device = sim.next_device(Duration::from_secs(10)).expect("a device line");
        (sim, device)
    }

    /// The next `device PATH` line.
    pub fn next_device(&mut self, timeout: Duration) -> Option<PathBuf> {
        let line = self.lines.recv_timeout(timeout).ok()?;
        let path = line.strip_prefix("device ").unwrap_or_else(|| panic!("unexpected stdout line {line:?}"));
        Some(PathBuf::from(path))
    }

    /// SIGTERM, then the exit status must be success.
    pub fn terminate(mut self) {
        let status = Command::new("kill").arg("-TERM").arg(self.child.id().to_string()).status().unwrap();
        assert!(status.success());
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                assert!(status.success(), "simulator exit status {status}");
                return;
            }
            assert!(Instant::now() < deadline, "the simulator did not stop on SIGTERM");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A host on the simulator's pty.
pub struct Host {
    pub port: TTYPort,
    pub decoder: Decoder,
    pub data: VecDeque<(Instant, DataFrame)>,
    pub corrupt: u64,
    /// Set when the port reported a hang-up or an error.
    pub hung_up: bool,
    next_id: u16,
}

impl Host {
    pub fn open(device: &Path) -> Host {
        let port = serialport::new(device.to_string_lossy(), 115_200)
            .timeout(Duration::from_millis(5))
            .open_native()
            .expect("open the simulator's pty");
        let mut host =
            Host { port, decoder: Decoder::new(), data: VecDeque::new(), corrupt: 0, hung_up: false, next_id: 1 };
        host.write(&[0x00]);
        host
    }

    pub fn write(&mut self, bytes: &[u8]) {
        self.port.write_all(bytes).expect("write to the pty");
    }

    /// Reads what is there (waiting up to the port timeout); returns the non-DATA packets.
    pub fn pump(&mut self) -> Vec<Packet> {
        let mut buf = [0u8; 4096];
        let mut replies = Vec::new();
        match self.port.read(&mut buf) {
            Ok(0) => self.hung_up = true,
            Ok(n) => {
                let now = Instant::now();
                for item in self.decoder.push(&buf[..n]) {
                    match item {
                        Decoded::Packet(Packet::Data(frame)) => self.data.push_back((now, frame)),
                        Decoded::Packet(p) => replies.push(p),
                        Decoded::Corrupt { .. } => self.corrupt += 1,
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(_) => {
                self.hung_up = true;
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        replies
    }

    fn fresh_id(&mut self) -> u16 {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1).max(1);
        id
    }

    /// Sends a command built for a fresh request id and returns its reply, resending after
    /// 250 ms without one (the protocol's rule) up to 8 times.
    pub fn command(&mut self, make: impl Fn(u16) -> Packet) -> Packet {
        let id = self.fresh_id();
        let frame = encode(&make(id));
        self.exchange(&frame, id)
    }

    /// Sends raw bytes and waits for a reply with request id `id`, resending as `command` does.
    pub fn exchange(&mut self, frame: &[u8], id: u16) -> Packet {
        for _ in 0..8 {
            self.write(frame);
            let deadline = Instant::now() + Duration::from_millis(250);
            while Instant::now() < deadline {
                if let Some(p) = self.pump().into_iter().find(|p| p.request_id() == Some(id)) {
                    return p;
                }
            }
        }
        panic!("no reply with request id {id}");
    }

    pub fn config_get(&mut self) -> RawConfig {
        match self.command(|request_id| Packet::ConfigGet { request_id }) {
            Packet::Config { config, .. } => config,
            other => panic!("CONFIG_GET answered {other:?}"),
        }
    }

    pub fn config_set(&mut self, config: RawConfig) -> Packet {
        self.command(|request_id| Packet::ConfigSet { request_id, config })
    }

    /// The next DATA frame within `timeout`.
    pub fn next_data(&mut self, timeout: Duration) -> Option<(Instant, DataFrame)> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(f) = self.data.pop_front() {
                return Some(f);
            }
            if Instant::now() >= deadline || self.hung_up {
                return None;
            }
            self.pump();
        }
    }

    /// Reads and drops input for `d` (DATA included).
    pub fn drain(&mut self, d: Duration) {
        let deadline = Instant::now() + d;
        while Instant::now() < deadline {
            self.pump();
        }
        self.data.clear();
    }
}

pub fn ack_for(reply: &Packet, command: u8) -> bool {
    matches!(reply, Packet::Ack { command: c, .. } if *c == command)
}
