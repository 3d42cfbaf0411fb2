//! The pseudo-terminal standing in for the board's USB serial device: a master/slave pair
//! (the simulator keeps the slave open so the master never sees a hang-up between hosts) and
//! the optional stable symlink (`--link`) re-pointed atomically at each new pty.

use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serialport::{SerialPort, TTYPort};

/// One pty pair. Dropping it closes both ends: a host holding the slave sees a hang-up.
#[derive(Debug)]
pub struct Pty {
    pub master: TTYPort,
    /// Held open (never read) so the line stays up while no host has it open.
    _slave: TTYPort,
    device: PathBuf,
}

impl Pty {
    pub fn open() -> anyhow::Result<Pty> {
        let (master, slave) = TTYPort::pair().context("cannot open a pseudo-terminal pair")?;
        // serialport opens the pair without close-on-exec: a child spawned by whoever runs the
        // simulator in-process would inherit the master and keep the pty from ever hanging up.
        for port in [&master, &slave] {
            set_cloexec(port.as_raw_fd()).context("cannot mark the pty close-on-exec")?;
        }
        let device = PathBuf::from(slave.name().context("the pty slave has no name")?);
        Ok(Pty { master, _slave: slave, device })
    }

    /// Path of the slave device, the one a host opens (e.g. /dev/pts/7).
    pub fn device(&self) -> &Path {
        &self.device
    }
}

#[allow(unsafe_code)]
fn set_cloexec(fd: std::os::fd::RawFd) -> std::io::Result<()> {
    // SAFETY: `fd` belongs to a TTYPort that outlives this call; it is only borrowed for it.
    let fd = unsafe { std::os::fd::BorrowedFd::borrow_raw(fd) };
    rustix::io::fcntl_setfd(fd, rustix::io::FdFlags::CLOEXEC).map_err(std::io::Error::from)
}

/// Points `link` at `target`, replacing any existing link atomically (symlink then rename).
pub fn point_link(link: &Path, target: &Path) -> anyhow::Result<()> {
    let name = link.file_name().context("the link path has no file name")?.to_string_lossy().into_owned();
    let tmp = link.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp).with_context(|| format!("cannot create the link {}", tmp.display()))?;
    std::fs::rename(&tmp, link).with_context(|| format!("cannot move the link into {}", link.display()))
}

/// Removes `link` if it is a symlink (a disconnected device has no node).
pub fn remove_link(link: &Path) {
    if std::fs::symlink_metadata(link).is_ok_and(|m| m.file_type().is_symlink()) {
        let _ = std::fs::remove_file(link);
    }
}
