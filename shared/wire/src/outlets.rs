//! The outlets' contract: their settings (the `[outlets]` section of `magtrack up`'s file and
//! the bodies of `PUT /api/v1/outlets/…`) with the limits of their values, the control requests
//! of `magtrack/outlets/control`, and the status on `magtrack/outlets/status`.

use serde::{Deserialize, Serialize};

use crate::control::{ControlError, check_new_recording_name};

/// The outlets, by the names the API and the status use.
pub const OUTLET_NAMES: [&str; 5] = ["lsl", "opentrack", "osc", "zenoh", "file"];

/// The Lab Streaming Layer outlet: a pose stream (type MoCap) and a gaze stream (type Gaze),
/// one sample per pose (NaN without a lock), stamped with the sample's acquisition time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct LslSettings {
    /// Streaming.
    pub enabled: bool,
    /// liblsl's file ("" = $MAGTRACK_LIBLSL, else the system's liblsl.so). Only the
    /// configuration file sets it: a remote client cannot make the service load a library.
    pub library: String,
    /// Stream the pose filter's values where the pose has them (else the raw fit's).
    pub filtered: bool,
    /// A third stream, `magtrack field` (type MagneticField): every sample's calibrated field,
    /// 3 channels a sensor (µT), at the sample rate.
    pub field: bool,
}

impl Default for LslSettings {
    fn default() -> Self {
        Self { enabled: false, library: String::new(), filtered: true, field: false }
    }
}

/// What a client may set of the LSL outlet (the body of `PUT /api/v1/outlets/lsl`): liblsl's
/// file is the configuration file's alone (`LslSettings::library`), since a client choosing a
/// library to load would run code. A missing key keeps its current value (the gateway's rule
/// for every PUT of settings).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct LslBody {
    /// Streaming.
    pub enabled: bool,
    /// Stream the pose filter's values where the pose has them (else the raw fit's).
    pub filtered: bool,
    /// A third stream of every sample's calibrated field (type MagneticField, µT).
    pub field: bool,
}

impl Default for LslBody {
    fn default() -> Self {
        Self::of(&LslSettings::default())
    }
}

impl LslBody {
    /// What a client may set of `settings`.
    pub fn of(settings: &LslSettings) -> Self {
        let LslSettings { enabled, filtered, field, .. } = settings.clone();
        Self { enabled, filtered, field }
    }

    /// The settings relayed to the outlets service: an empty library keeps the configured one.
    pub fn settings(&self) -> LslSettings {
        LslSettings { enabled: self.enabled, filtered: self.filtered, field: self.field, library: String::new() }
    }
}

/// What OpenTrack's six values describe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum OpenTrackSource {
    /// The eye: x, y, z of m1; yaw and pitch of the gaze; roll = torsion (needs a gaze reference).
    #[default]
    Gaze,
    /// The assembly: x, y, z of m1; yaw, pitch, roll of its orientation.
    Assembly,
}

/// The OpenTrack UDP outlet: one datagram per locked pose, six little-endian f64.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct OpenTrackSettings {
    /// Sending.
    pub enabled: bool,
    /// Where OpenTrack's "UDP over network" input listens: HOST:PORT.
    #[cfg_attr(
        feature = "openapi",
        schema(
            pattern = r"^(\[[0-9A-Fa-f:.]{2,251}\]|[A-Za-z0-9._-]{1,253}):([1-9][0-9]{0,3}|[1-5][0-9]{4}|6[0-4][0-9]{3}|65[0-4][0-9]{2}|655[0-2][0-9]|6553[0-5])$"
        )
    )]
    pub address: String,
    /// What the six values describe.
    pub source: OpenTrackSource,
    /// Send the pose filter's values where the pose has them (else the raw fit's).
    pub filtered: bool,
}

impl Default for OpenTrackSettings {
    fn default() -> Self {
        Self { enabled: false, address: "127.0.0.1:4242".into(), source: OpenTrackSource::Gaze, filtered: true }
    }
}

