//! Relaying a run's slots between two hosts' tables, frame by frame.
//!
//! A fleet spread over hosts keeps one world-server, on the first host; every agent process
//! still talks to a local table of its own host exactly as on one machine. What crosses
//! machines is carried by an existing engine (zenoh, in the `swarm-multihost` crate); this
//! module is the shared-memory half of that relay, and owns no network code:
//!
//! * [`RelayTap`], on the world's host, stands in for the remote agents: it holds a port of
//!   each remote slot, reads the slot's downlinks as the agent would (the world rings the
//!   tap's bell for those slots), and writes uplinks (then wakes the world) as the agent
//!   would.
//! * [`RelayHost`], on the remote host, stands in for the world: it creates a table for the
//!   fleet (with the fleet's QoS, exactly as [`crate::WorldTransport`] does) in the remote
//!   host's own run folder, publishes the relayed downlink frames (then wakes the agent) and
//!   takes the agents' uplinks.
//!
//! Frames are relayed verbatim — header, sequence numbers, heard records and credentials
//! unchanged — so the world validates, admits and attributes them exactly as if the agents
//! were local (an uplink is attributed to the slot the tap writes it into). The encoded form ([`encode_down`], [`encode_up`]) is the slot index (u32,
//! little-endian), then the `#[repr(C)]` records' bytes; the wire types have explicit
//! padding fields, so every byte is defined. Both hosts must run the same build:
//! [`WIRE_FINGERPRINT`] is compared at start-up.

use std::os::fd::RawFd;
use std::time::Instant;

use crate::domain::{Qos, RunId, TransportOptions};
use crate::error::{Result, TransportError};
use crate::table::{Down, FdBell, TableView};
use crate::wire::{kind, DownlinkHeader, HeardWire, UplinkFrame};

/// Version of the fleet's contract (wire types, services, relay encoding, the host daemon's
/// requests and reports). Bump it with any change of either; hosts of a run must agree.
/// (2: process actions on far agents, their death reports, a run's end by the world's
/// shutdown frames; 3: the slot table in place of per-agent iceoryx2 services.)
pub const PROTOCOL_VERSION: u32 = 3;

/// The sizes of the relayed records, as one number: a build whose wire types differ gives
/// another fingerprint even when [`PROTOCOL_VERSION`] was not bumped.
pub const WIRE_FINGERPRINT: u64 = (std::mem::size_of::<DownlinkHeader>() as u64) << 32
    | (std::mem::size_of::<HeardWire>() as u64) << 16
    | std::mem::size_of::<UplinkFrame>() as u64;

/// The slot number of the "bye" message: a remote host's agents all ended (the world shut
/// them down), so its side of the run ends normally rather than being lost.
pub const BYE: [u8; 4] = [0xff; 4];

/// Bytes of a `Copy` wire record.
fn bytes_of<T: Copy>(v: &T) -> &[u8] {
    // SAFETY: the wire records are `#[repr(C)]` with explicit padding fields (every byte is
    // an initialised field), so viewing one as bytes reads initialised memory only.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

fn slice_bytes<T: Copy>(v: &[T]) -> &[u8] {
    // SAFETY: as in `bytes_of`, for a contiguous slice.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<u8>(), std::mem::size_of_val(v)) }
}

/// Reads record `k` of type `T` from `bytes` (no alignment needed). The caller checked the
/// length.
fn read_at<T: Copy>(bytes: &[u8], k: usize) -> T {
    let size = std::mem::size_of::<T>();
    assert!(bytes.len() >= (k + 1) * size, "record {k} is out of range");
    // SAFETY: in range (checked above); every bit pattern of the wire records' fields (f64,
    // integers, byte arrays) is a valid value.
    unsafe { std::ptr::read_unaligned(bytes.as_ptr().add(k * size).cast::<T>()) }
}

/// A relayed frame that does not decode.
fn malformed(what: String) -> TransportError {
    TransportError::InvalidOptions(format!("malformed relayed frame: {what}"))
}

/// Encodes a downlink frame of `slot` into `out` (cleared first).
pub fn encode_down(slot: usize, header: &DownlinkHeader, heard: &[HeardWire], out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&(slot as u32).to_le_bytes());
    out.extend_from_slice(bytes_of(header));
    out.extend_from_slice(slice_bytes(heard));
}

