//! The shutdown handle every service's `run` takes: a shared flag set by SIGINT/SIGTERM, by the
//! process that embeds the service (tests, `magtrack up`) or by the service itself.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A cloneable request to stop; every clone sees the same request.
#[derive(Debug, Clone, Default)]
pub struct Shutdown {
    flag: Arc<AtomicBool>,
}

impl Shutdown {
    /// A handle nobody has requested yet.
    pub fn new() -> Shutdown {
        Shutdown::default()
    }

    /// A handle that SIGINT and SIGTERM request.
    pub fn on_signals() -> std::io::Result<Shutdown> {
        let shutdown = Shutdown::new();
        for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(signal, Arc::clone(&shutdown.flag))?;
        }
        Ok(shutdown)
    }

    /// Asks every holder to stop.
    pub fn request(&self) {
        self.flag.store(true, Ordering::Relaxed);
    }

    /// Whether a stop was asked for.
    pub fn is_requested(&self) -> bool {
        self.flag.load(Ordering::Relaxed)
    }

    /// The flag itself, for code that takes an `AtomicBool` (a thread's stop flag).
    pub fn flag(&self) -> &AtomicBool {
        &self.flag
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_clone_sees_the_request() {
        let a = Shutdown::new();
        let b = a.clone();
        assert!(!b.is_requested());
        a.request();
        assert!(b.is_requested());
    }

    #[test]
    fn a_signal_requests_it() {
        let s = Shutdown::on_signals().unwrap();
        assert!(!s.is_requested());
        signal_hook::low_level::raise(signal_hook::consts::SIGTERM).unwrap();
        assert!(s.is_requested());
    }
}