/// The OSC outlet: the gaze as VRChat's eye-tracking parameters, one message per address.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct OscSettings {
    /// Sending.
    pub enabled: bool,
    /// Where the OSC receiver listens: HOST:PORT (VRChat: 127.0.0.1:9000).
    #[cfg_attr(
        feature = "openapi",
        schema(
            pattern = r"^(\[[0-9A-Fa-f:.]{2,251}\]|[A-Za-z0-9._-]{1,253}):([1-9][0-9]{0,3}|[1-5][0-9]{4}|6[0-4][0-9]{3}|65[0-4][0-9]{2}|655[0-2][0-9]|6553[0-5])$"
        )
    )]
    pub address: String,
    /// The address of the gaze's pitch and yaw (two floats, degrees, positive down and right).
    #[cfg_attr(feature = "openapi", schema(pattern = r"^/[A-Za-z0-9/_.-]{1,255}$"))]
    pub pitch_yaw_address: String,
    /// The address of the eyes' closedness (one float, 0 = open); "" = not sent. magtrack sees
    /// no eyelid: it sends 0 with the first pose with a gaze and then once a second (VRChat
    /// keeps the last value).
    #[cfg_attr(feature = "openapi", schema(pattern = r"^(/[A-Za-z0-9/_.-]{1,255})?$"))]
    pub eyes_closed_address: String,
    /// Send the pose filter's gaze where the pose has it (else the raw fit's).
    pub filtered: bool,
}

impl Default for OscSettings {
    fn default() -> Self {
        Self {
            enabled: false,
            address: "127.0.0.1:9000".into(),
            pitch_yaw_address: "/tracking/eye/CenterPitchYaw".into(),
            eyes_closed_address: "/tracking/eye/EyesClosedAmount".into(),
            filtered: true,
        }
    }
}

/// How the Zenoh outlet's session joins the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum ZenohMode {
    /// A peer: subscribers connect to it directly (found by multicast scouting, or by `listen`).
    #[default]
    Peer,
    /// A client of the routers in `connect`: every consumer reaches it through them.
    Client,
}

/// The Zenoh outlet: every pose (and sample) as the WebSocket's JSON under
/// `magtrack/<namespace>/poses` (`…/samples`), and a `…/status` queryable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct ZenohSettings {
    /// Publishing.
    pub enabled: bool,
    /// Peer (the default) or client of a router.
    pub mode: ZenohMode,
    /// Endpoints to connect to, e.g. a router's "tcp/192.168.1.10:7447" (a client with none
    /// looks for a router by multicast scouting).
    #[cfg_attr(
        feature = "openapi",
        schema(
            max_items = 8,
            pattern = r"^(tcp|udp)/(\[[0-9A-Fa-f:.]{2,251}\]|[A-Za-z0-9._-]{1,253}):(0|[1-9][0-9]{0,3}|[1-5][0-9]{4}|6[0-4][0-9]{3}|65[0-4][0-9]{2}|655[0-2][0-9]|6553[0-5])$"
        )
    )]
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. "tcp/0.0.0.0:7447"; none = Zenoh's default (a peer: every
    /// interface, a port of the system's choosing).
    #[cfg_attr(
        feature = "openapi",
        schema(
            max_items = 8,
            pattern = r"^(tcp|udp)/(\[[0-9A-Fa-f:.]{2,251}\]|[A-Za-z0-9._-]{1,253}):(0|[1-9][0-9]{0,3}|[1-5][0-9]{4}|6[0-4][0-9]{3}|65[0-4][0-9]{2}|655[0-2][0-9]|6553[0-5])$"
        )
    )]
    pub listen: Vec<String>,
    /// Announce and find peers by UDP multicast (Zenoh's scouting) on the local network.
    pub multicast_scouting: bool,
    /// Publish the samples too (`…/samples`, 24 fields each, at the sample rate).
    pub samples: bool,
}

impl Default for ZenohSettings {
    fn default() -> Self {
        Self {
            enabled: false,
            mode: ZenohMode::Peer,
            connect: Vec::new(),
            listen: Vec::new(),
            multicast_scouting: true,
            samples: true,
        }
    }
}

/// The file outlet: poses CSV files written as the poses come (`POST /api/v1/outlets/file/start`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct FileSettings {
    /// The folder of the poses files (created if missing). Only the configuration file sets it:
    /// a remote client cannot choose where the machine writes.
    pub folder: String,
}

impl Default for FileSettings {
    fn default() -> Self {
        Self { folder: "poses".into() }
    }
}

