//! `magtrack up`: the whole system as separate processes — the simulated (or a real) board,
//! acquisition, tracker, outlets and gateway — checked before anything starts (`preflight`), then
//! supervised: a crashed child is restarted with backoff, one failing on its configuration
//! stops the system, Ctrl-C or SIGTERM stops the children in turn (consumers first).
//! The children are this same executable (`magtrack __service NAME …`), so one build has them.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use magtrack_process::Shutdown;
use serde::Deserialize;

/// What `--scenario` says (a test checks it names every built-in scenario).
const SCENARIO_HELP: &str = "The simulated board's scenario: static, circular, helical, eye, calibration, refine, \
refine-eye, eye-real-magnets, eye-room, or a scenario TOML file (docs/src/reference/scenarios.md) [default: helical]";

/// Arguments of `magtrack up` (each overrides its key of the configuration file).
#[derive(Debug, clap::Args)]
pub struct UpArgs {
    /// Configuration TOML (every key documented in deploy/magtrack.toml) [default: none, the
    /// defaults shown there].
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// A real board's serial device, e.g. /dev/ttyACM0 [default: none, the simulated board].
    #[arg(long)]
    pub device: Option<String>,
    #[arg(long, help = SCENARIO_HELP)]
    pub scenario: Option<String>,
    /// The gateway's address, IP:PORT (port 0: any free port) [default: 127.0.0.1:8750].
    #[arg(long)]
    pub listen: Option<String>,
    /// The iceoryx2 namespace; two systems on one machine need two [default: none].
    #[arg(long)]
    pub namespace: Option<String>,
    /// The simulated board's speed (device time per real time) [default: 1].
    #[arg(long)]
    pub speed: Option<f64>,
    /// The state folder: every setting changed at run time is saved there as it changes and
    /// restored at the next start [default: $XDG_STATE_HOME/magtrack/<namespace>, else
    /// ~/.local/state/magtrack/<namespace>; "default" for no namespace].
    #[arg(long)]
    pub state: Option<PathBuf>,
    /// Start from the configuration alone: the saved state is set aside (kept, renamed
    /// state.json.before-fresh-<time>), and what is changed from now on is saved anew.
    #[arg(long)]
    pub fresh: bool,
    /// A profile (kept in the state folder by PUT /api/v1/profiles/NAME) to put in effect at
    /// start: its structure, gaze reference and filter, over the saved ones.
    #[arg(long)]
    pub profile: Option<String>,
}

/// The configuration file (see deploy/magtrack.toml for every key).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct UpConfig {
    pub namespace: String,
    pub run_dir: PathBuf,
    pub state_dir: PathBuf,
    pub geometry: String,
    pub board: BoardSection,
    pub acquisition: AcquisitionSection,
    pub tracker: TrackerSection,
    pub gateway: GatewaySection,
    pub supervisor: SupervisorSection,
    /// The outlets (the outlets service reads this table from the same file).
    pub outlets: magtrack_wire::outlets::OutletsSettings,
    /// The file this was read from.
    #[serde(skip)]
    pub file: Option<PathBuf>,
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
    pub disturbance_sigma: f64,
    pub ambient: String,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct GatewaySection {
    pub listen: String,
    pub token: String,
    pub allowed_hosts: Vec<String>,
}

#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorSection {
    pub restart_backoff_ms: u64,
    pub restart_backoff_max_ms: u64,
    pub give_up_after: u32,
}

