//! Lab Streaming Layer through liblsl's C API, loaded at run time: magtrack builds and runs on a
//! machine without liblsl, and the LSL outlet says what is missing when it is enabled there.
//! (The PyPI `pylsl` wheel ships a liblsl: point `library` or $MAGTRACK_LIBLSL at it.)
// The one FFI of the outlets: liblsl's functions, called as its header (lsl_c.h) declares them.
#![allow(unsafe_code)]

use std::ffi::{CString, c_char, c_double, c_void};
use std::sync::Arc;

use crate::Error;

/// The environment variable naming liblsl's file when the settings do not.
pub const LIBLSL_ENV: &str = "MAGTRACK_LIBLSL";
/// liblsl's channel format `cft_double64` (lsl_c.h).
const CFT_DOUBLE64: i32 = 2;
/// liblsl's outlet flag `transp_sync_blocking` (lsl_c.h, liblsl 1.18): a push writes the sample
/// to every inlet's socket itself, with no queue and no transfer threads in between.
const TRANSP_SYNC_BLOCKING: i32 = 4;
/// The first liblsl version whose outlets honour `TRANSP_SYNC_BLOCKING`.
const SYNC_OUTLETS_SINCE: i32 = 118;
/// How long one push to a synchronous outlet may block on an inlet that stopped reading before
/// liblsl disconnects that inlet, s (liblsl's `[tuning] SyncSendTimeout`, 15 s unless set): the
/// other inlets of the stream wait that long. Set unless the user's lsl_api.cfg sets it.
pub const SYNC_SEND_TIMEOUT_S: f64 = 0.5;

type Handle = *mut c_void;

/// liblsl's functions we use.
#[derive(Debug)]
struct Functions {
    create_streaminfo: unsafe extern "C" fn(*const c_char, *const c_char, i32, c_double, i32, *const c_char) -> Handle,
    destroy_streaminfo: unsafe extern "C" fn(Handle),
    get_desc: unsafe extern "C" fn(Handle) -> Handle,
    append_child: unsafe extern "C" fn(Handle, *const c_char) -> Handle,
    append_child_value: unsafe extern "C" fn(Handle, *const c_char, *const c_char) -> Handle,
    create_outlet: unsafe extern "C" fn(Handle, i32, i32) -> Handle,
    /// Absent before liblsl 1.14.
    create_outlet_ex: Option<unsafe extern "C" fn(Handle, i32, i32, i32) -> Handle>,
    destroy_outlet: unsafe extern "C" fn(Handle),
    push_sample_dtp: unsafe extern "C" fn(Handle, *const c_double, c_double, i32) -> i32,
    have_consumers: unsafe extern "C" fn(Handle) -> i32,
    /// Absent before liblsl 1.17.7.
    set_config_content: Option<unsafe extern "C" fn(*const c_char)>,
    local_clock: unsafe extern "C" fn() -> c_double,
    library_version: unsafe extern "C" fn() -> i32,
}

/// A loaded liblsl.
#[derive(Debug)]
pub struct Liblsl {
    functions: Functions,
    /// Where it was loaded from.
    pub path: String,
    // Last: the functions above point into it.
    _library: libloading::Library,
}

/// The files tried for `library` ("" = $MAGTRACK_LIBLSL, else the system's liblsl).
pub fn candidates(library: &str) -> Vec<String> {
    if !library.is_empty() {
        return vec![library.to_owned()];
    }
    match std::env::var(LIBLSL_ENV) {
        Ok(p) if !p.is_empty() => vec![p],
        _ => vec!["liblsl.so".into(), "liblsl.so.2".into(), "liblsl64.so".into()],
    }
}

