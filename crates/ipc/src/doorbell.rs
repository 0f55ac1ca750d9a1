//! A doorbell: wakes the world's blocking waits from another thread of the world process
//! (the thread that reads the orchestrator's control channel rings it when an agent's
//! process has ended, so a phase stops waiting for it at once instead of at its deadline).
//! One Linux `eventfd` per world, polled next to the world's wake listener.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::sync::Arc;

/// A cloneable, thread-safe doorbell (all clones ring the same bell).
#[derive(Clone, Debug)]
pub struct Doorbell {
    fd: Arc<OwnedFd>,
}

impl Doorbell {
    /// A fresh, silent doorbell.
    pub fn new() -> std::io::Result<Doorbell> {
        // SAFETY: eventfd returns a fresh descriptor (or -1), owned from here on.
        let fd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: `fd` is a fresh, valid descriptor nobody else owns.
        let fd = unsafe { OwnedFd::from_raw_fd(fd) };
        Ok(Doorbell { fd: Arc::new(fd) })
    }

    /// Rings it: the next (or current) wait of its owner returns.
    pub fn ring(&self) {
        let one: u64 = 1;
        // SAFETY: writing 8 bytes from a valid u64 to our own eventfd; a full counter
        // (EAGAIN) is still rung.
        unsafe {
            libc::write(self.fd.as_raw_fd(), (&one as *const u64).cast(), 8);
        }
    }

    /// Whether it rang since the last call (and silences it).
    pub fn take(&self) -> bool {
        let mut v: u64 = 0;
        // SAFETY: reading 8 bytes into a valid u64 from our own non-blocking eventfd.
        let n = unsafe { libc::read(self.fd.as_raw_fd(), (&mut v as *mut u64).cast(), 8) };
        n == 8 && v > 0
    }

    pub(crate) fn raw_fd(&self) -> RawFd {
        self.fd.as_raw_fd()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rung_doorbell_is_taken_once() {
        let d = Doorbell::new().unwrap();
        assert!(!d.take());
        d.clone().ring();
        d.ring();
        assert!(d.take());
        assert!(!d.take());
    }
}
