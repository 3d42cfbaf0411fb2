//! `magtrack up`: the whole system as separate processes — the simulated (or a real) board,
//! acquisition, tracker and gateway — supervised: a crashed child is restarted with backoff,
//! Ctrl-C or SIGTERM stops them all cleanly, stale iceoryx2 resources are removed at start.
//! The children are this same executable (`magtrack __service NAME …`), so one build has them.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use magtrack_process::Shutdown;
use serde::Deserialize;

/// Arguments of `magtrack up` (each overrides its key of the configuration file).
#[derive(Debug, clap::Args)]
pub struct UpArgs {
    /// Configuration TOML (every key documented in deploy/magtrack.toml); defaults if absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// A real board's serial device (instead of the simulated board).
    #[arg(long)]
    pub device: Option<String>,
    /// The simulated board's scenario.
    #[arg(long)]
    pub scenario: Option<String>,
    /// The gateway's address.
    #[arg(long)]
    pub listen: Option<String>,
    /// The iceoryx2 namespace.
    #[arg(long)]
    pub namespace: Option<String>,
    /// The simulated board's speed (device time per real time).
    #[arg(long)]
    pub speed: Option<f64>,
}

/// The configuration file (see deploy/magtrack.toml for every key).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct UpConfig {
    pub namespace: String,
    pub run_dir: PathBuf,
    pub geometry: String,
    pub board: BoardSection,
    pub acquisition: AcquisitionSection,
    pub tracker: TrackerSection,
    pub gateway: GatewaySection,
    pub supervisor: SupervisorSection,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct BoardSection {
    pub device: String,
    pub scenario: String,
    pub seed: u64,
    pub speed: f64,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct AcquisitionSection {
    pub recordings: PathBuf,
    pub calibration: String,
    pub min_free_mb: u64,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerSection {
    pub mode: String,
    pub structure: String,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct GatewaySection {
    pub listen: String,
    pub token: String,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorSection {
    pub restart_backoff_ms: u64,
    pub restart_backoff_max_ms: u64,
}

impl Default for UpConfig {
    fn default() -> Self {
        Self {
            namespace: String::new(),
            run_dir: PathBuf::from(".magtrack"),
            geometry: String::new(),
            board: BoardSection::default(),
            acquisition: AcquisitionSection::default(),
            tracker: TrackerSection::default(),
            gateway: GatewaySection::default(),
            supervisor: SupervisorSection::default(),
        }
    }
}

impl Default for BoardSection {
    fn default() -> Self {
        Self { device: String::new(), scenario: "helical".into(), seed: 1, speed: 1.0 }
    }
}

impl Default for AcquisitionSection {
    fn default() -> Self {
        Self {
            recordings: PathBuf::from("recordings"),
            calibration: String::new(),
            min_free_mb: magtrack_acquisition::config::DEFAULT_MIN_FREE_MB,
        }
    }
}

impl Default for TrackerSection {
    fn default() -> Self {
        Self { mode: "auto".into(), structure: String::new() }
    }
}

impl Default for GatewaySection {
    fn default() -> Self {
        Self { listen: "127.0.0.1:8750".into(), token: String::new() }
    }
}

impl Default for SupervisorSection {
    fn default() -> Self {
        Self { restart_backoff_ms: 100, restart_backoff_max_ms: 1000 }
    }
}

impl UpConfig {
    /// The file (or the defaults) with the command line's overrides.
    pub fn load(args: &UpArgs) -> anyhow::Result<Self> {
        let mut config = match &args.config {
            Some(path) => {
                let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
                toml::from_str(&text).with_context(|| format!("in {}", path.display()))?
            }
            None => UpConfig::default(),
        };
        if let Some(d) = &args.device {
            config.board.device = d.clone();
        }
        if let Some(s) = &args.scenario {
            config.board.scenario = s.clone();
        }
        if let Some(l) = &args.listen {
            config.gateway.listen = l.clone();
        }
        if let Some(n) = &args.namespace {
            config.namespace = n.clone();
        }
        if let Some(s) = args.speed {
            config.board.speed = s;
        }
        if let Err(e) = config.tracker.mode.parse::<magtrack_wire::control::TrackMode>() {
            bail!("tracker.mode = {}", e.detail);
        }
        if !(config.board.speed.is_finite() && config.board.speed > 0.0) {
            bail!("board.speed = {}; must be a positive number", config.board.speed);
        }
        if config.supervisor.restart_backoff_ms == 0
            || config.supervisor.restart_backoff_max_ms < config.supervisor.restart_backoff_ms
        {
            bail!("supervisor: need 0 < restart_backoff_ms <= restart_backoff_max_ms");
        }
        Ok(config)
    }

    /// The device the acquisition opens: the real board, or the simulated board's link.
    fn device(&self) -> PathBuf {
        if self.board.device.is_empty() { self.run_dir.join("board") } else { PathBuf::from(&self.board.device) }
    }

    /// Where the simulated board writes its factory calibration.
    fn factory_calibration(&self) -> PathBuf {
        self.run_dir.join("factory-calibration.json")
    }

    /// Every child in start order: (name, arguments).
    pub fn children(&self) -> Vec<(&'static str, Vec<String>)> {
        let mut out = Vec::new();
        let geometry = |args: &mut Vec<String>| {
            if !self.geometry.is_empty() {
                args.extend(["--geometry".into(), self.geometry.clone()]);
            }
        };
        if self.board.device.is_empty() {
            let mut args = vec![
                "--scenario".into(),
                self.board.scenario.clone(),
                "--seed".into(),
                self.board.seed.to_string(),
                "--speed".into(),
                self.board.speed.to_string(),
                "--link".into(),
                self.device().display().to_string(),
                "--factory-calibration".into(),
                self.factory_calibration().display().to_string(),
            ];
            geometry(&mut args);
            out.push(("simulator", args));
        }
        let mut args = vec![
            "--device".into(),
            self.device().display().to_string(),
            "--recordings".into(),
            self.acquisition.recordings.display().to_string(),
            "--min-free-mb".into(),
            self.acquisition.min_free_mb.to_string(),
        ];
        if !self.acquisition.calibration.is_empty() {
            args.extend(["--calibration".into(), self.acquisition.calibration.clone()]);
        } else if self.board.device.is_empty() {
            // The simulated board ships with its factory calibration, as a precalibrated board would.
            args.extend(["--calibration".into(), self.factory_calibration().display().to_string()]);
        }
        // Its recordings carry the array's positions, and its self-calibration refines on it.
        geometry(&mut args);
        out.push(("acquisition", args));
        let mut args = vec!["--mode".into(), self.tracker.mode.clone()];
        if !self.tracker.structure.is_empty() {
            args.extend(["--structure".into(), self.tracker.structure.clone()]);
        }
        geometry(&mut args);
        out.push(("tracker", args));
        let args = vec![
            "--listen".into(),
            self.gateway.listen.clone(),
            "--recordings".into(),
            self.acquisition.recordings.display().to_string(),
        ];
        out.push(("gateway", args));
        out
    }
}

/// The environment variable that tells a child `up` started it (its value: up's pid), so the
/// child asks the kernel to stop it when `up` dies.
pub const PARENT_ENV: &str = "MAGTRACK_UP_PID";

/// One supervised child.
struct Supervised {
    name: &'static str,
    args: Vec<String>,
    child: Option<Child>,
    started: Instant,
    crashes: u32,
    restart_at: Option<Instant>,
}

/// A line a child prints on stdout that `up` reads: the gateway's address.
enum Said {
    Listening(String),
}

/// 32 random bytes from the kernel, hex.
fn random_token() -> anyhow::Result<String> {
    use std::io::Read;
    let mut bytes = [0u8; 32];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("cannot read /dev/urandom")?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

fn spawn(
    exe: &Path,
    config: &UpConfig,
    token: &str,
    name: &'static str,
    args: &[String],
    said: &mpsc::Sender<Said>,
) -> anyhow::Result<Child> {
    let mut child = Command::new(exe)
        .arg("__service")
        .arg(name)
        .args(args)
        .env("MAGTRACK_NAMESPACE", &config.namespace)
        // In the environment, not the command line (which other local users can read); one
        // token for the whole run, so a restarted gateway keeps accepting the page's requests.
        .env("MAGTRACK_TOKEN", token)
        // The children's logs go through our stderr with a prefix: no colour codes.
        .env("NO_COLOR", "1")
        .env(PARENT_ENV, std::process::id().to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot start {name}"))?;
    let (stdout, stderr) = (child.stdout.take().unwrap(), child.stderr.take().unwrap());
    let tx = said.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Some(url) = line.strip_prefix("listening ") {
                let _ = tx.send(Said::Listening(url.trim().to_owned()));
            } else if line.starts_with("token ") {
                // The gateway prints a token it generated; ours is set, so this does not happen.
            } else {
                eprintln!("[{name}] {line}");
            }
        }
    });
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("[{name}] {line}");
        }
    });
    Ok(child)
}