impl Liblsl {
    /// Loads liblsl from the first of `candidates(library)` that loads; the error names every
    /// file tried and how to get one.
    pub fn load(library: &str) -> crate::Result<Arc<Self>> {
        let mut tried = Vec::new();
        for path in candidates(library) {
            // SAFETY: loading a library runs its initialisers; liblsl's are its own set-up.
            match unsafe { libloading::Library::new(&path) } {
                Ok(lib) => return Self::bind(lib, path).map(Arc::new),
                Err(e) => tried.push(format!("{path}: {e}")),
            }
        }
        Err(Error::Lsl(format!(
            "liblsl not found ({}); install it (pip install pylsl ships one, in site-packages/pylsl/lib/liblsl.so) \
             and name it in [outlets.lsl] library or ${LIBLSL_ENV}",
            tried.join("; ")
        )))
    }

    fn bind(library: libloading::Library, path: String) -> crate::Result<Self> {
        macro_rules! function {
            ($name:literal) => {
                // SAFETY: the symbol is liblsl's function of that name, whose C signature is the
                // field's type (lsl_c.h); the library outlives the pointer (both in `Self`).
                *unsafe { library.get($name) }.map_err(|e| Error::Lsl(format!("{path}: not a liblsl ({e})")))?
            };
        }
        let functions = Functions {
            create_streaminfo: function!(b"lsl_create_streaminfo\0"),
            destroy_streaminfo: function!(b"lsl_destroy_streaminfo\0"),
            get_desc: function!(b"lsl_get_desc\0"),
            append_child: function!(b"lsl_append_child\0"),
            append_child_value: function!(b"lsl_append_child_value\0"),
            create_outlet: function!(b"lsl_create_outlet\0"),
            // SAFETY: as above, when the symbol is there.
            create_outlet_ex: unsafe { library.get(b"lsl_create_outlet_ex\0") }.ok().map(|f| *f),
            destroy_outlet: function!(b"lsl_destroy_outlet\0"),
            push_sample_dtp: function!(b"lsl_push_sample_dtp\0"),
            have_consumers: function!(b"lsl_have_consumers\0"),
            // SAFETY: as above, when the symbol is there.
            set_config_content: unsafe { library.get(b"lsl_set_config_content\0") }.ok().map(|f| *f),
            local_clock: function!(b"lsl_local_clock\0"),
            library_version: function!(b"lsl_library_version\0"),
        };
        let lib = Self { functions, path, _library: library };
        lib.configure_once();
        Ok(lib)
    }

    /// Gives liblsl, before its first stream, the user's configuration with `SyncSendTimeout`
    /// added (liblsl reads one configuration once per process: the content set here, or else
    /// the first lsl_api.cfg found, which is what is read here).
    fn configure_once(&self) {
        static CONFIGURED: std::sync::Once = std::sync::Once::new();
        let Some(set) = self.functions.set_config_content.filter(|_| self.sync_outlets()) else { return };
        CONFIGURED.call_once(|| {
            let user = user_config();
            if let Some(content) = config_with_sync_timeout(user.as_ref().map(|(_, text)| text.as_str())) {
                let content = c(&content);
                // SAFETY: a NUL-terminated string alive for the call; liblsl copies it.
                unsafe { set(content.as_ptr()) };
                tracing::info!(
                    from = %user.map_or("no lsl_api.cfg".into(), |(p, _)| p.display().to_string()),
                    timeout_s = SYNC_SEND_TIMEOUT_S,
                    "liblsl configured with SyncSendTimeout"
                );
            }
        });
    }

    /// LSL's clock, s (CLOCK_MONOTONIC on Linux).
    pub fn local_clock(&self) -> f64 {
        // SAFETY: no arguments, no state.
        unsafe { (self.functions.local_clock)() }
    }

    /// liblsl's version, e.g. 118 for 1.18.
    pub fn version(&self) -> i32 {
        // SAFETY: no arguments, no state.
        unsafe { (self.functions.library_version)() }
    }

