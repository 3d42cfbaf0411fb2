//! The gateway's configuration (command line and environment).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

/// Everything `run` needs.
#[derive(Debug, Clone, clap::Args)]
pub struct Config {
    /// Address to listen on (loopback by default: the API controls hardware).
    #[arg(long, default_value = "127.0.0.1:8750")]
    pub listen: SocketAddr,
    /// Bearer token for state-changing routes; generated (and printed once) if absent.
    #[arg(long, env = "MAGTRACK_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Namespace of the iceoryx2 services (default: $MAGTRACK_NAMESPACE, else none).
    #[arg(long)]
    pub namespace: Option<String>,
    /// The recordings folder (downloads are read from here).
    #[arg(long, default_value = "recordings")]
    pub recordings: PathBuf,
    /// The poses files' folder (the outlets service's file outlet; downloads are read from here).
    #[arg(long, default_value = "poses")]
    pub poses: PathBuf,
    /// The state folder: profiles are kept in its `profiles/` (default: none, no profiles).
    #[arg(long)]
    pub state: Option<PathBuf>,
    /// An allowed browser Origin (CORS and WebSocket); repeatable. Default: the gateway's own
    /// http://127.0.0.1:PORT and http://localhost:PORT.
    #[arg(long = "allow-origin")]
    pub allow_origins: Vec<String>,
    /// A host name (or address) the Host header may name besides the loopback ones (localhost,
    /// 127.0.0.1, [::1]) and the listen address, with any port: the name a reverse proxy or
    /// the network uses for the gateway; repeatable. Other Host values get 421 (DNS rebinding).
    #[arg(long = "allowed-host")]
    pub allowed_hosts: Vec<String>,
    /// Deadline of a control call, ms.
    #[arg(long, default_value_t = 2000)]
    pub control_timeout_ms: u64,
    /// Deadline of an HTTP request, s (identify and gaze-reference requests get up to 125 s).
    #[arg(long, default_value_t = 10)]
    pub request_timeout_s: u64,
    /// Per-client WebSocket queue, messages (latest wins: the oldest is dropped when full). By
    /// default as deep as the gateway's iceoryx2 buffer (1.28 s at 200 Sa/s): a stall of the
    /// gateway that iceoryx2 rides out ends in a burst that would otherwise overflow here.
    #[arg(long, default_value_t = magtrack_wire::ipc::STREAM_BUFFER)]
    pub queue: usize,
    /// A WebSocket client whose queue stays full, or whose send blocks, this long is closed
    /// (1008), ms.
    #[arg(long, default_value_t = 5000)]
    pub stall_ms: u64,
    /// WebSocket clients at most.
    #[arg(long, default_value_t = 256)]
    pub max_clients: usize,
    /// HTTP requests in progress at most; beyond, 503 at once (load shedding).
    #[arg(long, default_value_t = 64)]
    pub max_concurrent: usize,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            listen: SocketAddr::from(([127, 0, 0, 1], 8750)),
            token: None,
            namespace: None,
            recordings: PathBuf::from("recordings"),
            poses: PathBuf::from("poses"),
            state: None,
            allow_origins: Vec::new(),
            allowed_hosts: Vec::new(),
            control_timeout_ms: 2000,
            request_timeout_s: 10,
            queue: magtrack_wire::ipc::STREAM_BUFFER,
            stall_ms: 5000,
            max_clients: 256,
            max_concurrent: 64,
        }
    }
}

impl Config {
    /// The control deadline.
    pub fn control_timeout(&self) -> Duration {
        Duration::from_millis(self.control_timeout_ms.max(1))
    }
    /// The stall limit.
    pub fn stall(&self) -> Duration {
        Duration::from_millis(self.stall_ms.max(1))
    }
    /// The allowed origins for a gateway bound on `port`.
    pub fn origins(&self, port: u16) -> Vec<String> {
        if self.allow_origins.is_empty() {
            vec![format!("http://127.0.0.1:{port}"), format!("http://localhost:{port}")]
        } else {
            self.allow_origins.iter().map(|o| o.trim_end_matches('/').to_owned()).collect()
        }
    }
}