impl Default for UpConfig {
    fn default() -> Self {
        Self {
            namespace: String::new(),
            run_dir: PathBuf::new(),
            state_dir: PathBuf::new(),
            geometry: String::new(),
            board: BoardSection::default(),
            acquisition: AcquisitionSection::default(),
            tracker: TrackerSection::default(),
            gateway: GatewaySection::default(),
            supervisor: SupervisorSection::default(),
            outlets: magtrack_wire::outlets::OutletsSettings::default(),
            file: None,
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
        Self { mode: "auto".into(), structure: String::new(), disturbance_sigma: 0.0, ambient: "auto".into() }
    }
}

impl Default for GatewaySection {
    fn default() -> Self {
        Self { listen: "127.0.0.1:8750".into(), token: String::new(), allowed_hosts: Vec::new() }
    }
}

impl Default for SupervisorSection {
    fn default() -> Self {
        Self { restart_backoff_ms: 100, restart_backoff_max_ms: 1000, give_up_after: 5 }
    }
}

impl UpConfig {
    /// The file (or the defaults) with the command line's overrides.
    pub fn load(args: &UpArgs) -> anyhow::Result<Self> {
        let mut config = match &args.config {
            Some(path) => {
                let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
                UpConfig {
                    file: Some(path.clone()),
                    ..toml::from_str(&text).with_context(|| format!("in {}", path.display()))?
                }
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
        if config.run_dir.as_os_str().is_empty() {
            config.run_dir = state_base().join(namespace_label(&config.namespace));
        }
        if let Some(s) = &args.state {
            config.state_dir = s.clone();
        }
        if config.state_dir.as_os_str().is_empty() {
            config.state_dir = saved_state_base().join(namespace_label(&config.namespace));
        }
        if let Some(s) = args.speed {
            config.board.speed = s;
        }
        if let Err(e) = config.tracker.mode.parse::<magtrack_wire::control::TrackMode>() {
            bail!("tracker.mode = {}", e.detail);
        }
        if let Err(e) = config.tracker.ambient.parse::<magtrack_physics::AmbientModel>() {
            bail!("tracker.ambient = {e}");
        }
        if !(config.board.speed.is_finite() && config.board.speed > 0.0) {
            bail!("board.speed = {}; must be a positive number", config.board.speed);
        }
        if config.supervisor.restart_backoff_ms == 0
            || config.supervisor.restart_backoff_max_ms < config.supervisor.restart_backoff_ms
        {
            bail!("supervisor: need 0 < restart_backoff_ms <= restart_backoff_max_ms");
        }
        if let Err(e) = config.outlets.validate() {
            bail!("outlets.{}: {}", e.field.unwrap_or_default(), e.detail);
        }
        if config.supervisor.give_up_after == 0 {
            bail!("supervisor.give_up_after = 0; must be at least 1");
        }
        Ok(config)
    }

    /// The gateway's address, checked.
    pub fn listen_addr(&self) -> anyhow::Result<SocketAddr> {
        self.gateway.listen.parse::<SocketAddr>().map_err(|_| {
            anyhow::anyhow!(
                "gateway.listen (--listen) = {:?} is not an address; give IP:PORT, e.g. 127.0.0.1:8750 \
                 (port 0: any free port)",
                self.gateway.listen
            )
        })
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
        // The services that keep settings changed at run time share one state document.
        let state = |args: &mut Vec<String>| args.extend(["--state".into(), self.state_dir.display().to_string()]);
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
        state(&mut args);
        out.push(("acquisition", args));
        let mut args = vec!["--mode".into(), self.tracker.mode.clone()];
        if !self.tracker.structure.is_empty() {
            args.extend(["--structure".into(), self.tracker.structure.clone()]);
        }
        if self.tracker.disturbance_sigma != 0.0 {
            args.extend(["--disturbance-sigma".into(), self.tracker.disturbance_sigma.to_string()]);
        }
        args.extend(["--ambient".into(), self.tracker.ambient.clone()]);
        geometry(&mut args);
        state(&mut args);
        out.push(("tracker", args));
        // The outlets read their table of the same file (none: every outlet off).
        let mut args = match &self.file {
            Some(file) => vec!["--config".into(), file.display().to_string()],
            None => Vec::new(),
        };
        state(&mut args);
        out.push(("outlets", args));
        let mut args = vec![
            "--listen".into(),
            self.gateway.listen.clone(),
            "--recordings".into(),
            self.acquisition.recordings.display().to_string(),
            "--poses".into(),
            self.outlets.file.folder.clone(),
        ];
        for host in &self.gateway.allowed_hosts {
            args.extend(["--allowed-host".into(), host.clone()]);
        }
        state(&mut args);
        out.push(("gateway", args));
        out
    }
}

/// The environment variable that tells a child `up` started it (its value: up's pid), so the
/// child asks the kernel to stop it when `up` dies.
pub const PARENT_ENV: &str = "MAGTRACK_UP_PID";

/// Where `up` keeps its runtime state (device link, factory calibration, the namespace locks):
/// `$XDG_RUNTIME_DIR/magtrack`, else `<temp>/magtrack-<uid>`; never the working folder.
pub fn state_base() -> PathBuf {
    match std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from) {
        Some(dir) if dir.is_dir() => dir.join("magtrack"),
        _ => std::env::temp_dir().join(format!("magtrack-{}", rustix::process::getuid().as_raw())),
    }
}

/// Where `up` keeps the saved state of each namespace (settings changed at run time, which
/// outlive a reboot, unlike the runtime state): `$XDG_STATE_HOME/magtrack`, else
/// `~/.local/state/magtrack`, else beside the runtime state.
pub fn saved_state_base() -> PathBuf {
    let absolute = |v: std::ffi::OsString| Some(PathBuf::from(v)).filter(|p| p.is_absolute());
    if let Some(dir) = std::env::var_os("XDG_STATE_HOME").and_then(absolute) {
        return dir.join("magtrack");
    }
    match std::env::var_os("HOME").and_then(absolute) {
        Some(home) => home.join(".local/state/magtrack"),
        None => state_base().join("saved"),
    }
}

/// A namespace as a file name ("" is `default`).
fn namespace_label(namespace: &str) -> String {
    if namespace.is_empty() { "default".into() } else { namespace.replace(['/', '\\'], "_") }
}

/// The namespace's lock, held while this `up` runs (the kernel drops it when the process dies,
/// so a crashed `up` leaves nothing stale); the file says the holder's pid.
#[derive(Debug)]
struct NamespaceLock {
    _file: std::fs::File,
}

impl NamespaceLock {
    fn take(namespace: &str) -> anyhow::Result<Self> {
        use std::io::{Read, Seek, Write};
        let dir = state_base();
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let path = dir.join(format!("{}.lock", namespace_label(namespace)));
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let shown = if namespace.is_empty() {
                    "the default namespace".to_owned()
                } else {
                    format!("namespace {namespace:?}")
                };
                bail!(
                    "{shown} is in use by a running magtrack up (pid {}); stop it, or start this one \
                     in another namespace with --namespace NAME (and another --listen address)",
                    holder.trim()
                );
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("cannot lock {}", path.display()));
            }
        }
        file.set_len(0)?;
        file.rewind()?;
        write!(file, "{}", std::process::id())?;
        Ok(Self { _file: file })
    }
}

