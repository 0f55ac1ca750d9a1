//! How 64-byte packets reach the base station: a small trait with the real USB dongle behind
//! it (feature `usb`, pure-Rust `nusb`) and a Unix-socket stand-in the emulator listens on.

use crate::packet::PACKET_SIZE;
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::Duration;

/// Why an exchange with the base station failed.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// An I/O error on the link.
    #[error("base-station link I/O")]
    Io(#[from] std::io::Error),
    /// A USB error (its message).
    #[error("base-station link: {0}")]
    Usb(String),
    /// The other end closed the link.
    #[error("base-station link closed")]
    Closed,
}

/// One OUT packet to the base station, then the IN packet that answers it (what the C
/// library's `transferData` does with `usb_send` + `usb_receive`, `elisa3-lib.c:1578,1637`).
pub trait BaseStation: Send {
    /// Send `out` and return the IN packet that answers it.
    fn exchange(&mut self, out: &[u8; PACKET_SIZE]) -> Result<[u8; PACKET_SIZE], LinkError>;
}

/// The emulator's stand-in for the USB endpoints: a Unix stream socket carrying exactly the
/// 64-byte OUT packets one way and the 64-byte IN packets the other.
pub struct UnixBaseStation {
    stream: UnixStream,
}

impl UnixBaseStation {
    /// Connect to the emulator's socket; `timeout` bounds every read and write.
    pub fn connect(path: &Path, timeout: Duration) -> Result<UnixBaseStation, LinkError> {
        let stream = UnixStream::connect(path)?;
        stream.set_read_timeout(Some(timeout))?;
        stream.set_write_timeout(Some(timeout))?;
        Ok(UnixBaseStation { stream })
    }
}

impl BaseStation for UnixBaseStation {
    fn exchange(&mut self, out: &[u8; PACKET_SIZE]) -> Result<[u8; PACKET_SIZE], LinkError> {
        match self.stream.write_all(out) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => return Err(LinkError::Closed),
            Err(e) => return Err(e.into()),
        }
        let mut inp = [0u8; PACKET_SIZE];
        match self.stream.read_exact(&mut inp) {
            Ok(()) => Ok(inp),
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => Err(LinkError::Closed),
            Err(e) => Err(e.into()),
        }
    }
}

/// The real base station over USB (bulk OUT 0x01, bulk IN 0x81, interface 0).
#[cfg(feature = "usb")]
pub mod usb {
    use super::{BaseStation, LinkError};
    use crate::packet::{EP_IN, EP_OUT, PACKET_SIZE, USB_PID, USB_VID};
    use std::time::Duration;

    pub struct UsbBaseStation {
        out: nusb::Endpoint<nusb::transfer::Bulk, nusb::transfer::Out>,
        inp: nusb::Endpoint<nusb::transfer::Bulk, nusb::transfer::In>,
        timeout: Duration,
    }

    fn usb(e: impl std::fmt::Display) -> LinkError {
        LinkError::Usb(e.to_string())
    }

    impl UsbBaseStation {
        /// Open the first device 0x1915:0x0101 and claim interface 0.
        pub fn open(timeout: Duration) -> Result<UsbBaseStation, LinkError> {
            use nusb::MaybeFuture;
            let info = nusb::list_devices()
                .wait()
                .map_err(usb)?
                .find(|d| d.vendor_id() == USB_VID && d.product_id() == USB_PID)
                .ok_or_else(|| LinkError::Usb("no base station 1915:0101 found".into()))?;
            let dev = info.open().wait().map_err(usb)?;
            let iface = dev.claim_interface(0).wait().map_err(usb)?;
            Ok(UsbBaseStation {
                out: iface.endpoint(EP_OUT).map_err(usb)?,
                inp: iface.endpoint(EP_IN).map_err(usb)?,
                timeout,
            })
        }
    }

    impl BaseStation for UsbBaseStation {
        fn exchange(&mut self, out: &[u8; PACKET_SIZE]) -> Result<[u8; PACKET_SIZE], LinkError> {
            let mut buf = self.out.allocate(PACKET_SIZE);
            buf.extend_from_slice(out);
            self.out.submit(buf);
            let c = self
                .out
                .wait_next_complete(self.timeout)
                .ok_or_else(|| LinkError::Usb("bulk write timed out".into()))?;
            c.status.map_err(usb)?;
            self.inp.submit(self.inp.allocate(PACKET_SIZE));
            let c = self
                .inp
                .wait_next_complete(self.timeout)
                .ok_or_else(|| LinkError::Usb("bulk read timed out".into()))?;
            c.status.map_err(usb)?;
            if c.buffer.len() < PACKET_SIZE {
                return Err(LinkError::Usb(format!(
                    "short read ({} bytes)",
                    c.buffer.len()
                )));
            }
            let mut inp = [0u8; PACKET_SIZE];
            inp.copy_from_slice(&c.buffer[..PACKET_SIZE]);
            Ok(inp)
        }
    }
}
