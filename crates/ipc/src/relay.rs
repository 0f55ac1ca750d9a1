//! Relaying a run's services between two iceoryx2 domains (two hosts), frame by frame.
//!
//! A fleet spread over hosts keeps one world-server, on the first host; every agent process
//! still talks to local iceoryx2 services of its own host exactly as on one machine. What
//! crosses machines is carried by an existing engine (zenoh, in the `swarm-bridge` crate);
//! this module is the iceoryx2 half of that relay, and owns no network code:
//!
//! * [`RelayTap`], on the world's host, stands in for the remote agents: for each remote slot
//!   it subscribes to the downlink and listens on the wake service as the agent would, and
//!   publishes uplinks (then wakes the world with the slot's event id) as the agent would.
//! * [`RelayHost`], on the remote host, stands in for the world: it creates the remote slots'
//!   services (with the fleet's QoS, exactly as [`crate::WorldTransport`] does) in the remote
//!   host's own domain, publishes the relayed downlink frames (then wakes the agent) and takes
//!   the agents' uplinks.
//!
//! Frames are relayed verbatim — header, sequence numbers, heard records and credentials
//! unchanged — so the world validates, admits and attributes them exactly as if the agents
//! were local (an uplink is attributed to the uplink service the tap publishes it on, i.e.
//! to its slot). The encoded form ([`encode_down`], [`encode_up`]) is the slot index (u32,
//! little-endian), then the `#[repr(C)]` records' bytes; the wire types have explicit
//! padding fields, so every byte is defined. Both hosts must run the same build:
//! [`WIRE_FINGERPRINT`] is compared at start-up.

use std::os::fd::RawFd;
use std::time::Instant;

use iceoryx2::prelude::*;

use crate::agent::{open_agent_ports, retry_open, AgentPorts};
use crate::domain::{
    create_node, iceoryx_config, iox_service_name, Qos, Role, RunId, ServiceKind, TransportOptions,
};
use crate::error::{iox_err, Result, TransportError};
use crate::links::{Wake, WakeListener, WakeNotifier};
use crate::wire::{DownlinkHeader, HeardWire, UplinkFrame};
use crate::world::{create_world_ports, create_world_wake, WorldPorts};

/// Version of the fleet's contract (wire types, services, relay encoding, the host daemon's
/// requests and reports). Bump it with any change of either; hosts of a run must agree.
/// (2: process actions on far agents, their death reports, a run's end by the world's
/// shutdown frames.)
pub const PROTOCOL_VERSION: u32 = 2;

/// The sizes of the relayed records, as one number: a build whose wire types differ gives
/// another fingerprint even when [`PROTOCOL_VERSION`] was not bumped.
pub const WIRE_FINGERPRINT: u64 = (std::mem::size_of::<DownlinkHeader>() as u64) << 32
    | (std::mem::size_of::<HeardWire>() as u64) << 16
    | std::mem::size_of::<UplinkFrame>() as u64;

/// Node name of the tap (world host) and of the relay host (remote host); neither is
/// `agent-<i>`, so dead-node sweeps never take them for an agent.
pub const TAP_NODE_NAME: &str = "relay-tap";
/// See [`TAP_NODE_NAME`].
pub const HOST_NODE_NAME: &str = "relay-host";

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

/// Index of each relayed slot in the port vectors.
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

/// Takes every pending wake-up of `listener` without blocking; event ids go to `ids`.
fn drain(listener: &WakeListener, ids: &mut Vec<usize>) -> Result<u64> {
    match listener.try_wait(|a| ids.push(a.id.as_value())) {
        Ok(n) => Ok(n),
        Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(0),
        Err(e) => Err(iox_err("taking wake-ups", e)),
    }
}

fn listener_fd(listener: &WakeListener) -> RawFd {
    // SAFETY: the descriptor belongs to the listener, which outlives every use of it (the
    // caller polls it while holding the relay).
    unsafe { listener.file_descriptor().native_handle() }
}

struct TapSlot {
    /// The world sent this slot its shutdown frame.
    shut: bool,
    io: AgentPorts,
}

/// The world host's stand-in for the agents of a remote host (see the module doc). Not
/// `Send`: keep it on the thread that opened it.
pub struct RelayTap {
    slots: Vec<usize>,
    index: Vec<Option<usize>>,
    ports: Vec<TapSlot>,
    world: WakeNotifier,
    _world_service: Wake,
    ids: Vec<usize>,
    // dropped last
    _node: Node<ipc::Service>,
}

