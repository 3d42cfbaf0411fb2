//! A Zenoh session that publishes the poses and samples (JSON, as on the WebSocket) and answers
//! the status queryable with the last system status it was given.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use magtrack_wire::outlets::{ZenohMode, ZenohSettings};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::query::Queryable;

use crate::Error;

/// The last status document, shared with the queryable's callback (a Zenoh thread).
pub type StatusCell = Arc<Mutex<String>>;

/// The keys of one system: `Names::zenoh_key` of "poses", "samples", "status".
#[derive(Debug, Clone)]
pub struct ZenohKeys {
    /// The poses' key.
    pub poses: String,
    /// The samples' key.
    pub samples: String,
    /// The status queryable's key.
    pub status: String,
}

impl ZenohKeys {
    /// The keys of the system of `names`.
    pub fn of(names: &magtrack_wire::Names) -> Self {
        Self { poses: names.zenoh_key("poses"), samples: names.zenoh_key("samples"), status: names.zenoh_key("status") }
    }
}

/// What a publication carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZenohStream {
    /// `magtrack/poses`.
    Poses,
    /// `magtrack/samples`.
    Samples,
}

/// A publisher and whether a subscriber matches its key (kept by a matching listener).
struct Outlet {
    publisher: Publisher<'static>,
    matched: Arc<AtomicBool>,
}

impl Outlet {
    fn declare(session: &zenoh::Session, key: &str) -> crate::Result<Self> {
        let publisher = session
            .declare_publisher(key.to_owned())
            .encoding(Encoding::APPLICATION_JSON)
            // A slow network drops poses (counted by their subscribers' gaps) rather than
            // hold up the others.
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| Error::Zenoh(format!("zenoh: cannot declare {key}: {}", reason(e))))?;
        let matched = Arc::new(AtomicBool::new(false));
        let flag = matched.clone();
        publisher
            .matching_listener()
            .callback(move |status| flag.store(status.matching(), Ordering::Relaxed))
            .background()
            .wait()
            .map_err(|e| Error::Zenoh(format!("zenoh: cannot watch the subscribers of {key}: {}", reason(e))))?;
        let outlet = Self { publisher, matched };
        outlet.refresh();
        Ok(outlet)
    }

    /// Reads the matching status afresh (the listener only tells changes); whether it matches.
    fn refresh(&self) -> bool {
        let matching = self.publisher.matching_status().wait().map(|m| m.matching()).unwrap_or(true);
        self.matched.store(matching, Ordering::Relaxed);
        matching
    }

    /// Whether a subscriber matches: with none, Zenoh would drop a put anyway, so the JSON (most
    /// of an unwatched outlet's cost) is not made.
    fn wanted(&self) -> bool {
        self.matched.load(Ordering::Relaxed)
    }

    fn put(&self, payload: String) -> crate::Result<()> {
        self.publisher.put(payload).wait().map_err(|e| Error::Zenoh(format!("zenoh put: {}", reason(e))))
    }
}

/// An open session and its declarations; dropping it closes the session (which can take a
/// while: drop it off the poses' thread).
pub struct ZenohLink {
    poses: Outlet,
    samples: Option<Outlet>,
    _status: Queryable<()>,
    session: zenoh::Session,
}

impl std::fmt::Debug for ZenohLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohLink").field("zid", &self.session.zid().to_string()).finish_non_exhaustive()
    }
}

/// A Zenoh error's text without the source location it ends with (" at /…/file.rs:447.").
fn reason(e: impl std::fmt::Display) -> String {
    let text = e.to_string();
    let cut = text.find(" at /").unwrap_or(text.len());
    text[..cut].trim_end_matches(['!', ' ', '.']).to_owned()
}

/// Zenoh's configuration for `settings`.
fn config(settings: &ZenohSettings) -> crate::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let json = |v: &Vec<String>| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let mode = match settings.mode {
        ZenohMode::Peer => "\"peer\"",
        ZenohMode::Client => "\"client\"",
    };
    let mut set = |key: &str, value: String| {
        c.insert_json5(key, &value).map_err(|e| Error::Zenoh(format!("zenoh {key}: {}", reason(e))))
    };
    set("mode", mode.into())?;
    if !settings.connect.is_empty() {
        set("connect/endpoints", json(&settings.connect))?;
    }
    if !settings.listen.is_empty() {
        set("listen/endpoints", json(&settings.listen))?;
    }
    set("scouting/multicast/enabled", settings.multicast_scouting.to_string())?;
    Ok(c)
}

impl ZenohLink {
    /// Opens a session as `settings` say and declares the publishers and the queryable, whose
    /// replies are `status`'s text at the time of the query. Blocks until the session is open
    /// (a client: until a router answers, or fails).
    pub fn open(settings: &ZenohSettings, keys: &ZenohKeys, status: StatusCell) -> crate::Result<Self> {
        let session = zenoh::open(config(settings)?)
            .wait()
            .map_err(|e| Error::Zenoh(format!("zenoh: cannot open a session: {}", reason(e))))?;
        let poses = Outlet::declare(&session, &keys.poses)?;
        let samples = if settings.samples { Some(Outlet::declare(&session, &keys.samples)?) } else { None };
        let status_key = keys.status.clone();
        let queryable = session
            .declare_queryable(keys.status.clone())
            .callback(move |query| {
                let text = status.lock().map(|s| s.clone()).unwrap_or_default();
                if let Err(e) = query.reply(status_key.clone(), text).encoding(Encoding::APPLICATION_JSON).wait() {
                    tracing::warn!("zenoh status reply: {e}");
                }
            })
            .wait()
            .map_err(|e| Error::Zenoh(format!("zenoh: cannot declare the queryable {}: {}", keys.status, reason(e))))?;
        Ok(Self { poses, samples, _status: queryable, session })
    }

    /// Whether `stream` is published and a subscriber matches its key (so its JSON is worth
    /// making).
    pub fn wants(&self, stream: ZenohStream) -> bool {
        self.outlet(stream).is_some_and(Outlet::wanted)
    }

    /// Publishes a JSON document on `stream` (dropped if the stream is not published).
    pub fn put(&self, stream: ZenohStream, json: String) -> crate::Result<()> {
        self.outlet(stream).map_or(Ok(()), |o| o.put(json))
    }

    fn outlet(&self, stream: ZenohStream) -> Option<&Outlet> {
        match stream {
            ZenohStream::Poses => Some(&self.poses),
            ZenohStream::Samples => self.samples.as_ref(),
        }
    }

    /// Whether a subscriber matches the poses' key, and the peers and routers connected.
    pub fn reach(&self) -> (bool, usize, usize) {
        let matching = self.poses.refresh();
        if let Some(samples) = &self.samples {
            samples.refresh();
        }
        let info = self.session.info();
        (matching, info.peers_zid().wait().count(), info.routers_zid().wait().count())
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn an_error_reads_without_its_source_location() {
        let e = "Unable to connect to any of [Single(tcp/127.0.0.1:1)]!  at /root/.cargo/registry/src/x/zenoh-1.10.2/src/net/runtime/orchestrator.rs:447.";
        assert_eq!(super::reason(e), "Unable to connect to any of [Single(tcp/127.0.0.1:1)]");
    }
}