/// Decodes [`encode_down`]: the slot, the header, and the heard records' bytes.
pub fn decode_down(bytes: &[u8]) -> Result<(usize, DownlinkHeader, &[u8])> {
    let h = std::mem::size_of::<DownlinkHeader>();
    if bytes.len() < 4 + h {
        return Err(malformed(format!("downlink of {} bytes", bytes.len())));
    }
    let slot = u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as usize;
    let header: DownlinkHeader = read_at(&bytes[4..], 0);
    let heard = &bytes[4 + h..];
    let n = header.n_beacons as usize + header.n_foragers as usize;
    if heard.len() != n * std::mem::size_of::<HeardWire>() {
        return Err(malformed(format!(
            "downlink of slot {slot}: {n} heard records announced, {} bytes carried",
            heard.len()
        )));
    }
    Ok((slot, header, heard))
}

/// Encodes an uplink of `slot` into `out` (cleared first).
pub fn encode_up(slot: usize, frame: &UplinkFrame, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&(slot as u32).to_le_bytes());
    out.extend_from_slice(bytes_of(frame));
}

/// Decodes [`encode_up`].
pub fn decode_up(bytes: &[u8]) -> Result<(usize, UplinkFrame)> {
    if bytes.len() != 4 + std::mem::size_of::<UplinkFrame>() {
        return Err(malformed(format!("uplink of {} bytes", bytes.len())));
    }
    let slot = u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as usize;
    Ok((slot, read_at(&bytes[4..], 0)))
}

/// Index of each relayed slot in the slot list.
fn slot_index(slots: &[usize], n_agents: usize) -> Result<Vec<Option<usize>>> {
    let mut index = vec![None; n_agents];
    for (k, &s) in slots.iter().enumerate() {
        match index.get_mut(s) {
            Some(e) if e.is_none() => *e = Some(k),
            Some(_) => {
                return Err(TransportError::InvalidOptions(format!(
                    "slot {s} is relayed twice"
                )))
            }
            None => return Err(TransportError::NoSuchAgent { agent: s, n_agents }),
        }
    }
    Ok(index)
}

fn no_slot(slot: usize, n_agents: usize) -> TransportError {
    TransportError::NoSuchAgent {
        agent: slot,
        n_agents,
    }
}

/// The world host's stand-in for the agents of a remote host (see the module doc).
pub struct RelayTap {
    slots: Vec<usize>,
    index: Vec<Option<usize>>,
    /// Per relayed slot: the port the tap holds and its claim.
    ports: Vec<(usize, u64)>,
    /// Per relayed slot: the world sent it its shutdown frame.
    shut: Vec<bool>,
    marked: Vec<usize>,
    scratch: Vec<HeardWire>,
    // dropped before the table
    bell: FdBell,
    table: TableView,
}

impl RelayTap {
    /// Opens the run's table (created by the world-server; waits up to `opts.open_timeout`
    /// for it) and takes a port of each of `slots`, as the agents of those slots would.
    pub fn open(
        run: &RunId,
        n_agents: usize,
        slots: &[usize],
        opts: &TransportOptions,
    ) -> Result<Self> {
        let index = slot_index(slots, n_agents)?;
        let deadline = Instant::now() + opts.open_timeout;
        let table = crate::agent::open_table(run, opts, None, deadline)?;
        let n = table.layout().n_agents;
        if n != n_agents {
            return Err(TransportError::InvalidOptions(format!(
                "the run's table has {n} slots, the tap was asked for a fleet of {n_agents}"
            )));
        }
        let mut ports = Vec::with_capacity(slots.len());
        for &agent in slots {
            let slot = table.slot(agent).ok_or_else(|| no_slot(agent, n))?;
            let got = slot
                .claim_port()
                .ok_or(TransportError::SlotTaken { agent })?;
            slot.set_relayed(true);
            ports.push(got);
        }
        let bell = FdBell::new(&table, 1).map_err(|source| TransportError::Io {
            path: "the tap's bell (eventfd)".into(),
            source,
        })?;
        Ok(RelayTap {
            slots: slots.to_vec(),
            index,
            shut: vec![false; ports.len()],
            ports,
            marked: Vec::new(),
            scratch: Vec::new(),
            bell,
            table,
        })
    }

    /// The relayed slots.
    pub fn slots(&self) -> &[usize] {
        &self.slots
    }

    /// One descriptor, readable when the world sent a frame to a relayed slot.
    pub fn fds(&self) -> Vec<RawFd> {
        vec![self.bell.fd()]
    }