/// Every outlet's settings: the `[outlets]` section of `magtrack up`'s file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(default, deny_unknown_fields)]
pub struct OutletsSettings {
    /// Lab Streaming Layer.
    pub lsl: LslSettings,
    /// OpenTrack UDP.
    pub opentrack: OpenTrackSettings,
    /// OSC.
    pub osc: OscSettings,
    /// Zenoh.
    pub zenoh: ZenohSettings,
    /// Poses files.
    pub file: FileSettings,
}

/// `check_address`'s rule as a regular expression: the OpenAPI document's pattern (written out
/// in the schema attributes below, which take only literals; a gateway test compares them).
pub const ADDRESS_PATTERN: &str = r"^(\[[0-9A-Fa-f:.]{2,251}\]|[A-Za-z0-9._-]{1,253}):([1-9][0-9]{0,3}|[1-5][0-9]{4}|6[0-4][0-9]{3}|65[0-4][0-9]{2}|655[0-2][0-9]|6553[0-5])$";

/// HOST:PORT: a port 1–65535 and a host that is a name or an IPv4 address (1–253 of A–Z a–z
/// 0–9 . _ -) or a bracketed IPv6 address ([::1]). A name is resolved when the outlet sends: one
/// that does not resolve is shown in the outlet's status and retried.
pub fn check_address(field: &str, address: &str) -> Result<(), ControlError> {
    host_port_problem(address, false).map_or(Ok(()), |why| {
        Err(ControlError::invalid(
            field,
            format!("{address:?}: {why}; allowed HOST:PORT, e.g. 127.0.0.1:4242, vr-pc.lab:9000 or [::1]:4242"),
        ))
    })
}

/// What is wrong with HOST:PORT (`check_address`'s rule; port 0 too if `port_0`), if anything.
fn host_port_problem(address: &str, port_0: bool) -> Option<&'static str> {
    let Some((host, port)) = address.rsplit_once(':') else { return Some("no port") };
    let digits = !port.is_empty() && port.len() <= 5 && port.bytes().all(|b| b.is_ascii_digit());
    match port.parse::<u16>() {
        Ok(0) if port_0 && port == "0" => {}
        Ok(p) if p > 0 && digits && !port.starts_with('0') => {}
        _ if port_0 => return Some("the port is not 0–65535"),
        _ => return Some("the port is not 1–65535"),
    }
    let ok = match host.strip_prefix('[').and_then(|h| h.strip_suffix(']')) {
        Some(v6) => (2..=251).contains(&v6.len()) && v6.chars().all(|c| c.is_ascii_hexdigit() || c == ':' || c == '.'),
        None => {
            (1..=253).contains(&host.len())
                && host.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_'))
        }
    };
    (!ok).then_some("the host is no name, IPv4 address or bracketed IPv6 address")
}

/// `check_osc_address`'s rule as a regular expression: the OpenAPI document's pattern.
pub const OSC_ADDRESS_PATTERN: &str = r"^/[A-Za-z0-9/_.-]{1,255}$";

/// An OSC address: "/" then 1–255 of A–Z a–z 0–9 / _ . - (VRChat's addresses and any plain
/// one; OSC's pattern characters are not addresses).
pub fn check_osc_address(field: &str, address: &str) -> Result<(), ControlError> {
    let tail = address.strip_prefix('/').unwrap_or("");
    let ok = (1..=255).contains(&tail.len())
        && tail.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '/' | '_' | '.' | '-'));
    if ok {
        Ok(())
    } else {
        Err(ControlError::invalid(field, format!("{address:?}: allowed \"/\" then 1–255 of A–Z a–z 0–9 / _ . -")))
    }
}

/// `check_endpoint`'s rule as a regular expression: the OpenAPI document's pattern.
pub const ENDPOINT_PATTERN: &str = r"^(tcp|udp)/(\[[0-9A-Fa-f:.]{2,251}\]|[A-Za-z0-9._-]{1,253}):(0|[1-9][0-9]{0,3}|[1-5][0-9]{4}|6[0-4][0-9]{3}|65[0-4][0-9]{2}|655[0-2][0-9]|6553[0-5])$";

/// The most endpoints a Zenoh outlet's `connect` or `listen` holds.
pub const MAX_ENDPOINTS: usize = 8;

