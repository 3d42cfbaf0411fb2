//! Service names. All live under `magtrack/`; a namespace prefix (config or the
//! `MAGTRACK_NAMESPACE` environment variable) isolates parallel instances, e.g. tests.

/// The names of every magtrack service for one namespace.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Names {
    prefix: String,
}

/// The environment variable that sets the namespace when no configuration does.
pub const NAMESPACE_ENV: &str = "MAGTRACK_NAMESPACE";

impl Names {
    /// Names under `namespace` ("" for the default `magtrack/…`).
    pub fn new(namespace: &str) -> Self {
        let ns = namespace.trim_matches('/');
        Self { prefix: if ns.is_empty() { String::new() } else { format!("{ns}/") } }
    }

    /// Names under the namespace of `MAGTRACK_NAMESPACE`, or the default.
    pub fn from_env() -> Self {
        Self::new(&std::env::var(NAMESPACE_ENV).unwrap_or_default())
    }

    fn name(&self, tail: &str) -> String {
        format!("{}magtrack/{tail}", self.prefix)
    }

    /// The names without slashes, for ids outside iceoryx2 (e.g. LSL's source ids):
    /// "magtrack", or "<namespace>-magtrack".
    pub fn id_prefix(&self) -> String {
        self.name("").trim_end_matches('/').replace('/', "-")
    }

    /// Calibrated samples, published by acquisition.
    pub fn samples(&self) -> String {
        self.name("samples")
    }
    /// Event that wakes the consumers of `samples` (publishers notify after each sample).
    pub fn samples_wake(&self) -> String {
        self.name("samples/wake")
    }
    /// Event that wakes the consumers of `poses`.
    pub fn poses_wake(&self) -> String {
        self.name("poses/wake")
    }
    /// Poses, published by the tracker.
    pub fn poses(&self) -> String {
        self.name("poses")
    }
    /// Acquisition control (request–response).
    pub fn acquisition_control(&self) -> String {
        self.name("acquisition/control")
    }
    /// Acquisition status (publish–subscribe, JSON).
    pub fn acquisition_status(&self) -> String {
        self.name("acquisition/status")
    }
    /// Tracker control (request–response).
    pub fn tracker_control(&self) -> String {
        self.name("tracker/control")
    }
    /// Tracker status (publish–subscribe, JSON).
    pub fn tracker_status(&self) -> String {
        self.name("tracker/status")
    }
    /// Outlets control (request–response).
    pub fn outlets_control(&self) -> String {
        self.name("outlets/control")
    }
    /// Outlets status (publish–subscribe, JSON).
    pub fn outlets_status(&self) -> String {
        self.name("outlets/status")
    }

    /// The Zenoh key of `tail` ("poses", "samples", "status"): `magtrack/<namespace>/<tail>`,
    /// the namespace "default" when there is none, so every system on a network has the same
    /// depth (`magtrack/*/poses` finds them all). Characters a key chunk cannot hold (/ * $ ? #)
    /// become "-".
    pub fn zenoh_key(&self, tail: &str) -> String {
        let ns = self.prefix.trim_end_matches('/');
        let ns: String = if ns.is_empty() { "default".into() } else { ns.replace(['/', '*', '$', '?', '#'], "-") };
        format!("magtrack/{ns}/{tail}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_keys_have_one_namespace_chunk() {
        assert_eq!(Names::new("").zenoh_key("poses"), "magtrack/default/poses");
        assert_eq!(Names::new("lab/a*").zenoh_key("samples"), "magtrack/lab-a-/samples");
    }

    #[test]
    fn namespaces_prefix_every_name() {
        assert_eq!(Names::new("").samples(), "magtrack/samples");
        assert_eq!(Names::new("/test-7/").tracker_control(), "test-7/magtrack/tracker/control");
        assert_eq!(Names::new("").id_prefix(), "magtrack");
        assert_eq!(Names::new("lab/a").id_prefix(), "lab-a-magtrack");
    }
}
