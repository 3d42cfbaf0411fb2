//! The gateway binary stopped and continued while it streams (SIGSTOP then SIGCONT, as Ctrl-Z and
//! `fg` do): its streams carry on, and a stop shorter than its iceoryx2 buffer loses no pose; a
//! client that stops reading is closed with the configured stall limit in the reason.

use crate::common;

use std::time::Duration;

use common::fakes;
use common::streams::start_gateway;
use futures_util::StreamExt;
use tokio_tungstenite::tungstenite::Message;

/// The next pose message's (seq, missed), or why there is none within 3 s.
async fn next_pose<S>(ws: &mut S) -> Result<(u64, u64), String>
where
    S: futures_util::Stream<Item = Result<Message, tokio_tungstenite::tungstenite::Error>> + Unpin,
{
    // One deadline for the call: the gateway's pings keep arriving while poses do not.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    loop {
        match tokio::time::timeout_at(deadline, ws.next()).await {
            Ok(Some(Ok(Message::Text(text)))) => {
                let v: serde_json::Value = serde_json::from_str(&text).unwrap();
                return Ok((v["seq"].as_u64().unwrap(), v["missed"].as_u64().unwrap()));
            }
            Ok(Some(Ok(_))) => {}
            Ok(other) => return Err(format!("the stream ended: {other:?}")),
            Err(_) => return Err("no pose for 3 s".into()),
        }
    }
}

fn signal(pid: u32, name: &str) {
    let status = std::process::Command::new("kill").args([&format!("-{name}"), &pid.to_string()]).status().unwrap();
    assert!(status.success(), "kill -{name} {pid}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stopped_and_continued_gateway_streams_on_and_loses_nothing() {
    let ns = format!("gw-stopped-{}", std::process::id());
    let _fakes = fakes::start(&ns, fakes::Options { pose_hz: 200.0, ..Default::default() });
    let (child, addr) = start_gateway(&ns);
    let pid = child.0.id();
    let (mut ws, _) =
        tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/stream/poses")).await.expect("WebSocket connects");
    let mut last = None;
    for _ in 0..100 {
        last = Some(next_pose(&mut ws).await.unwrap().0);
    }
    // 0.6 s stopped: 120 poses wait in the gateway's iceoryx2 buffer, and reach its clients'
    // queues at once when it continues.
    signal(pid, "STOP");
    tokio::time::sleep(Duration::from_millis(600)).await;
    signal(pid, "CONT");
    let (mut received, mut missed, mut gaps) = (0u64, 0u64, Vec::new());
    while received < 600 {
        let (seq, m) = next_pose(&mut ws).await.unwrap_or_else(|e| panic!("after the stop, pose {received}: {e}"));
        if let Some(l) = last.filter(|l| seq != l + 1) {
            gaps.push((l, seq));
        }
        (last, received, missed) = (Some(seq), received + 1, missed + m);
    }
    assert_eq!((missed, gaps), (0, vec![]), "poses missed, and the gaps in seq, after a 0.6 s stop");
}

/// A client that stops reading is closed (1008) with a reason that names the stall limit in
/// effect (`--stall-ms`), not a fixed figure. The client is a raw socket after the handshake, so
/// that nothing answers the gateway's pings (a WebSocket library's reply would reach a closed
/// socket and lose the close frame to a reset).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_client_is_told_the_configured_stall_limit() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let ns = format!("gw-stall-reason-{}", std::process::id());
    let _fakes = fakes::start(&ns, fakes::Options { pose_hz: 20.0, ..Default::default() });
    let (_child, addr) = common::streams::start_gateway_with(&ns, &["--stall-ms", "700"]);
    let mut socket = tokio::net::TcpStream::connect(&addr).await.unwrap();
    let handshake = format!(
        "GET /api/v1/stream/poses HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    );
    socket.write_all(handshake.as_bytes()).await.unwrap();
    // Unread: the pings go unanswered (20 poses/s never fill the socket's buffers).
    tokio::time::sleep(Duration::from_secs(3)).await;
    let mut received = Vec::new();
    let read = tokio::time::timeout(Duration::from_secs(5), socket.read_to_end(&mut received)).await;
    assert!(read.is_ok(), "the gateway closes the connection");
    let text = String::from_utf8_lossy(&received);
    assert!(text.starts_with("HTTP/1.1 101"), "{}", &text[..text.len().min(200)]);
    // The close frame (server frames are unmasked): 0x88, its length, 1008 (0x03F0), the reason.
    let reason = b"client not reading: a ping unanswered for 0.7 s";
    let mut frame = vec![0x88, (2 + reason.len()) as u8, 0x03, 0xF0];
    frame.extend_from_slice(reason);
    assert!(received.windows(frame.len()).any(|w| w == frame), "no close frame 1008 with that reason: …{:?}", {
        let tail = &received[received.len().saturating_sub(80)..];
        String::from_utf8_lossy(tail).into_owned()
    });
}