impl RelayTap {
    /// Opens the services of `slots` in run `run` (created by the world-server; waits up to
    /// `opts.open_timeout` for them) as the agents of those slots would.
    pub fn open(
        run: &RunId,
        n_agents: usize,
        slots: &[usize],
        opts: &TransportOptions,
    ) -> Result<Self> {
        let index = slot_index(slots, n_agents)?;
        let deadline = Instant::now() + opts.open_timeout;
        let config = iceoryx_config(run, opts, Role::Agent)?;
        let node = create_node(
            &config,
            TAP_NODE_NAME,
            &format!("the relay tap node of run {run}"),
        )?;
        let name = iox_service_name(run, ServiceKind::WorldWake)?;
        let world_service = retry_open(run, "world wake service", deadline, || {
            node.service_builder(&name).event().open()
        })?;
        let world = world_service
            .notifier_builder()
            .create()
            .map_err(|e| iox_err("creating the tap's world notifier", e))?;
        let mut ports = Vec::with_capacity(slots.len());
        for &agent in slots {
            ports.push(TapSlot {
                shut: false,
                io: open_agent_ports(&node, run, agent, deadline, "tap's ")?,
            });
        }
        Ok(RelayTap {
            slots: slots.to_vec(),
            index,
            ports,
            world,
            _world_service: world_service,
            ids: Vec::new(),
            _node: node,
        })
    }

    /// The relayed slots.
    pub fn slots(&self) -> &[usize] {
        &self.slots
    }

    /// The wake listeners' descriptors: readable when the world woke a relayed agent.
    pub fn fds(&self) -> Vec<RawFd> {
        self.ports.iter().map(|p| listener_fd(&p.io.wake)).collect()
    }

    /// Takes every pending downlink frame of the relayed slots at positions `only` (indices
    /// into [`RelayTap::slots`], as [`RelayTap::fds`] orders them; `None`: all of them), with
    /// their wake-ups, encoded ([`encode_down`]), into `sink`. Returns how many.
    pub fn poll_frames(
        &mut self,
        only: Option<&[usize]>,
        buf: &mut Vec<u8>,
        mut sink: impl FnMut(&[u8]),
    ) -> Result<usize> {
        let all: Vec<usize>;
        let ks = match only {
            Some(ks) => ks,
            None => {
                all = (0..self.ports.len()).collect();
                &all
            }
        };
        let mut n = 0;
        for &k in ks {
            let Some(p) = self.ports.get_mut(k) else {
                continue;
            };
            self.ids.clear();
            drain(&p.io.wake, &mut self.ids)?;
            let slot = self.slots[k];
            while let Some(sample) =
                p.io.down
                    .receive()
                    .map_err(|e| iox_err(format!("receiving the downlink of agent {slot}"), e))?
            {
                let h = sample.user_header();
                if h.flags & crate::wire::downlink_flags::SHUTDOWN != 0 {
                    p.shut = true;
                }
                encode_down(slot, h, sample.payload(), buf);
                drop(sample);
                sink(buf);
                n += 1;
            }
        }
        Ok(n)
    }

    /// Whether the world has sent every relayed slot its shutdown frame (the run is over).
    pub fn all_shut(&self) -> bool {
        self.ports.iter().all(|p| p.shut)
    }

    /// Publishes one relayed uplink ([`encode_up`]) on its slot's uplink service and wakes the
    /// world with the slot's event id. Returns whether the world's subscriber got it.
    pub fn inject_uplink(&mut self, bytes: &[u8]) -> Result<bool> {
        let (slot, frame) = decode_up(bytes)?;
        let k = self.index.get(slot).copied().flatten().ok_or_else(|| {
            malformed(format!(
                "uplink for slot {slot}, which this tap does not relay"
            ))
        })?;
        let sample = self.ports[k]
            .io
            .up
            .loan_uninit()
            .map_err(|e| iox_err(format!("loaning an uplink of agent {slot}"), e))?;
        let receivers = sample
            .write_payload(frame)
            .send()
            .map_err(|e| iox_err(format!("relaying an uplink of agent {slot}"), e))?;
        self.world
            .notify_with_custom_event_id(EventId::new(slot))
            .map_err(|e| iox_err(format!("waking the world for agent {slot}"), e))?;
        Ok(receivers > 0)
    }
}