/// Everything `up` checks before it starts a child, each failure naming what to change: the
/// namespace is free (no other `up` holds it), the listen address is an address and free, the
/// scenario exists; a real device that does not exist (yet) is a warning (acquisition keeps
/// trying, and its status says why the link is down).
fn preflight(config: &UpConfig) -> anyhow::Result<NamespaceLock> {
    let lock = NamespaceLock::take(&config.namespace)?;
    let addr = config.listen_addr()?;
    if addr.port() != 0 {
        std::net::TcpListener::bind(addr).map_err(|e| {
            anyhow::anyhow!(
                "cannot listen on {addr} (gateway.listen, --listen): {e}; another program (or magtrack \
                 up) uses it: stop it, or choose another address with --listen"
            )
        })?;
    }
    if config.board.device.is_empty() {
        magtrack_simulator::Scenario::load(&config.board.scenario).map_err(|e| anyhow::anyhow!("--scenario: {e:#}"))?;
    } else if !Path::new(&config.board.device).exists() {
        eprintln!(
            "magtrack: warning: device {} does not exist (yet); acquisition keeps trying to open it, \
             and its status shows the link down with the reason",
            config.board.device
        );
    }
    Ok(lock)
}

/// What `up` says once at start when a real board is tracked with the shipped geometry (no
/// `geometry` configured): a board of another geometry would track wrongly with no other hint.
/// The tracker's status says the same (`geometry: "shipped default"`).
fn shipped_geometry_note(config: &UpConfig) -> Option<String> {
    (!config.board.device.is_empty() && config.geometry.is_empty()).then(|| {
        format!(
            "magtrack: note: no geometry configured; the {} geometry (shared/physics/defaults.toml: its \
             sensor array and magnets) is used for {}: if your board or magnets differ, set `geometry` in \
             the configuration file (--config)",
            magtrack_wire::control::SHIPPED_GEOMETRY,
            config.board.device
        )
    })
}