    /// Takes every pending downlink frame of the relayed slots (all of them with `sweep_all`,
    /// else those the world rang the tap's bell for), encoded ([`encode_down`]), into `sink`.
    /// Returns how many.
    pub fn poll_frames(
        &mut self,
        sweep_all: bool,
        buf: &mut Vec<u8>,
        mut sink: impl FnMut(&[u8]),
    ) -> Result<usize> {
        self.bell.take();
        self.marked.clear();
        self.table.take_marked(1, &mut self.marked);
        let todo: Vec<usize> = if sweep_all {
            (0..self.slots.len()).collect()
        } else {
            self.marked
                .iter()
                .filter_map(|&a| self.index.get(a).copied().flatten())
                .collect()
        };
        let mut n = 0;
        for k in todo {
            let agent = self.slots[k];
            let (port, _) = self.ports[k];
            let slot = self
                .table
                .slot(agent)
                .ok_or_else(|| no_slot(agent, self.index.len()))?;
            loop {
                let mut shut = false;
                let got = slot.read_frame(
                    port,
                    |h, heard| {
                        shut = h.flags & crate::wire::downlink_flags::SHUTDOWN != 0;
                        encode_down(agent, h, heard, buf);
                    },
                    &mut self.scratch,
                );
                if let Down::Empty = got {
                    break;
                }
                self.shut[k] |= shut;
                sink(buf);
                n += 1;
            }
        }
        Ok(n)
    }

    /// Whether the world has sent every relayed slot its shutdown frame (the run is over).
    pub fn all_shut(&self) -> bool {
        self.shut.iter().all(|&s| s)
    }

    /// Writes one relayed uplink ([`encode_up`]) into its slot and wakes the world. Returns
    /// whether the slot's ring took it.
    pub fn inject_uplink(&mut self, bytes: &[u8]) -> Result<bool> {
        let (slot, frame) = decode_up(bytes)?;
        let k = self.index.get(slot).copied().flatten().ok_or_else(|| {
            malformed(format!(
                "uplink for slot {slot}, which this tap does not relay"
            ))
        })?;
        let (port, claim) = self.ports[k];
        let s = self
            .table
            .slot(slot)
            .ok_or_else(|| no_slot(slot, self.index.len()))?;
        let taken = s.write_uplink(port, claim, &frame);
        self.table.mark(0, slot);
        self.table.world_bell().ring();
        Ok(taken)
    }
}

impl Drop for RelayTap {
    fn drop(&mut self) {
        for (k, &agent) in self.slots.iter().enumerate() {
            if let Some(slot) = self.table.slot(agent) {
                slot.set_relayed(false);
                slot.release_port(self.ports[k].0, self.ports[k].1);
            }
        }
    }
}

/// The remote host's stand-in for the world (see the module doc).
pub struct RelayHost {
    run: RunId,
    opts: TransportOptions,
    slots: Vec<usize>,
    index: Vec<Option<usize>>,
    /// Per relayed slot: the port its process's latest HELLO came on (frames go to it).
    port: Vec<Option<usize>>,
    /// Per relayed slot: the world's shutdown frame came (the run is over for it).
    shut: Vec<bool>,
    marked: Vec<usize>,
    // dropped before the table
    bell: FdBell,
    table: Option<TableView>,
}

impl RelayHost {
    /// Creates, in the local run `run` (this host's own run folder), the table of a fleet of
    /// `n_agents` with the fleet's QoS, for the agents of `slots`. Call before the agents of
    /// those slots start.
    pub fn create(
        run: &RunId,
        n_agents: usize,
        slots: &[usize],
        opts: &TransportOptions,
    ) -> Result<Self> {
        let index = slot_index(slots, n_agents)?;
        let qos = Qos::for_fleet(n_agents, opts);
        let table = crate::world::create_table(run, n_agents, opts, &qos)?;
        let bell = FdBell::new(&table, 0).map_err(|source| TransportError::Io {
            path: "the relay host's bell (eventfd)".into(),
            source,
        })?;
        Ok(RelayHost {
            run: run.clone(),
            opts: opts.clone(),
            slots: slots.to_vec(),
            index,
            port: vec![None; slots.len()],
            shut: vec![false; slots.len()],
            marked: Vec::new(),
            bell,
            table: Some(table),
        })
    }

    fn table(&self) -> &TableView {
        self.table
            .as_ref()
            .unwrap_or_else(|| unreachable!("used after drop"))
    }

    /// One descriptor, readable when an agent sent an uplink.
    pub fn fd(&self) -> RawFd {
        self.bell.fd()
    }