/// A Zenoh endpoint of the transports magtrack is built with: "tcp/HOST:PORT" or
/// "udp/HOST:PORT", the host as `check_address`'s, the port 0–65535 (0: the system's choice,
/// for `listen`).
pub fn check_endpoint(field: &str, endpoint: &str) -> Result<(), ControlError> {
    let why = match endpoint.strip_prefix("tcp/").or_else(|| endpoint.strip_prefix("udp/")) {
        None => Some("not a tcp or udp endpoint"),
        Some(address) => host_port_problem(address, true),
    };
    why.map_or(Ok(()), |why| {
        Err(ControlError::invalid(
            field,
            format!(
                "{endpoint:?}: {why}; allowed tcp/HOST:PORT or udp/HOST:PORT, e.g. tcp/192.168.1.10:7447 or tcp/[::]:0"
            ),
        ))
    })
}

impl ZenohSettings {
    /// Checks every value.
    pub fn validate(&self) -> Result<(), ControlError> {
        for (field, list) in [("connect", &self.connect), ("listen", &self.listen)] {
            if list.len() > MAX_ENDPOINTS {
                return Err(ControlError::invalid(
                    field,
                    format!("{} endpoints; allowed at most {MAX_ENDPOINTS}", list.len()),
                ));
            }
            for (i, e) in list.iter().enumerate() {
                check_endpoint(&format!("{field}[{i}]"), e)?;
            }
        }
        Ok(())
    }
}

impl OpenTrackSettings {
    /// Checks every value.
    pub fn validate(&self) -> Result<(), ControlError> {
        check_address("address", &self.address)
    }
}

impl OscSettings {
    /// Checks every value.
    pub fn validate(&self) -> Result<(), ControlError> {
        check_address("address", &self.address)?;
        check_osc_address("pitch_yaw_address", &self.pitch_yaw_address)?;
        if !self.eyes_closed_address.is_empty() {
            check_osc_address("eyes_closed_address", &self.eyes_closed_address)?;
        }
        Ok(())
    }
}

impl OutletsSettings {
    /// Checks every value; the error's field names the outlet (`osc.address`).
    pub fn validate(&self) -> Result<(), ControlError> {
        let within = |outlet: &str, r: Result<(), ControlError>| {
            r.map_err(|mut e| {
                e.field = e.field.map(|f| format!("{outlet}.{f}"));
                e
            })
        };
        within("opentrack", self.opentrack.validate())?;
        within("osc", self.osc.validate())?;
        within("zenoh", self.zenoh.validate())?;
        if self.file.folder.is_empty() {
            return Err(ControlError::invalid("file.folder", "empty; allowed a folder path"));
        }
        Ok(())
    }
}

/// A request to `magtrack/outlets/control`; the reply's value is the `OutletsStatus` after it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum OutletsRequest {
    /// The status.
    Get,
    /// New LSL settings (enable, disable, filtered); `library` must be the configured one.
    PutLsl {
        /// The settings.
        settings: LslSettings,
    },
    /// New OpenTrack settings (enable, disable, re-address).
    PutOpentrack {
        /// The settings.
        settings: OpenTrackSettings,
    },
    /// New OSC settings.
    PutOsc {
        /// The settings.
        settings: OscSettings,
    },
    /// New Zenoh settings (the session is opened afresh).
    PutZenoh {
        /// The settings.
        settings: ZenohSettings,
    },
    /// Start a poses file in the file outlet's folder.
    FileStart {
        /// Its name (a recording name: 1–128 of A–Z a–z 0–9 . _ -, not starting with a dot);
        /// default poses-<UTC time>.csv.
        #[serde(default)]
        name: Option<String>,
    },
    /// Stop the poses file.
    FileStop,
}

impl OutletsRequest {
    /// Checks the values a client may have written wrong.
    pub fn validate(&self) -> Result<(), ControlError> {
        match self {
            OutletsRequest::PutOpentrack { settings } => settings.validate(),
            OutletsRequest::PutOsc { settings } => settings.validate(),
            OutletsRequest::PutZenoh { settings } => settings.validate(),
            OutletsRequest::FileStart { name: Some(name) } => check_new_recording_name(name),
            _ => Ok(()),
        }
    }
}

