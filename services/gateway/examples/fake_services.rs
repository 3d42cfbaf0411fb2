//! Fakes of magtrack-acquisition and magtrack-tracker for the external-client tests
//! (`tests/external/run.sh`): `fake_services NAMESPACE RECORDINGS_DIR [POSE_HZ]`.
//! Prints `fakes ready`, then every control request it receives, until SIGTERM/SIGINT.

#[path = "../tests/gateway/common/fakes.rs"]
mod fakes;

#[tokio::main(flavor = "current_thread")]
async fn main() {
    let args: Vec<String> = std::env::args().collect();
    let namespace = args.get(1).cloned().unwrap_or_else(|| "gateway-external".into());
    let recordings = args.get(2).cloned().unwrap_or_else(|| "recordings".into());
    let pose_hz = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(100.0);
    let fakes = fakes::start(
        &namespace,
        fakes::Options { pose_hz, sample_hz: 50.0, recordings: recordings.into(), verbose: true, ..Default::default() },
    );
    println!("fakes ready");
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).expect("SIGTERM");
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
    drop(fakes);
}