    /// Whether its outlets are synchronous: each push writes to the inlets' sockets and returns
    /// when written (liblsl ≥ 1.18). An asynchronous outlet hands every sample to a transfer
    /// thread per inlet, which cost more than the rest of the outlets together.
    pub fn sync_outlets(&self) -> bool {
        self.functions.create_outlet_ex.is_some() && self.version() >= SYNC_OUTLETS_SINCE
    }
}

/// The lsl_api.cfg liblsl would read (its search order: $LSLAPICFG, ./lsl_api.cfg,
/// ~/lsl_api/lsl_api.cfg, /etc/lsl_api/lsl_api.cfg) and its text.
fn user_config() -> Option<(std::path::PathBuf, String)> {
    let mut paths: Vec<std::path::PathBuf> = std::env::var_os("LSLAPICFG").map(Into::into).into_iter().collect();
    paths.push("lsl_api.cfg".into());
    if let Some(home) = std::env::var_os("HOME") {
        paths.push(std::path::Path::new(&home).join("lsl_api").join("lsl_api.cfg"));
    }
    paths.push("/etc/lsl_api/lsl_api.cfg".into());
    paths.into_iter().find_map(|p| std::fs::read_to_string(&p).ok().map(|text| (p, text)))
}

/// The configuration to give liblsl: the user's `text` with `[tuning] SyncSendTimeout` added;
/// `None` (liblsl reads the user's file itself) when it sets SyncSendTimeout already.
pub fn config_with_sync_timeout(text: Option<&str>) -> Option<String> {
    let text = text.unwrap_or_default();
    if text.lines().any(|l| l.trim_start().to_ascii_lowercase().starts_with("syncsendtimeout")) {
        return None;
    }
    // A section may appear again: liblsl's INI reader keys each value by the last header.
    Some(format!("{text}\n[tuning]\nSyncSendTimeout = {SYNC_SEND_TIMEOUT_S}\n"))
}

/// One channel: its label, unit and type as the XDF meta-data conventions name them.
#[derive(Debug, Clone)]
pub struct Channel {
    /// e.g. "r_x".
    pub label: std::borrow::Cow<'static, str>,
    /// e.g. "millimeters".
    pub unit: &'static str,
    /// e.g. "PositionX".
    pub kind: &'static str,
}

/// A stream to open.
#[derive(Debug, Clone)]
pub struct StreamSpec {
    /// The stream's name.
    pub name: String,
    /// Its content type ("MoCap", "Gaze").
    pub kind: &'static str,
    /// The stable id a recorder reconnects by.
    pub source_id: String,
    /// The nominal rate, Hz.
    pub rate_hz: f64,
    /// Its channels.
    pub channels: Vec<Channel>,
}

/// An open LSL outlet of f64 samples.
#[derive(Debug)]
pub struct LslOutlet {
    lib: Arc<Liblsl>,
    outlet: Handle,
    channels: usize,
}

fn c(text: &str) -> CString {
    CString::new(text.replace('\0', "")).unwrap_or_default()
}