/// One supervised child.
struct Supervised {
    name: &'static str,
    args: Vec<String>,
    child: Option<Child>,
    started: Instant,
    crashes: u32,
    /// Failed exits in a row, each soon after its start (a crash loop).
    quick_failures: u32,
    restart_at: Option<Instant>,
    /// The child's last error line (`…: error: …`).
    last_error: Arc<Mutex<Option<String>>>,
}

/// A child that failed within this time of its start counts towards giving up.
const QUICK_FAILURE: Duration = Duration::from_secs(10);
/// How long a stopping child gets before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(3);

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
    last_error: &Arc<Mutex<Option<String>>>,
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
    let last_error = last_error.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if line.contains(": error: ") {
                *last_error.lock().unwrap() = Some(line.clone());
            }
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

/// Runs `magtrack up` until SIGINT or SIGTERM, or until a child fails on its configuration or
/// in a loop (then stops the others and returns the error).
pub fn run(args: &UpArgs) -> anyhow::Result<()> {
    let config = UpConfig::load(args)?;
    let _lock = preflight(&config)?;
    if let Some(note) = shipped_geometry_note(&config) {
        eprintln!("{note}");
    }
    let shutdown = Shutdown::on_signals().context("cannot install the signal handler")?;
    let state = magtrack_process::StateFolder::new(&config.state_dir);
    if args.fresh {
        match state.set_aside("before-fresh") {
            Ok(Some(aside)) => println!("magtrack: --fresh: the saved state was set aside as {}", aside.display()),
            Ok(None) => println!("magtrack: --fresh: there was no saved state"),
            Err(e) => bail!("--fresh: cannot set {} aside: {e}", state.document().display()),
        }
    }
    println!("magtrack: state {}", state.document().display());
    if let Some(name) = &args.profile {
        let store = magtrack_process::profiles::ProfileStore::new(&config.state_dir);
        if store.get(name).map_err(|e| anyhow::anyhow!("--profile {name}: {e}"))?.is_none() {
            let known = store.list().unwrap_or_default();
            bail!(
                "--profile {name}: no such profile in {}; there are: {} (keep one with PUT /api/v1/profiles/NAME)",
                config.state_dir.join("profiles").display(),
                if known.is_empty() { "none".into() } else { known.join(", ") }
            );
        }
    }
    std::fs::create_dir_all(&config.run_dir).with_context(|| format!("cannot create {}", config.run_dir.display()))?;
    std::fs::create_dir_all(&config.acquisition.recordings)
        .with_context(|| format!("cannot create {}", config.acquisition.recordings.display()))?;
    // Opening a node removes what dead nodes (a crashed earlier run) left in shared memory.
    drop(magtrack_wire::ipc::node("magtrack-up")?);
    let exe = std::env::current_exe().context("cannot find the magtrack executable")?;
    let args_profile = args.profile.clone();
    let (said_tx, said_rx) = mpsc::channel();
    let mut children: Vec<Supervised> = config
        .children()
        .into_iter()
        .map(|(name, mut args)| {
            // The profile is put in effect once, at the system's start: a restarted tracker
            // keeps what was set since (its saved state holds the profile's settings).
            if let (Some(profile), "tracker") = (&args_profile, name) {
                args.extend(["--profile".into(), profile.clone()]);
            }
            (name, args)
        })
        .map(|(name, args)| Supervised {
            name,
            args,
            child: None,
            started: Instant::now(),
            crashes: 0,
            quick_failures: 0,
            restart_at: Some(Instant::now()),
            last_error: Arc::default(),
        })
        .collect();
    let board_link = config.board.device.is_empty().then(|| config.device());
    let token = match (config.gateway.token.as_str(), std::env::var("MAGTRACK_TOKEN")) {
        ("", Ok(t)) if !t.is_empty() => t,
        ("", _) => random_token()?,
        (t, _) => t.to_owned(),
    };
    let (mut url, mut announced) = (None, false);
    let mut failure: Option<anyhow::Error> = None;
    'supervise: while !shutdown.is_requested() {
        for c in children.iter_mut() {
            if let Some(child) = &mut c.child
                && let Ok(Some(status)) = child.try_wait()
            {
                let ran = c.started.elapsed();
                c.child = None;
                let last_error =
                    c.last_error.lock().unwrap().clone().unwrap_or_else(|| format!("{} exited ({status})", c.name));
                if status.code() == Some(i32::from(magtrack_process::EXIT_CONFIG)) {
                    eprintln!("magtrack: {} failed on its configuration; stopping the system", c.name);
                    failure = Some(anyhow::anyhow!("{}: {last_error}", c.name));
                    break 'supervise;
                }
                // A failure of its own (not a signal from outside, e.g. kill -9) soon after the start.
                if status.code().is_some() && ran < QUICK_FAILURE {
                    c.quick_failures += 1;
                } else {
                    c.quick_failures = 0;
                }
                if c.quick_failures >= config.supervisor.give_up_after {
                    eprintln!(
                        "magtrack: {} failed {} times in a row within {} s of its start; giving up",
                        c.name,
                        c.quick_failures,
                        QUICK_FAILURE.as_secs()
                    );
                    failure = Some(anyhow::anyhow!(
                        "{} keeps failing ({} times in a row); its last error: {last_error}",
                        c.name,
                        c.quick_failures
                    ));
                    break 'supervise;
                }
                if ran >= QUICK_FAILURE {
                    c.crashes = 0;
                }
                c.crashes += 1;
                let backoff = (config.supervisor.restart_backoff_ms << (c.crashes - 1).min(10))
                    .min(config.supervisor.restart_backoff_max_ms);
                eprintln!("magtrack: {} exited ({status}); restarting in {backoff} ms", c.name);
                c.restart_at = Some(Instant::now() + Duration::from_millis(backoff));
            }
            // Start in order: acquisition only once the simulated board's link exists.
            let waiting_for_board = c.name != "simulator" && board_link.as_ref().is_some_and(|l| !l.exists());
            if c.child.is_none() && c.restart_at.is_some_and(|t| Instant::now() >= t) && !waiting_for_board {
                *c.last_error.lock().unwrap() = None;
                match spawn(&exe, &config, &token, c.name, &c.args, &said_tx, &c.last_error) {
                    Ok(child) => {
                        c.child = Some(child);
                        c.started = Instant::now();
                        c.restart_at = None;
                        if let Some(i) = c.args.iter().position(|a| a == "--profile") {
                            c.args.drain(i..i + 2);
                        }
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
    // In reverse order, each gone before the next is asked: consumers before producers, the
    // board last (a board stopped first is a lost device to the acquisition).
    for c in children.iter_mut().rev() {
        if let Some(child) = &mut c.child {
            terminate(child);
            let deadline = Instant::now() + STOP_GRACE;
            while Instant::now() < deadline && matches!(child.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(10));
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
    match failure {
        Some(e) => Err(e),
        None => {
            eprintln!("magtrack: stopped");
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_documented_file_is_the_defaults_and_allowed_hosts_reach_the_gateway() {
        let documented: UpConfig = toml::from_str(include_str!("../../../deploy/magtrack.toml")).unwrap();
        assert_eq!(documented, UpConfig::default(), "deploy/magtrack.toml shows the defaults");
        let config = UpConfig {
            gateway: GatewaySection { allowed_hosts: vec!["tracker.lab:8750".into()], ..GatewaySection::default() },
            ..UpConfig::default()
        };
        let children = config.children();
        let (_, gateway) = children.iter().find(|(name, _)| *name == "gateway").unwrap();
        assert!(gateway.windows(2).any(|w| w[0] == "--allowed-host" && w[1] == "tracker.lab:8750"), "{gateway:?}");
    }

    /// A headless lab (the guide's docs/src/operations/systemd.md) runs what `up` runs with a
    /// real board: every such service has its unit in deploy/, wanted by the target, and its
    /// binary in the guide's install line.
    #[test]
    fn every_service_up_starts_for_a_real_board_has_a_systemd_unit_wanted_by_the_target() {
        let deploy = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy");
        let read = |name: &str| std::fs::read_to_string(deploy.join(name)).unwrap_or_default();
        let target = read("magtrack.target");
        let wants: Vec<&str> =
            target.lines().filter_map(|l| l.strip_prefix("Wants=")).flat_map(str::split_whitespace).collect();
        let guide =
            std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/src/operations/systemd.md"))
                .unwrap_or_default();
        let install = guide.lines().find(|l| l.contains("install -m755")).unwrap_or_default();
        let real = UpConfig {
            board: BoardSection { device: "/dev/magtrack-board".into(), ..BoardSection::default() },
            ..UpConfig::default()
        };
        let names: Vec<&str> = real.children().iter().map(|(name, _)| *name).collect();
        assert!(names.contains(&"outlets"), "{names:?}");
        for name in names {
            let unit = format!("magtrack-{name}.service");
            let text = read(&unit);
            assert!(
                text.lines().any(|l| l.starts_with(&format!("ExecStart=/usr/local/bin/magtrack-{name} "))),
                "deploy/{unit} starts magtrack-{name}"
            );
            assert!(wants.contains(&unit.as_str()), "magtrack.target wants {unit}: {wants:?}");
            assert!(
                install.contains(&format!(",-{name}")),
                "the guide's systemd page installs magtrack-{name}: {install}"
            );
        }
    }

    #[test]
    fn the_scenario_help_names_every_built_in_scenario() {
        for name in magtrack_simulator::scenario::PRESETS {
            assert!(
                SCENARIO_HELP.contains(&format!("{name},")) || SCENARIO_HELP.contains(&format!(" {name} ")),
                "{name}"
            );
        }
    }

    #[test]
    fn the_runtime_state_is_not_in_the_working_folder() {
        let config = UpConfig::load(&UpArgs {
            config: None,
            device: None,
            scenario: None,
            listen: None,
            namespace: Some("ns1".into()),
            speed: None,
            state: None,
            fresh: false,
            profile: None,
        })
        .unwrap();
        assert!(config.run_dir.is_absolute(), "{}", config.run_dir.display());
        assert!(config.run_dir.ends_with("ns1"), "{}", config.run_dir.display());
    }

    #[test]
    fn an_unknown_ambient_model_is_named_with_the_allowed_ones() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("magtrack.toml");
        std::fs::write(&file, "[tracker]\nambient = \"flat\"\n").unwrap();
        let args = UpArgs {
            config: Some(file),
            device: None,
            scenario: None,
            listen: None,
            namespace: None,
            speed: None,
            state: None,
            fresh: false,
            profile: None,
        };
        let e = UpConfig::load(&args).unwrap_err().to_string();
        assert!(e.contains("tracker.ambient") && e.contains("\"flat\"") && e.contains("\"auto\""), "{e}");
    }

    #[test]
    fn a_listen_value_that_is_not_an_address_is_named() {
        let config = UpConfig {
            gateway: GatewaySection { listen: "8751".into(), ..GatewaySection::default() },
            ..UpConfig::default()
        };
        let e = config.listen_addr().unwrap_err().to_string();
        assert!(e.contains("\"8751\"") && e.contains("IP:PORT"), "{e}");
    }

    #[test]
    fn a_real_board_without_a_geometry_is_told_the_shipped_default_is_used() {
        let board = |device: &str| BoardSection { device: device.into(), ..BoardSection::default() };
        let real = UpConfig { board: board("/dev/ttyACM0"), ..UpConfig::default() };
        let note = shipped_geometry_note(&real).expect("a note for a real board without a geometry");
        assert!(note.contains("shipped default") && note.contains("/dev/ttyACM0"), "{note}");
        assert_eq!(shipped_geometry_note(&UpConfig { geometry: "array.toml".into(), ..real }), None);
        // The simulated board is made of the same shipped geometry: nothing to say.
        assert_eq!(shipped_geometry_note(&UpConfig::default()), None);
    }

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
