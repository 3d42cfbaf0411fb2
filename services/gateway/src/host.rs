//! The Host check against DNS rebinding: a page of another site whose name resolves to this
//! machine reaches the gateway with its own name in Host; only the gateway's names pass (421).

use std::net::SocketAddr;

use axum::extract::{Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use crate::AppState;
use crate::error::ApiError;

/// The names the Host header may give.
#[derive(Debug, Clone)]
pub struct AllowedHosts {
    /// The gateway's port: what loopback names must come with.
    port: u16,
    /// Loopback names and the listen address, lower case, bracketed IPv6.
    own: Vec<String>,
    /// `--allowed-host` values: (name, port if one was given).
    extra: Vec<(String, Option<u16>)>,
}

/// `host` or `host:port` split, the host lower case (IPv6 keeps its brackets); `None` for a
/// malformed port.
fn split(authority: &str) -> Option<(String, Option<u16>)> {
    let authority = authority.trim();
    let (host, port) = match authority.rfind(':') {
        Some(i) if !authority[i..].contains(']') => (&authority[..i], Some(authority[i + 1..].parse().ok()?)),
        _ => (authority, None),
    };
    Some((host.to_ascii_lowercase(), port))
}

impl AllowedHosts {
    /// For a gateway listening on `listen` (its actual port `port`) with the `--allowed-host`
    /// values `extra`.
    pub fn new(listen: SocketAddr, port: u16, extra: &[String]) -> Self {
        let mut own: Vec<String> = ["localhost", "127.0.0.1", "[::1]"].map(str::to_owned).to_vec();
        // An unspecified address (0.0.0.0, ::) is no name; the machine's names need --allowed-host.
        if !listen.ip().is_unspecified() {
            let ip = SocketAddr::new(listen.ip(), port).to_string();
            own.extend(split(&ip).map(|(h, _)| h).filter(|h| !own.contains(h)));
        }
        Self { port, own, extra: extra.iter().filter_map(|e| split(e)).collect() }
    }

    /// Whether `authority` (a Host value) names this gateway. Without a port it means 80.
    pub fn allows(&self, authority: &str) -> bool {
        let Some((host, port)) = split(authority) else { return false };
        let port_or_default = port.unwrap_or(80);
        (port_or_default == self.port && self.own.contains(&host))
            || self.extra.iter().any(|(name, p)| *name == host && p.is_none_or(|p| Some(p) == port))
    }

    /// The allowed values, for an error's detail.
    pub fn describe(&self) -> String {
        let own = self.own.iter().map(|h| format!("{h}:{}", self.port));
        let extra = self.extra.iter().map(|(h, p)| match p {
            Some(p) => format!("{h}:{p}"),
            None => format!("{h} (any port)"),
        });
        own.chain(extra).collect::<Vec<_>>().join(", ")
    }
}

/// The middleware: a request whose Host (or HTTP/2 :authority) names another host gets 421.
/// One without either (HTTP/1.0) passes: it cannot come from a browser page of another site.
pub async fn require_own_host(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let given = match request.headers().get(header::HOST) {
        Some(v) => Some(v.to_str().unwrap_or("(not text)").to_owned()),
        None => request.uri().authority().map(|a| a.as_str().to_owned()),
    };
    match given {
        Some(host) if !state.hosts.allows(&host) => ApiError::new(
            StatusCode::MISDIRECTED_REQUEST,
            "misdirected_request",
            format!(
                "Host: {host:?} is not this gateway; allowed: {} (more with --allowed-host)",
                state.hosts.describe()
            ),
        )
        .into_response(),
        _ => next.run(request).await,
    }
}