impl LslOutlet {
    /// Opens the stream `spec` (channel labels, units and types in its description).
    pub fn open(lib: &Arc<Liblsl>, spec: &StreamSpec) -> crate::Result<Self> {
        let f = &lib.functions;
        let (name, kind, source_id) = (c(&spec.name), c(spec.kind), c(&spec.source_id));
        let count = i32::try_from(spec.channels.len()).map_err(|_| Error::Lsl("too many channels".to_owned()))?;
        // SAFETY: every pointer is a NUL-terminated string alive for the call; liblsl copies
        // what it keeps. The info is destroyed once the outlet (which copies it) exists.
        unsafe {
            let info = (f.create_streaminfo)(
                name.as_ptr(),
                kind.as_ptr(),
                count,
                spec.rate_hz,
                CFT_DOUBLE64,
                source_id.as_ptr(),
            );
            if info.is_null() {
                return Err(Error::Lsl(format!("liblsl refused the stream {:?}", spec.name)));
            }
            let desc = (f.get_desc)(info);
            let channels = (f.append_child)(desc, c("channels").as_ptr());
            for ch in &spec.channels {
                let e = (f.append_child)(channels, c("channel").as_ptr());
                (f.append_child_value)(e, c("label").as_ptr(), c(&ch.label).as_ptr());
                (f.append_child_value)(e, c("unit").as_ptr(), c(ch.unit).as_ptr());
                (f.append_child_value)(e, c("type").as_ptr(), c(ch.kind).as_ptr());
            }
            let acquisition = (f.append_child)(desc, c("acquisition").as_ptr());
            (f.append_child_value)(acquisition, c("manufacturer").as_ptr(), c("magtrack").as_ptr());
            (f.append_child_value)(acquisition, c("model").as_ptr(), c("two-magnet assembly tracker").as_ptr());
            (f.append_child_value)(acquisition, c("version").as_ptr(), c(env!("CARGO_PKG_VERSION")).as_ptr());
            // Chunk size 0 (the sender's), buffer 10 s (an asynchronous outlet's: a consumer that
            // stalls that long loses the oldest).
            let outlet = match f.create_outlet_ex {
                Some(create) if lib.sync_outlets() => create(info, 0, 10, TRANSP_SYNC_BLOCKING),
                _ => (f.create_outlet)(info, 0, 10),
            };
            (f.destroy_streaminfo)(info);
            if outlet.is_null() {
                return Err(Error::Lsl(format!("liblsl could not open the stream {:?}", spec.name)));
            }
            Ok(Self { lib: lib.clone(), outlet, channels: spec.channels.len() })
        }
    }

    /// Pushes one sample stamped `timestamp_s` (LSL's clock).
    pub fn push(&self, values: &[f64], timestamp_s: f64) -> crate::Result<()> {
        if values.len() != self.channels {
            return Err(Error::Lsl(format!("{} values for {} channels", values.len(), self.channels)));
        }
        // SAFETY: `values` holds the outlet's channel count of f64; liblsl copies them.
        let code = unsafe { (self.lib.functions.push_sample_dtp)(self.outlet, values.as_ptr(), timestamp_s, 1) };
        if code == 0 { Ok(()) } else { Err(Error::Lsl(format!("liblsl push failed (error {code})"))) }
    }

    /// Someone is connected.
    pub fn has_consumers(&self) -> bool {
        // SAFETY: a live outlet.
        unsafe { (self.lib.functions.have_consumers)(self.outlet) != 0 }
    }
}

// SAFETY: liblsl's outlets may be used and destroyed from any thread (its C API is thread-safe);
// the outlets service moves them to the pusher's thread, the one thread that then calls them (a
// synchronous outlet's pushes must come from one thread at a time), and that destroys them.
unsafe impl Send for LslOutlet {}

impl Drop for LslOutlet {
    fn drop(&mut self) {
        // SAFETY: the outlet is ours and used no more.
        unsafe { (self.lib.functions.destroy_outlet)(self.outlet) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_users_configuration_is_kept_and_the_sync_timeout_added_unless_it_sets_one() {
        let user = "[multicast]\nResolveScope = machine\n[tuning]\nWatchdogTimeThreshold = 10\n";
        let given = config_with_sync_timeout(Some(user)).unwrap();
        assert!(given.starts_with(user), "{given}");
        assert!(given.ends_with("[tuning]\nSyncSendTimeout = 0.5\n"), "{given}");
        assert!(config_with_sync_timeout(None).unwrap().contains("SyncSendTimeout = 0.5"));
        assert_eq!(config_with_sync_timeout(Some("[tuning]\n  SyncSendTimeout=3\n")), None);
    }

    #[test]
    fn a_missing_library_is_named_with_how_to_get_one() {
        let e = Liblsl::load("/nonexistent/liblsl.so").unwrap_err().to_string();
        assert!(e.contains("/nonexistent/liblsl.so") && e.contains("pip install pylsl"), "{e}");
    }
}
