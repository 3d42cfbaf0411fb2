//! The fan-out of a stream to its WebSocket clients: one bounded latest-wins queue per
//! client (`ClientQueue`), fed by the stream's `Hub`, so a slow client loses its oldest
//! messages and never slows the stream or the other clients. Every message carries the
//! published samples lost before it, wherever they were lost, so each client's `missed` adds up.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::time::{Duration, Instant};

use tokio::sync::Notify;

/// One WebSocket client's bounded latest-wins queue.
#[derive(Debug)]
pub struct ClientQueue {
    state: Mutex<QueueState>,
    /// Woken after every push.
    pub notify: Notify,
    capacity: usize,
    decimate: u64,
}

#[derive(Debug)]
struct QueueState {
    /// Messages and the published samples lost just before each (for this client).
    items: VecDeque<(Arc<str>, u64)>,
    /// Losses not yet attributed to a queued message.
    carry: u64,
    full_since: Option<Instant>,
    seen: u64,
}

impl ClientQueue {
    fn push(&self, item: &Arc<str>, lost_before: u64, dropped: &AtomicU64) {
        {
            let mut s = self.state.lock().unwrap();
            s.seen += 1;
            // What was lost before a client's first message is not this client's loss.
            let lost = if s.seen == 1 { 0 } else { lost_before };
            if !(s.seen - 1).is_multiple_of(self.decimate) {
                // Left out on purpose; what was lost before it still counts.
                s.carry += lost;
                return;
            }
            if s.items.len() >= self.capacity
                && let Some((_, oldest_lost)) = s.items.pop_front()
            {
                match s.items.front_mut() {
                    Some((_, next_lost)) => *next_lost += 1 + oldest_lost,
                    None => s.carry += 1 + oldest_lost,
                }
                dropped.fetch_add(1, Ordering::Relaxed);
                if s.full_since.is_none() {
                    s.full_since = Some(Instant::now());
                }
            }
            let lost = lost + std::mem::take(&mut s.carry);
            s.items.push_back((Arc::clone(item), lost));
        }
        self.notify.notify_one();
    }

    /// The oldest message and the published samples this client lost just before it.
    pub fn pop(&self) -> Option<(Arc<str>, u64)> {
        let mut s = self.state.lock().unwrap();
        let item = s.items.pop_front()?;
        s.full_since = None;
        Some(item)
    }

    /// The queue has been full, dropping messages, for longer than `limit`.
    pub fn stuck(&self, limit: Duration) -> bool {
        self.state.lock().unwrap().full_since.is_some_and(|t| t.elapsed() > limit)
    }
}

/// Fans a stream out to the clients' queues.
#[derive(Debug, Default)]
pub struct Hub {
    clients: Mutex<Vec<Weak<ClientQueue>>>,
    /// Messages received from iceoryx2.
    pub received: AtomicU64,
    /// Published samples whose message never reached the gateway (gaps in `stream_index`:
    /// the tracker's skips, full buffers).
    pub lost_upstream: AtomicU64,
    /// Messages dropped from client queues (all clients).
    pub dropped: AtomicU64,
}

impl Hub {
    /// A new client queue; it leaves the hub when dropped.
    pub fn subscribe(&self, capacity: usize, decimate: u64) -> Arc<ClientQueue> {
        let q = Arc::new(ClientQueue {
            state: Mutex::new(QueueState { items: VecDeque::new(), carry: 0, full_since: None, seen: 0 }),
            notify: Notify::new(),
            capacity: capacity.max(1),
            decimate: decimate.max(1),
        });
        self.clients.lock().unwrap().push(Arc::downgrade(&q));
        q
    }

    /// Sends `item` to every client; `lost_before`: published samples lost upstream since the
    /// previous item.
    pub fn publish(&self, item: Arc<str>, lost_before: u64) {
        self.received.fetch_add(1, Ordering::Relaxed);
        self.lost_upstream.fetch_add(lost_before, Ordering::Relaxed);
        let mut clients = self.clients.lock().unwrap();
        clients.retain(|w| match w.upgrade() {
            Some(q) => {
                q.push(&item, lost_before, &self.dropped);
                true
            }
            None => false,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Publishes `n` messages, message k standing for `losses[k]` lost samples before it.
    fn feed(hub: &Hub, losses: &[u64]) {
        for (k, lost) in losses.iter().enumerate() {
            hub.publish(Arc::from(format!("{{\"k\":{k}}}")), *lost);
        }
    }

    fn drain(q: &ClientQueue) -> (u64, u64) {
        std::iter::from_fn(|| q.pop()).fold((0, 0), |(n, missed), (_, m)| (n + 1, missed + m))
    }

    #[test]
    fn messages_plus_missed_is_every_published_sample_after_the_first() {
        let hub = Hub::default();
        let q = hub.subscribe(4, 1);
        // 3 lost before the first message: not this client's; then 2 and 5 lost upstream.
        let losses = [3, 0, 2, 0, 0, 5, 0, 0, 0, 0];
        feed(&hub, &losses);
        let (n, missed) = drain(&q);
        // The queue held 4: the 6 oldest messages were dropped, each with its losses.
        assert_eq!(n, 4);
        assert_eq!(n + missed, losses.len() as u64 + 2 + 5);
        assert_eq!(hub.dropped.load(Ordering::Relaxed), 6);
        assert_eq!(hub.lost_upstream.load(Ordering::Relaxed), 10);
    }

    #[test]
    fn a_burst_as_long_as_the_gateways_iceoryx2_buffer_reaches_a_default_client_whole() {
        // After a stall of the gateway its subscriber hands over up to STREAM_BUFFER messages at
        // once, faster than any client's task can send them.
        let hub = Hub::default();
        let q = hub.subscribe(crate::Config::default().queue, 1);
        feed(&hub, &[0; magtrack_wire::ipc::STREAM_BUFFER]);
        assert_eq!(drain(&q), (magtrack_wire::ipc::STREAM_BUFFER as u64, 0));
        assert_eq!(hub.dropped.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn decimation_leaves_messages_out_but_keeps_their_losses() {
        let hub = Hub::default();
        let q = hub.subscribe(100, 3);
        feed(&hub, &[0, 0, 4, 0, 0, 0, 1]);
        // Messages 0, 3, 6 are sent; the 4 and the 1 lost upstream are reported.
        let got: Vec<u64> = std::iter::from_fn(|| q.pop()).map(|(_, m)| m).collect();
        assert_eq!(got, vec![0, 4, 1]);
    }
}
