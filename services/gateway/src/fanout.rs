//! The fan-out of a stream to its WebSocket clients: one bounded latest-wins queue per
//! client (`ClientQueue`), fed by the stream's `Hub`, so a slow client loses its oldest
//! messages and never slows the stream or the other clients.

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
    items: VecDeque<Arc<str>>,
    missed: u64,
    full_since: Option<Instant>,
    seen: u64,
}

impl ClientQueue {
    fn push(&self, item: &Arc<str>, dropped: &AtomicU64) {
        {
            let mut s = self.state.lock().unwrap();
            s.seen += 1;
            if !(s.seen - 1).is_multiple_of(self.decimate) {
                return;
            }
            if s.items.len() >= self.capacity {
                s.items.pop_front();
                s.missed += 1;
                dropped.fetch_add(1, Ordering::Relaxed);
                if s.full_since.is_none() {
                    s.full_since = Some(Instant::now());
                }
            }
            s.items.push_back(Arc::clone(item));
        }
        self.notify.notify_one();
    }

    /// The oldest message and the messages dropped before it since the last one.
    pub fn pop(&self) -> Option<(Arc<str>, u64)> {
        let mut s = self.state.lock().unwrap();
        let item = s.items.pop_front()?;
        let missed = std::mem::take(&mut s.missed);
        s.full_since = None;
        Some((item, missed))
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
    /// Messages dropped from client queues (all clients).
    pub dropped: AtomicU64,
}

impl Hub {
    /// A new client queue; it leaves the hub when dropped.
    pub fn subscribe(&self, capacity: usize, decimate: u64) -> Arc<ClientQueue> {
        let q = Arc::new(ClientQueue {
            state: Mutex::new(QueueState { items: VecDeque::new(), missed: 0, full_since: None, seen: 0 }),
            notify: Notify::new(),
            capacity: capacity.max(1),
            decimate: decimate.max(1),
        });
        self.clients.lock().unwrap().push(Arc::downgrade(&q));
        q
    }

    /// Sends `item` to every client.
    pub fn publish(&self, item: Arc<str>) {
        self.received.fetch_add(1, Ordering::Relaxed);
        let mut clients = self.clients.lock().unwrap();
        clients.retain(|w| match w.upgrade() {
            Some(q) => {
                q.push(&item, &self.dropped);
                true
            }
            None => false,
        });
    }
}