/// The remote host's stand-in for the world (see the module doc). Not `Send`.
pub struct RelayHost {
    slots: Vec<usize>,
    index: Vec<Option<usize>>,
    ports: Vec<WorldPorts>,
    /// Per relayed slot: the world's shutdown frame came (the run is over for it).
    shut: Vec<bool>,
    listener: WakeListener,
    _world_service: Wake,
    ids: Vec<usize>,
    // dropped last
    _node: Node<ipc::Service>,
}

impl RelayHost {
    /// Creates, in the local run `run` (this host's own domain), the services of `slots` of a
    /// fleet of `n_agents` with the fleet's QoS, plus the world wake service. Call before the
    /// agents of those slots start.
    pub fn create(
        run: &RunId,
        n_agents: usize,
        slots: &[usize],
        opts: &TransportOptions,
    ) -> Result<Self> {
        let index = slot_index(slots, n_agents)?;
        let config = iceoryx_config(run, opts, Role::World)?;
        let qos = Qos::for_fleet(n_agents, opts);
        let node = create_node(
            &config,
            HOST_NODE_NAME,
            &format!("the relay host node of run {run}"),
        )?;
        let world_service = create_world_wake(&node, run, &qos)?;
        let listener = world_service
            .listener_builder()
            .create()
            .map_err(|e| iox_err("creating the relay's world wake listener", e))?;
        let mut ports = Vec::with_capacity(slots.len());
        for &agent in slots {
            ports.push(create_world_ports(&node, run, agent, &qos, "relay's ")?);
        }
        Ok(RelayHost {
            slots: slots.to_vec(),
            index,
            shut: vec![false; ports.len()],
            ports,
            listener,
            _world_service: world_service,
            ids: Vec::new(),
            _node: node,
        })
    }

    /// The world wake listener's descriptor: readable when an agent sent an uplink.
    pub fn fd(&self) -> RawFd {
        listener_fd(&self.listener)
    }

    /// Whether the world has sent every relayed slot its shutdown frame (the run is over:
    /// its agents end, whatever became of them before).
    pub fn all_shut(&self) -> bool {
        self.shut.iter().all(|&s| s)
    }

    /// Takes every pending uplink (all relayed slots when `sweep_all`, else those whose wake
    /// event arrived), encoded ([`encode_up`]), into `sink`. Returns how many.
    pub fn poll_uplinks(
        &mut self,
        sweep_all: bool,
        buf: &mut Vec<u8>,
        mut sink: impl FnMut(&[u8]),
    ) -> Result<usize> {
        self.ids.clear();
        drain(&self.listener, &mut self.ids)?;
        let mut todo: Vec<usize> = if sweep_all {
            (0..self.ports.len()).collect()
        } else {
            self.ids
                .iter()
                .filter_map(|&id| self.index.get(id).copied().flatten())
                .collect()
        };
        todo.sort_unstable();
        todo.dedup();
        let mut n = 0;
        for k in todo {
            let slot = self.slots[k];
            while let Some(sample) = self.ports[k]
                .up
                .receive()
                .map_err(|e| iox_err(format!("receiving the uplink of agent {slot}"), e))?
            {
                encode_up(slot, sample.payload(), buf);
                drop(sample);
                sink(buf);
                n += 1;
            }
        }
        Ok(n)
    }

    /// Publishes one relayed downlink frame ([`encode_down`]) verbatim on its slot's service
    /// and wakes the agent. Returns whether the agent's subscriber got it.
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
        let p = &self.ports[k];
        let sample = p
            .down
            .loan_slice_uninit(n)
            .map_err(|e| iox_err(format!("loaning a downlink sample for agent {slot}"), e))?;
        let mut sample = sample.write_from_fn(|i| read_at::<HeardWire>(heard, i));
        *sample.user_header_mut() = header;
        let receivers = sample
            .send()
            .map_err(|e| iox_err(format!("relaying a downlink frame to agent {slot}"), e))?;
        p.wake
            .notify()
            .map_err(|e| iox_err(format!("waking agent {slot}"), e))?;
        Ok(receivers > 0)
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
