//! A UDP destination that survives its faults: the address is resolved and the socket made on
//! the first send and again after a failure (at most once per `RETRY`), the socket is
//! connected so that a receiver that is not there shows as "connection refused", and a send
//! never blocks the poses' loop.

use std::io::ErrorKind;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::time::{Duration, Instant};

use crate::Error;

/// The wait before a destination that failed to resolve or to open is tried again.
pub const RETRY: Duration = Duration::from_secs(2);

/// One UDP destination.
#[derive(Debug)]
pub struct UdpTarget {
    address: String,
    socket: Option<UdpSocket>,
    /// No new attempt to open before this, and the error that made us wait.
    backoff: Option<(Instant, Error)>,
}

impl UdpTarget {
    /// A destination `HOST:PORT`, opened on the first send.
    pub fn new(address: &str) -> Self {
        Self { address: address.to_owned(), socket: None, backoff: None }
    }

    /// The address as configured.
    pub fn address(&self) -> &str {
        &self.address
    }

    fn open(&self) -> crate::Result<UdpSocket> {
        let to: SocketAddr = self
            .address
            .to_socket_addrs()
            .map_err(|e| Error::Udp(format!("{}: cannot resolve: {e}", self.address)))?
            .next()
            .ok_or_else(|| Error::Udp(format!("{}: the name resolves to no address", self.address)))?;
        let local: SocketAddr = if to.is_ipv4() { ([0, 0, 0, 0], 0).into() } else { ([0u16; 8], 0).into() };
        let socket = UdpSocket::bind(local).map_err(|e| Error::Udp(format!("cannot open a UDP socket: {e}")))?;
        socket.connect(to).map_err(|e| Error::Udp(format!("{}: cannot send there: {e}", self.address)))?;
        socket
            .set_nonblocking(true)
            .map_err(|e| Error::Udp(format!("cannot make the UDP socket non-blocking: {e}")))?;
        Ok(socket)
    }

    /// Sends one datagram; `Err` says why it did not leave.
    pub fn send(&mut self, datagram: &[u8], now: Instant) -> crate::Result<()> {
        if self.socket.is_none() {
            if let Some((until, why)) = &self.backoff
                && now < *until
            {
                return Err(why.clone());
            }
            match self.open() {
                Ok(s) => {
                    self.socket = Some(s);
                    self.backoff = None;
                }
                Err(why) => {
                    self.backoff = Some((now + RETRY, why.clone()));
                    return Err(why);
                }
            }
        }
        let Some(socket) = &self.socket else { return Err(Error::Udp("no socket".into())) };
        match socket.send(datagram) {
            Ok(_) => Ok(()),
            // The previous datagram met a closed port (ICMP): nothing listens there yet. The
            // socket stays: a receiver that starts later gets the next datagram.
            Err(e) if e.kind() == ErrorKind::ConnectionRefused => {
                Err(Error::Udp(format!("{}: nothing listens there (connection refused)", self.address)))
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => Err(Error::Udp("the UDP send buffer is full".into())),
            Err(e) => {
                let why = Error::Udp(format!("{}: {e}", self.address));
                self.socket = None;
                self.backoff = Some((now + RETRY, why.clone()));
                Err(why)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_receiver_gets_the_datagrams_and_a_missing_one_is_named() {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let port = rx.local_addr().unwrap().port();
        let mut target = UdpTarget::new(&format!("127.0.0.1:{port}"));
        target.send(b"hello", Instant::now()).unwrap();
        let mut buf = [0u8; 16];
        let n = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"hello");
        drop(rx);
        // The first datagram to the closed port leaves; the ICMP reply fails a later send.
        let refused = (0..50).find_map(|_| {
            std::thread::sleep(Duration::from_millis(5));
            target.send(b"x", Instant::now()).err()
        });
        assert!(refused.unwrap().to_string().contains("nothing listens"));
    }

    #[test]
    fn a_name_that_does_not_resolve_is_retried_later() {
        let mut target = UdpTarget::new("no-such-host.invalid:4242");
        let now = Instant::now();
        let first = target.send(b"x", now).unwrap_err();
        assert!(first.to_string().contains("cannot resolve"), "{first}");
        // Within the back-off the same error, without a new look-up.
        assert_eq!(target.send(b"x", now + Duration::from_millis(10)).unwrap_err(), first);
    }
}