    /// Whether the world has sent every relayed slot its shutdown frame (the run is over:
    /// its agents end, whatever became of them before).
    pub fn all_shut(&self) -> bool {
        self.shut.iter().all(|&s| s)
    }

    /// Takes every pending uplink (all relayed slots when `sweep_all`, else those whose
    /// agents notified), encoded ([`encode_up`]), into `sink`. Returns how many.
    pub fn poll_uplinks(
        &mut self,
        sweep_all: bool,
        buf: &mut Vec<u8>,
        mut sink: impl FnMut(&[u8]),
    ) -> Result<usize> {
        self.bell.take();
        let table = self
            .table
            .as_ref()
            .unwrap_or_else(|| unreachable!("used after drop"));
        self.marked.clear();
        table.take_marked(0, &mut self.marked);
        let mut todo: Vec<usize> = if sweep_all {
            (0..self.slots.len()).collect()
        } else {
            self.marked
                .iter()
                .filter_map(|&a| self.index.get(a).copied().flatten())
                .collect()
        };
        todo.sort_unstable();
        todo.dedup();
        let mut n = 0;
        for k in todo {
            let agent = self.slots[k];
            let slot = table
                .slot(agent)
                .ok_or_else(|| no_slot(agent, self.index.len()))?;
            for p in 0..slot.ports() {
                while let Some((_, frame, _)) = slot.read_uplink(p) {
                    if frame.kind == kind::HELLO {
                        self.port[k] = Some(p);
                    }
                    encode_up(agent, &frame, buf);
                    sink(buf);
                    n += 1;
                }
            }
        }
        Ok(n)
    }

    /// Publishes one relayed downlink frame ([`encode_down`]) verbatim into its slot and
    /// wakes the agent. Returns whether the agent's reader had room for it.
    pub fn inject_frame(&mut self, bytes: &[u8]) -> Result<bool> {
        let (slot, header, heard) = decode_down(bytes)?;
        let k = self.index.get(slot).copied().flatten().ok_or_else(|| {
            malformed(format!(
                "frame for slot {slot}, which this host does not run"
            ))
        })?;
        let n = heard.len() / std::mem::size_of::<HeardWire>();
        if header.flags & crate::wire::downlink_flags::SHUTDOWN != 0 {
            self.shut[k] = true;
        }
        let port = self.port[k];
        let s = self
            .table()
            .slot(slot)
            .ok_or_else(|| no_slot(slot, self.index.len()))?;
        let taken = s.publish(&header, n, |i| read_at::<HeardWire>(heard, i), port);
        s.notify();
        Ok(taken)
    }
}

impl Drop for RelayHost {
    fn drop(&mut self) {
        if let Some(t) = self.table.take() {
            crate::world::close_table(t, &self.run, &self.opts);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{kind, phase, BeaconWire, ForagerWire};

    #[test]
    fn frames_survive_their_relayed_form_and_bad_ones_are_refused() {
        let mut h = DownlinkHeader::new(7, phase::FORAGER_ACT);
        h.seq = 41;
        h.compass = 1.25;
        h.n_beacons = 1;
        h.n_foragers = 1;
        let heard = [
            HeardWire::beacon(&BeaconWire::default()),
            HeardWire::forager(&ForagerWire::default()),
        ];
        let mut buf = Vec::new();
        encode_down(12, &h, &heard, &mut buf);
        let (slot, h2, bytes) = decode_down(&buf).unwrap();
        assert_eq!(slot, 12);
        assert_eq!(h2, h);
        assert_eq!(bytes.len(), 2 * std::mem::size_of::<HeardWire>());
        assert_eq!(read_at::<HeardWire>(bytes, 1), heard[1]);
        assert!(decode_down(&buf[..buf.len() - 1]).is_err(), "a cut frame");
        assert!(decode_down(&buf[..10]).is_err(), "no header");

        let mut up = UplinkFrame::new(9, phase::POST_MOVE, kind::HELLO);
        up.seq = 3;
        up.hello.pid = 4242;
        encode_up(5, &up, &mut buf);
        let (slot, up2) = decode_up(&buf).unwrap();
        assert_eq!((slot, up2), (5, up));
        buf.push(0);
        assert!(decode_up(&buf).is_err(), "one byte too many");
    }

    #[test]
    fn slots_must_be_in_the_fleet_and_distinct() {
        assert!(slot_index(&[0, 2], 3).is_ok());
        assert!(slot_index(&[0, 0], 3).is_err());
        assert!(slot_index(&[3], 3).is_err());
    }
}