fn terminate(child: &Child) {
    if let Some(pid) = rustix::process::Pid::from_raw(child.id() as i32) {
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
    }
}

/// Runs `magtrack up` until SIGINT or SIGTERM.
pub fn run(args: &UpArgs) -> anyhow::Result<()> {
    let config = UpConfig::load(args)?;
    let shutdown = Shutdown::on_signals().context("cannot install the signal handler")?;
    std::fs::create_dir_all(&config.run_dir).with_context(|| format!("cannot create {}", config.run_dir.display()))?;
    std::fs::create_dir_all(&config.acquisition.recordings)
        .with_context(|| format!("cannot create {}", config.acquisition.recordings.display()))?;
    // Opening a node removes what dead nodes (a crashed earlier run) left in shared memory.
    drop(magtrack_wire::ipc::node("magtrack-up")?);
    let exe = std::env::current_exe().context("cannot find the magtrack executable")?;
    let (said_tx, said_rx) = mpsc::channel();
    let mut children: Vec<Supervised> = config
        .children()
        .into_iter()
        .map(|(name, args)| Supervised {
            name,
            args,
            child: None,
            started: Instant::now(),
            crashes: 0,
            restart_at: Some(Instant::now()),
        })
        .collect();
    let board_link = config.board.device.is_empty().then(|| config.device());
    let token = match (config.gateway.token.as_str(), std::env::var("MAGTRACK_TOKEN")) {
        ("", Ok(t)) if !t.is_empty() => t,
        ("", _) => random_token()?,
        (t, _) => t.to_owned(),
    };
    let (mut url, mut announced) = (None, false);
    while !shutdown.is_requested() {
        for c in children.iter_mut() {
            if let Some(child) = &mut c.child
                && let Ok(Some(status)) = child.try_wait()
            {
                if c.started.elapsed() >= Duration::from_secs(10) {
                    c.crashes = 0;
                }
                c.crashes += 1;
                let backoff = (config.supervisor.restart_backoff_ms << (c.crashes - 1).min(10))
                    .min(config.supervisor.restart_backoff_max_ms);
                eprintln!("magtrack: {} exited ({status}); restarting in {backoff} ms", c.name);
                c.child = None;
                c.restart_at = Some(Instant::now() + Duration::from_millis(backoff));
            }
            // Start in order: acquisition only once the simulated board's link exists.
            let waiting_for_board = c.name != "simulator" && board_link.as_ref().is_some_and(|l| !l.exists());
            if c.child.is_none() && c.restart_at.is_some_and(|t| Instant::now() >= t) && !waiting_for_board {
                match spawn(&exe, &config, &token, c.name, &c.args, &said_tx) {
                    Ok(child) => {
                        c.child = Some(child);
                        c.started = Instant::now();
                        c.restart_at = None;
                    }
                    Err(e) => {
                        eprintln!("magtrack: {e:#}");
                        c.restart_at =
                            Some(Instant::now() + Duration::from_millis(config.supervisor.restart_backoff_max_ms));
                    }
                }
            }
        }
        while let Ok(s) = said_rx.try_recv() {
            match s {
                Said::Listening(u) => url = Some(u),
            }
        }
        if !announced && let Some(u) = &url {
            println!("magtrack: page {u}/#token={token}");
            println!("magtrack: token {token}");
            announced = true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    eprintln!("magtrack: stopping");
    // Stop in reverse order: consumers before producers, the board last.
    for c in children.iter().rev() {
        if let Some(child) = &c.child {
            terminate(child);
        }
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    for c in children.iter_mut().rev() {
        if let Some(child) = &mut c.child {
            while Instant::now() < deadline && matches!(child.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(20));
            }
            if matches!(child.try_wait(), Ok(None)) {
                eprintln!("magtrack: {} did not stop in time; killing it", c.name);
                let _ = child.kill();
            }
            let _ = child.wait();
        }
    }
    drop(magtrack_wire::ipc::node("magtrack-up")?);
    if let Some(link) = board_link {
        let _ = std::fs::remove_file(link);
    }
    eprintln!("magtrack: stopped");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_child_that_knows_the_array_gets_the_geometry() {
        let config = UpConfig { geometry: "array.toml".into(), ..UpConfig::default() };
        let children = config.children();
        let with: Vec<&str> = children
            .iter()
            .filter(|(_, args)| args.windows(2).any(|w| w[0] == "--geometry" && w[1] == "array.toml"))
            .map(|(name, _)| *name)
            .collect();
        assert_eq!(with, ["simulator", "acquisition", "tracker"]);
        let plain = UpConfig::default().children();
        assert!(plain.iter().all(|(_, args)| !args.contains(&"--geometry".to_owned())));
    }
}