/// One outlet's state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct OutletState {
    /// One of `OUTLET_NAMES`.
    pub name: String,
    /// Sending (the file outlet: a file is open).
    pub enabled: bool,
    /// Where it sends: HOST:PORT, or the open file's path.
    pub target: String,
    /// Poses sent (the file outlet: rows written).
    pub sent: u64,
    /// Poses it had to send and could not (no receiver, an address that does not resolve, a
    /// write error), since it was enabled.
    pub dropped: u64,
    /// Poses it had nothing to send for (no lock; no gaze reference for a gaze outlet).
    pub not_applicable: u64,
    /// Samples sent (the Zenoh outlet's `…/samples`; 0 for the others).
    pub samples_sent: u64,
    /// Samples it had to send and could not.
    pub samples_dropped: u64,
    /// The last failure since the outlet was (re)configured, if any.
    pub last_error: Option<String>,
    /// How long ago it was, s: an outlet failing now has a young one.
    pub last_error_age_s: Option<f64>,
}

/// The status of the outlets service.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct OutletsStatus {
    /// When this was made, CLOCK_MONOTONIC ns.
    pub time_monotonic_ns: u64,
    /// The service's pid.
    pub pid: u32,
    /// Poses received from `magtrack/poses`.
    pub poses_received: u64,
    /// Poses published that the service did not receive (gaps of `sample_stream_index`, less
    /// the tracker's own `skipped`).
    pub poses_missed: u64,
    /// Samples received from `magtrack/samples` (drained always, published only by Zenoh).
    pub samples_received: u64,
    /// Samples published that the service did not receive (gaps of `stream_index`).
    pub samples_missed: u64,
    /// Every outlet, in `OUTLET_NAMES` order.
    pub outlets: Vec<OutletState>,
    /// The settings in effect.
    pub settings: OutletsSettings,
    /// The saved state: its document, and where each setting came from.
    #[serde(default)]
    pub saved_state: crate::saved::SavedStateStatus,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_are_checked_with_a_reason() {
        assert!(check_address("address", "127.0.0.1:4242").is_ok());
        assert!(check_address("address", "[::1]:9000").is_ok());
        assert!(check_address("address", "vr-pc.lab:9000").is_ok());
        for bad in [
            "127.0.0.1",
            "127.0.0.1:0",
            "127.0.0.1:70000",
            "127.0.0.1:+80",
            "127.0.0.1:080",
            ":9000",
            "a b:9000",
            "::1:9000",
        ] {
            let e = check_address("address", bad).unwrap_err();
            assert!(e.detail.contains("HOST:PORT"), "{bad}: {}", e.detail);
        }
        assert!(check_osc_address("a", "/tracking/eye/CenterPitchYaw").is_ok());
        for bad in ["", "/", "tracking", "/a b", "/a*", "/a#"] {
            assert!(check_osc_address("a", bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn settings_read_with_defaults_and_refuse_unknown_keys() {
        let s: OutletsSettings = toml::from_str("[osc]\nenabled = true\n").unwrap();
        assert!(s.osc.enabled && !s.opentrack.enabled);
        assert_eq!(s.osc.address, "127.0.0.1:9000");
        assert!(toml::from_str::<OutletsSettings>("[osc]\nport = 9000\n").is_err());
        let mut bad = OutletsSettings::default();
        bad.osc.address = "nowhere".into();
        assert_eq!(bad.validate().unwrap_err().field.as_deref(), Some("osc.address"));
        for good in ["tcp/192.168.1.10:7447", "udp/[::1]:7447", "tcp/[::]:0", "tcp/router.lab:7447"] {
            assert!(check_endpoint("listen[0]", good).is_ok(), "{good}");
        }
        for bad in ["192.168.1.10:7447", "quic/a:7447", "tcp/a", "tcp/a:70000", "tcp/a b:1", "tcp/:7447"] {
            let e = check_endpoint("listen[0]", bad).unwrap_err();
            assert!(e.detail.contains("tcp/HOST:PORT"), "{bad}: {}", e.detail);
        }
        let many = ZenohSettings { connect: vec!["tcp/a:1".into(); 9], ..ZenohSettings::default() };
        assert_eq!(many.validate().unwrap_err().field.as_deref(), Some("connect"));
        let r: OutletsRequest = serde_json::from_str(r#"{"op":"file_start","name":"../x"}"#).unwrap();
        assert!(r.validate().is_err());
    }
}
