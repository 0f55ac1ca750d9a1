//! The run's slot table: one shared-memory file per run holding every agent's links, and the
//! futex words both sides sleep on.
//!
//! ## Why one file
//! Per-agent iceoryx2 services cost the world about fifteen open descriptors per agent
//! (every mapped segment, static service file, port tag and event socket stays open), so a
//! 2-core machine with a hard limit of 20 000 open files could not hold more than ~1 300
//! agents, and the world ran out of descriptors for its own results. The table is one file,
//! mapped once by the world and twice (its header and its own slot) by each agent; every
//! descriptor is closed as soon as the file is mapped. Wake-ups are futexes on words inside
//! the mapping: no socket, no event file. The world's descriptors do not grow with the fleet.
//!
//! ## Layout (`<root_base>/<run>/fleet.table`)
//! ```text
//! header page(s)  magic, version, state, sizes, world pid,
//!                 world bell (futex word + sleeping flag), tap bell,
//!                 `answered` bitmap (one bit per agent: "look at my uplinks"),
//!                 `relayed` bitmap (one bit per relayed agent: "a frame for the tap")
//! slot 0 .. N-1   page-aligned, each:
//!                 control line: downlink head, downlink futex word + sleepers, relayed flag
//!                 ports[P]: claim (pid | nonce), downlink tail, uplink head and tail
//!                 uplink rings: P × U entries (stamp, writer's claim, UplinkFrame)
//!                 downlink ring: D entries (stamp, DownlinkHeader, max_heard HeardWire)
//! ```
//! A **port** is what an iceoryx2 publisher/subscriber pair was: a process claims one
//! (compare-and-swap of its pid and a random nonce into a free port, or into a port whose
//! process is gone), reads the slot's downlinks with its own tail and writes uplinks tagged
//! with its claim. The world attributes an uplink to the slot it is in, and admission binds
//! the slot to the claim of the HELLO that proved the credential: frames of any other claim
//! are foreign. Two ports per slot, as two publishers per service before: a respawned process
//! takes the spare one while its killed predecessor's claim is still there, and a process that
//! cannot prove it is the slot's agent cannot lock the real one out.
//!
//! Rings are single-producer: the world writes downlinks (never over an entry the slot's
//! delivery port has not read: a full ring drops the *new* frame, and the sender sees it),
//! the port's process writes uplinks (a full ring drops the new uplink). Every entry carries a
//! stamp (`2k + 1` while entry k is written, `2k + 2` once written), so a reader that lost
//! the race to an overwrite sees it and skips the entry, counted, never a torn frame.
//!
//! ## Waking
//! A sleeper announces itself (a sleepers count or flag, sequentially consistent) and then
//! checks once more before `FUTEX_WAIT` on the word; a waker changes what the sleeper looks
//! at, bumps the word and calls `FUTEX_WAKE` only if someone announced sleep. Either the
//! sleeper sees the change or the waker sees the sleeper: no wake-up is lost, and a busy
//! peer costs no system call. The world's bell is rung by every agent's `notify_world`, the
//! agent's by every frame, the tap's by frames for relayed slots.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{fence, AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crate::error::{Result, TransportError};
use crate::wire::{DownlinkHeader, HeardWire, UplinkFrame};

/// File name of the table inside the run's root `<root_base>/<run>/`.
pub const TABLE_FILE: &str = "fleet.table";

const MAGIC: u64 = u64::from_le_bytes(*b"SWRMTBL1");
/// Version of the table's layout; bump it with any change of it.
const VERSION: u32 = 1;

/// `state`: the world is still writing the header.
const STATE_BUILDING: u32 = 0;
/// `state`: every slot exists; agents may claim ports.
pub(crate) const STATE_READY: u32 = 1;
/// `state`: the world has ended the run.
pub(crate) const STATE_CLOSED: u32 = 2;

const HEADER_BYTES: usize = 256;
const LINE: usize = 64;
/// Bytes of one uplink ring entry: stamp, claim, frame, padded to cache lines.
const UP_ENTRY: usize = round_up(16 + std::mem::size_of::<UplinkFrame>(), LINE);
/// Offset of the heard records in a downlink entry (after stamp, count and header).
const DOWN_HEARD: usize = 16 + std::mem::size_of::<DownlinkHeader>();

const fn round_up(x: usize, to: usize) -> usize {
    x.div_ceil(to) * to
}

/// The memory page size (mapping offsets must be multiples of it).
pub(crate) fn page_size() -> usize {
    // SAFETY: sysconf has no memory effects.
    let p = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    if p > 0 {
        p as usize
    } else {
        4096
    }
}

/// The table's header, at offset 0. The file starts zeroed (`ftruncate`), so every atomic
/// starts at 0.
#[repr(C)]
struct Header {
    magic: u64,
    version: u32,
    state: AtomicU32,
    n_agents: u64,
    max_heard: u64,
    down_depth: u64,
    up_depth: u64,
    ports: u64,
    page: u64,
    header_len: u64,
    slot_stride: u64,
    down_offset: u64,
    down_entry: u64,
    total: u64,
    world_pid: u64,
    wire: u64,
    _pad0: [u64; 1],
    // offset 128: the world's bell
    world_seq: AtomicU32,
    world_sleeping: AtomicU32,
    _pad1: [u32; 14],
    // offset 192: the relay tap's bell
    tap_seq: AtomicU32,
    tap_sleeping: AtomicU32,
    _pad2: [u32; 14],
}

const _: () = assert!(std::mem::size_of::<Header>() == HEADER_BYTES);

/// A slot's first line.
#[repr(C)]
struct SlotCtl {
    /// Downlink frames published into the slot so far (frame k is in ring entry k mod D).
    down_head: AtomicU64,
    /// The slot's futex word: bumped by every frame's notification.
    down_seq: AtomicU32,
    /// Processes asleep on `down_seq` (a count: both ports' processes may sleep).
    down_sleepers: AtomicU32,
    /// A relay tap reads this slot: its frames also ring the tap's bell.
    relayed: AtomicU32,
    _pad: [u32; 11],
}

/// One port of a slot.
#[repr(C)]
struct PortCtl {
    /// `pid | nonce << 32` of the process that holds the port; 0: free.
    claim: AtomicU64,
    /// Next downlink frame this port's process reads.
    down_tail: AtomicU64,
    /// Uplinks this port's process wrote.
    up_head: AtomicU64,
    /// Uplinks of this port the world took.
    up_tail: AtomicU64,
    _pad: [u64; 4],
}

const _: () = assert!(std::mem::size_of::<SlotCtl>() == LINE);
const _: () = assert!(std::mem::size_of::<PortCtl>() == LINE);

/// Sizes and offsets of one run's table, computed the same way by the world (from the fleet's
/// QoS) and by every opener (from the header, then compared field by field).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Layout {
    pub n_agents: usize,
    pub max_heard: usize,
    pub down_depth: usize,
    pub up_depth: usize,
    pub ports: usize,
    pub page: usize,
    pub header_len: usize,
    pub slot_stride: usize,
    pub down_offset: usize,
    pub down_entry: usize,
    pub total: usize,
}

impl Layout {
    /// The layout for these sizes; `None` if it does not fit the address space.
    pub fn new(
        n_agents: usize,
        max_heard: usize,
        down_depth: usize,
        up_depth: usize,
        ports: usize,
        page: usize,
    ) -> Option<Layout> {
        let words = n_agents.div_ceil(64);
        let header_len = round_up(HEADER_BYTES.checked_add(words.checked_mul(16)?)?, page);
        let up_bytes = ports.checked_mul(up_depth)?.checked_mul(UP_ENTRY)?;
        let down_offset = round_up(LINE + ports * LINE + up_bytes, LINE);
        let down_entry = round_up(
            DOWN_HEARD.checked_add(max_heard.checked_mul(std::mem::size_of::<HeardWire>())?)?,
            LINE,
        );
        let slot_stride = round_up(
            down_offset.checked_add(down_depth.checked_mul(down_entry)?)?,
            page,
        );
        let total = header_len.checked_add(n_agents.checked_mul(slot_stride)?)?;
        // mapping lengths and offsets must fit an off_t
        if total > i64::MAX as usize / 2 {
            return None;
        }
        Some(Layout {
            n_agents,
            max_heard,
            down_depth,
            up_depth,
            ports,
            page,
            header_len,
            slot_stride,
            down_offset,
            down_entry,
            total,
        })
    }

    fn slot_offset(&self, agent: usize) -> usize {
        self.header_len + agent * self.slot_stride
    }

    /// Bytes of the table a fleet touches per slot in a typical run (control page and the first
    /// page of each downlink entry): what the file costs in memory, not its (sparse) size.
    pub fn touched_per_slot(&self) -> usize {
        round_up(self.down_offset, self.page) + self.down_depth * self.page
    }
}

/// A shared mapping of (part of) the table file. The descriptor is closed once mapped.
pub(crate) struct Mapping {
    ptr: *mut u8,
    len: usize,
}

// SAFETY: the mapping is plain shared memory; every access to shared words goes through
// atomics, and the rest is copied in and out with volatile accesses under the stamps.
unsafe impl Send for Mapping {}
// SAFETY: as above.
unsafe impl Sync for Mapping {}

impl Mapping {
    fn map(fd: &OwnedFd, len: usize, offset: usize) -> std::io::Result<Mapping> {
        // SAFETY: a fresh shared mapping of a file we hold open; the kernel checks the range.
        let ptr = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                fd.as_raw_fd(),
                offset as libc::off_t,
            )
        };
        if ptr == libc::MAP_FAILED {
            return Err(std::io::Error::last_os_error());
        }
        Ok(Mapping {
            ptr: ptr.cast(),
            len,
        })
    }

    /// A pointer to `T` at `offset`, checked to lie inside the mapping and to be aligned.
    fn at<T>(&self, offset: usize) -> *mut T {
        assert!(
            offset + std::mem::size_of::<T>() <= self.len
                && offset.is_multiple_of(std::mem::align_of::<T>()),
            "table offset {offset} outside the mapping of {} bytes",
            self.len
        );
        // SAFETY: in range (checked above).
        unsafe { self.ptr.add(offset).cast() }
    }
}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: unmapping exactly what `map` mapped; nothing borrows it past the owner.
        unsafe {
            libc::munmap(self.ptr.cast(), self.len);
        }
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> TransportError + '_ {
    move |source| TransportError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn open_file(path: &Path, create: bool) -> std::io::Result<OwnedFd> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes())
        .map_err(|_| std::io::Error::from(std::io::ErrorKind::InvalidInput))?;
    let flags = libc::O_RDWR
        | libc::O_CLOEXEC
        | if create {
            libc::O_CREAT | libc::O_EXCL
        } else {
            0
        };
    // SAFETY: a valid C path; the descriptor returned (or -1) is ours.
    let fd = unsafe { libc::open(c.as_ptr(), flags, 0o600 as libc::c_uint) };
    if fd < 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: fresh descriptor owned by nobody else.
    Ok(unsafe { OwnedFd::from_raw_fd(fd) })
}

fn file_len(fd: &OwnedFd) -> std::io::Result<u64> {
    // SAFETY: fstat fills the struct we pass.
    let mut st: libc::stat = unsafe { std::mem::zeroed() };
    // SAFETY: valid descriptor and struct.
    if unsafe { libc::fstat(fd.as_raw_fd(), &mut st) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(st.st_size as u64)
}

/// Whether process `pid` exists (a zombie still does, until it is reaped).
pub(crate) fn pid_alive(pid: u32) -> bool {
    if pid == 0 || pid > i32::MAX as u32 {
        return false;
    }
    // SAFETY: signal 0 only checks for existence.
    let r = unsafe { libc::kill(pid as libc::pid_t, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// The pid part of a claim.
pub(crate) fn claim_pid(claim: u64) -> u32 {
    claim as u32
}

/// A fresh claim for this process: its pid and a nonce that differs between claims (so a
/// reused pid is never taken for the process that held the port before).
fn new_claim() -> u64 {
    use std::sync::atomic::AtomicU64 as Counter;
    static COUNT: Counter = Counter::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    let pid = std::process::id();
    let mut x = nanos ^ (u64::from(pid) << 32) ^ COUNT.fetch_add(1, Ordering::Relaxed) << 17;
    // splitmix64
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^= x >> 31;
    let nonce = (x as u32).max(1);
    u64::from(pid) | u64::from(nonce) << 32
}

/// `FUTEX_WAIT` on a shared word: sleeps while `*word == expected`, at most `timeout`.
pub(crate) fn futex_wait(word: &AtomicU32, expected: u32, timeout: Duration) {
    let secs = timeout.as_secs().min(i64::MAX as u64 / 2);
    let ts = libc::timespec {
        tv_sec: secs as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: a futex wait on a valid, aligned u32 of a shared mapping with a valid timeout;
    // it only reads the word. EAGAIN (changed), ETIMEDOUT and EINTR all just return.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT,
            expected,
            &ts as *const libc::timespec,
            std::ptr::null::<u32>(),
            0u32,
        );
    }
}

/// `FUTEX_WAKE` of every sleeper on a shared word.
pub(crate) fn futex_wake(word: &AtomicU32) {
    // SAFETY: a futex wake on a valid, aligned u32; no memory is touched.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAKE,
            i32::MAX,
            std::ptr::null::<libc::timespec>(),
            std::ptr::null::<u32>(),
            0u32,
        );
    }
}

/// A bell: a futex word and the flag of its (one) sleeper.
#[derive(Clone, Copy)]
pub(crate) struct Bell<'a> {
    pub seq: &'a AtomicU32,
    pub sleeping: &'a AtomicU32,
}

impl Bell<'_> {
    /// Rings it: bumps the word; wakes the sleeper if there is one.
    pub fn ring(&self) {
        self.seq.fetch_add(1, Ordering::SeqCst);
        if self.sleeping.load(Ordering::SeqCst) != 0 {
            futex_wake(self.seq);
        }
    }

    /// Sleeps until rung or `timeout`, unless `ready` (checked after announcing the sleep)
    /// says there is work already. Returns whether it slept.
    pub fn sleep(&self, timeout: Duration, ready: impl Fn() -> bool) -> bool {
        let s = self.seq.load(Ordering::SeqCst);
        self.sleeping.store(1, Ordering::SeqCst);
        let slept = !ready();
        if slept {
            futex_wait(self.seq, s, timeout);
        }
        self.sleeping.store(0, Ordering::SeqCst);
        slept
    }
}

/// Rings the world's bell from any thread of the process (the world's [`crate::Doorbell`]).
#[derive(Clone)]
pub(crate) struct WorldRinger(Arc<Mapping>);

impl WorldRinger {
    pub fn ring(&self) {
        // SAFETY: the header mapping is kept alive by `self.0`.
        let h: &Header = unsafe { &*self.0.at::<Header>(0) };
        Bell {
            seq: &h.world_seq,
            sleeping: &h.world_sleeping,
        }
        .ring();
    }
}

/// The view of a table shared by both sides: the header and a way to reach a slot.
pub(crate) struct TableView {
    lay: Layout,
    header: Arc<Mapping>,
    /// The whole table (the world, a relay), or only one slot (an agent): `(first slot,
    /// mapping)`.
    slots: Arc<Mapping>,
    first: usize,
    count: usize,
    /// `slots` maps only slot `first`, at its offset 0.
    slot_only: bool,
    path: PathBuf,
}

/// One slot of a table.
#[derive(Clone, Copy)]
pub(crate) struct Slot<'a> {
    lay: &'a Layout,
    map: &'a Mapping,
    offset: usize,
}

impl TableView {
    /// Creates the table of a fleet (the world's side; `path` must not exist) and maps it
    /// whole. The header is written and the state set to ready before it returns.
    pub fn create(path: &Path, lay: Layout, world_pid: u32, wire: u64) -> Result<TableView> {
        let fd = open_file(path, true).map_err(io_err(path))?;
        // SAFETY: ftruncate on our descriptor; the file reads as zeros (sparse on tmpfs).
        if unsafe { libc::ftruncate(fd.as_raw_fd(), lay.total as libc::off_t) } != 0 {
            let e = std::io::Error::last_os_error();
            let _ = std::fs::remove_file(path);
            return Err(io_err(path)(e));
        }
        let map = match Mapping::map(&fd, lay.total, 0) {
            Ok(m) => Arc::new(m),
            Err(e) => {
                let _ = std::fs::remove_file(path);
                return Err(io_err(path)(e));
            }
        };
        drop(fd);
        let h: *mut Header = map.at(0);
        // SAFETY: the header lies in the mapping (checked by `at`); nobody else writes it
        // before the state says ready.
        unsafe {
            (*h).magic = MAGIC;
            (*h).version = VERSION;
            (*h).n_agents = lay.n_agents as u64;
            (*h).max_heard = lay.max_heard as u64;
            (*h).down_depth = lay.down_depth as u64;
            (*h).up_depth = lay.up_depth as u64;
            (*h).ports = lay.ports as u64;
            (*h).page = lay.page as u64;
            (*h).header_len = lay.header_len as u64;
            (*h).slot_stride = lay.slot_stride as u64;
            (*h).down_offset = lay.down_offset as u64;
            (*h).down_entry = lay.down_entry as u64;
            (*h).total = lay.total as u64;
            (*h).world_pid = u64::from(world_pid);
            (*h).wire = wire;
            (*h).state.store(STATE_READY, Ordering::Release);
        }
        Ok(TableView {
            lay,
            header: map.clone(),
            slots: map,
            first: 0,
            count: lay.n_agents,
            slot_only: false,
            path: path.to_path_buf(),
        })
    }

    /// Opens an existing table: `Ok(None)` while it does not exist or is not ready yet (the
    /// caller retries), an error if it is not a table of this build or the run is over.
    /// `only` maps just that slot (an agent); `None` maps them all (a relay tap).
    pub fn open(path: &Path, wire: u64, only: Option<usize>) -> Result<Option<TableView>> {
        Self::open_impl(path, Some(wire), only)
    }

    /// Opens a table whole to look at who holds it, whatever its state and the build that
    /// wrote it (a clean-up after a crash): `None` if there is none or it cannot be read.
    pub fn open_for_survey(path: &Path) -> Option<TableView> {
        Self::open_impl(path, None, None).ok().flatten()
    }

    fn open_impl(path: &Path, wire: Option<u64>, only: Option<usize>) -> Result<Option<TableView>> {
        let survey = wire.is_none();
        let fd = match open_file(path, false) {
            Ok(fd) => fd,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(io_err(path)(e)),
        };
        let len = file_len(&fd).map_err(io_err(path))? as usize;
        if len < HEADER_BYTES {
            return Ok(None); // being created
        }
        let first = Mapping::map(&fd, HEADER_BYTES, 0).map_err(io_err(path))?;
        let h: &Header = {
            // SAFETY: in range; read through the reference while `first` lives.
            unsafe { &*first.at::<Header>(0) }
        };
        match h.state.load(Ordering::Acquire) {
            STATE_BUILDING => return Ok(None),
            STATE_READY => {}
            _ if survey => {}
            _ => {
                return Err(TransportError::WorldNotFound {
                    run: path.display().to_string(),
                    waited_ms: 0,
                    detail: "the world has ended the run".into(),
                })
            }
        }
        let bad = |what: String| TransportError::TableMismatch {
            path: path.display().to_string(),
            detail: what,
        };
        if h.magic != MAGIC || h.version != VERSION {
            return Err(bad(format!(
                "not a fleet table of version {VERSION} (magic {:#x}, version {})",
                h.magic, h.version
            )));
        }
        if let Some(wire) = wire.filter(|&w| w != h.wire) {
            return Err(bad(format!(
                "written by a build with other wire types (fingerprint {:#x}, this build {wire:#x})",
                h.wire
            )));
        }
        let page = page_size();
        let lay = Layout::new(
            h.n_agents as usize,
            h.max_heard as usize,
            h.down_depth as usize,
            h.up_depth as usize,
            h.ports as usize,
            h.page as usize,
        )
        .ok_or_else(|| bad("its sizes overflow".into()))?;
        let stored = (
            h.header_len as usize,
            h.slot_stride as usize,
            h.down_offset as usize,
            h.down_entry as usize,
            h.total as usize,
        );
        let ours = (
            lay.header_len,
            lay.slot_stride,
            lay.down_offset,
            lay.down_entry,
            lay.total,
        );
        if stored != ours || !lay.page.is_multiple_of(page) || len < lay.total {
            return Err(bad(format!(
                "its layout {stored:?} (file of {len} bytes) is not this build's {ours:?}"
            )));
        }
        drop(first);
        let header = Arc::new(Mapping::map(&fd, lay.header_len, 0).map_err(io_err(path))?);
        let (slots, first, count) = match only {
            Some(agent) => {
                if agent >= lay.n_agents {
                    return Err(TransportError::NoSuchAgent {
                        agent,
                        n_agents: lay.n_agents,
                    });
                }
                let m = Mapping::map(&fd, lay.slot_stride, lay.slot_offset(agent))
                    .map_err(io_err(path))?;
                (Arc::new(m), agent, 1)
            }
            None => (
                Arc::new(Mapping::map(&fd, lay.total, 0).map_err(io_err(path))?),
                0,
                lay.n_agents,
            ),
        };
        Ok(Some(TableView {
            lay,
            header,
            slots,
            first,
            count,
            slot_only: only.is_some(),
            path: path.to_path_buf(),
        }))
    }

    fn header(&self) -> &Header {
        // SAFETY: the header is in range of its mapping, which lives as long as `self`.
        unsafe { &*self.header.at::<Header>(0) }
    }

    pub fn layout(&self) -> &Layout {
        &self.lay
    }

    #[cfg(test)]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The world's pid as written in the header.
    pub fn world_pid(&self) -> u32 {
        self.header().world_pid as u32
    }

    pub fn state(&self) -> u32 {
        self.header().state.load(Ordering::Acquire)
    }

    pub fn set_state(&self, state: u32) {
        self.header().state.store(state, Ordering::Release);
    }

    /// The world's bell (every `notify_world` rings it).
    pub fn world_bell(&self) -> Bell<'_> {
        let h = self.header();
        Bell {
            seq: &h.world_seq,
            sleeping: &h.world_sleeping,
        }
    }

    /// A handle that rings the world's bell from another thread.
    pub fn world_ringer(&self) -> WorldRinger {
        WorldRinger(self.header.clone())
    }

    /// The relay tap's bell (frames for relayed slots ring it).
    pub fn tap_bell(&self) -> Bell<'_> {
        let h = self.header();
        Bell {
            seq: &h.tap_seq,
            sleeping: &h.tap_sleeping,
        }
    }

    fn bitmap(&self, which: usize) -> &[AtomicU64] {
        let words = self.lay.n_agents.div_ceil(64);
        let p: *mut AtomicU64 = self.header.at(HEADER_BYTES + which * words * 8);
        // bounds: `at` checked the first word; the layout reserved 2 × words words
        assert!(HEADER_BYTES + (which + 1) * words * 8 <= self.header.len);
        // SAFETY: `words` atomics inside the header mapping, which outlives the borrow.
        unsafe { std::slice::from_raw_parts(p, words) }
    }

    /// Marks `agent` in the `answered` (0) or `relayed` (1) bitmap.
    pub fn mark(&self, which: usize, agent: usize) {
        if let Some(w) = self.bitmap(which).get(agent / 64) {
            w.fetch_or(1 << (agent % 64), Ordering::SeqCst);
        }
    }

    /// Whether any bit of the bitmap is set.
    pub fn any_marked(&self, which: usize) -> bool {
        self.bitmap(which)
            .iter()
            .any(|w| w.load(Ordering::SeqCst) != 0)
    }

    /// Takes (clears) every bit of the bitmap; the agents go to `out` in index order.
    pub fn take_marked(&self, which: usize, out: &mut Vec<usize>) -> usize {
        let n = self.lay.n_agents;
        let before = out.len();
        for (k, w) in self.bitmap(which).iter().enumerate() {
            if w.load(Ordering::Relaxed) == 0 {
                continue;
            }
            let mut bits = w.swap(0, Ordering::SeqCst);
            while bits != 0 {
                let b = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let agent = k * 64 + b;
                if agent < n {
                    out.push(agent);
                }
            }
        }
        out.len() - before
    }

    /// Slot `agent`, if this view maps it.
    pub fn slot(&self, agent: usize) -> Option<Slot<'_>> {
        if agent < self.first || agent >= self.first + self.count {
            return None;
        }
        let offset = if self.slot_only {
            0
        } else {
            self.lay.slot_offset(agent)
        };
        Some(Slot {
            lay: &self.lay,
            map: &self.slots,
            offset,
        })
    }

    /// Removes the table's file (the mapping stays valid for whoever has it).
    pub fn unlink(&self) -> bool {
        match std::fs::remove_file(&self.path) {
            Ok(()) => true,
            Err(e) => e.kind() == std::io::ErrorKind::NotFound,
        }
    }
}

/// What reading one downlink frame gave.
pub(crate) enum Down {
    /// Nothing new.
    Empty,
    /// A frame (copied out); the frames overwritten before it unread show as a gap in the
    /// headers' sequence numbers.
    Frame,
}

impl<'a> Slot<'a> {
    fn ctl(&self) -> &'a SlotCtl {
        // SAFETY: the control line is the slot's first bytes, inside the mapping.
        unsafe { &*self.map.at::<SlotCtl>(self.offset) }
    }

    fn port(&self, p: usize) -> &'a PortCtl {
        assert!(p < self.lay.ports, "port {p} of {}", self.lay.ports);
        // SAFETY: ports follow the control line, inside the slot (layout).
        unsafe { &*self.map.at::<PortCtl>(self.offset + LINE + p * LINE) }
    }

    fn up_entry(&self, p: usize, k: u64) -> *mut u8 {
        let i = p * self.lay.up_depth + (k % self.lay.up_depth as u64) as usize;
        self.map
            .at::<u64>(self.offset + LINE + self.lay.ports * LINE + i * UP_ENTRY)
            .cast()
    }

    fn down_entry(&self, k: u64) -> *mut u8 {
        let i = (k % self.lay.down_depth as u64) as usize;
        let off = self.offset + self.lay.down_offset + i * self.lay.down_entry;
        // the whole entry must be mapped: checked on its last record's end
        assert!(off + self.lay.down_entry <= self.map.len);
        self.map.at::<u64>(off).cast()
    }

    /// The ports of the slot.
    pub fn ports(&self) -> usize {
        self.lay.ports
    }

    /// The claim on port `p` (0: free).
    pub fn claim(&self, p: usize) -> u64 {
        self.port(p).claim.load(Ordering::Acquire)
    }

    /// Claims a port for this process: a free one, or one whose process is gone. Its reader
    /// starts at the next frame. Returns `(port, claim)`.
    pub fn claim_port(&self) -> Option<(usize, u64)> {
        let mine = new_claim();
        for pass in 0..2 {
            for p in 0..self.lay.ports {
                let port = self.port(p);
                let c = port.claim.load(Ordering::Acquire);
                let free = c == 0 || (pass == 1 && !pid_alive(claim_pid(c)));
                if free
                    && port
                        .claim
                        .compare_exchange(c, mine, Ordering::AcqRel, Ordering::Acquire)
                        .is_ok()
                {
                    port.down_tail.store(
                        self.ctl().down_head.load(Ordering::Acquire),
                        Ordering::Release,
                    );
                    return Some((p, mine));
                }
            }
        }
        None
    }

    /// Gives port `p` back if `claim` still holds it.
    pub fn release_port(&self, p: usize, claim: u64) -> bool {
        self.port(p)
            .claim
            .compare_exchange(claim, 0, Ordering::AcqRel, Ordering::Acquire)
            .is_ok()
    }

    pub fn set_relayed(&self, on: bool) {
        self.ctl().relayed.store(u32::from(on), Ordering::SeqCst);
    }

    pub fn relayed(&self) -> bool {
        self.ctl().relayed.load(Ordering::Relaxed) != 0
    }

    /// Writes the next downlink frame: the header (its counts set here) and the heard records
    /// `heard(k)` for `k < n`. With `room_of` a port, the frame is dropped (false) when that
    /// port's reader has `D` frames unread: the ring never overwrites what the delivery port
    /// has not read. Without one it is written as long as some port is claimed.
    pub fn publish(
        &self,
        header: &DownlinkHeader,
        n: usize,
        heard: impl Fn(usize) -> HeardWire,
        room_of: Option<usize>,
    ) -> bool {
        let ctl = self.ctl();
        let k = ctl.down_head.load(Ordering::Relaxed);
        let depth = self.lay.down_depth as u64;
        match room_of {
            Some(p) => {
                let tail = self.port(p).down_tail.load(Ordering::Acquire);
                if k.saturating_sub(tail) >= depth {
                    return false;
                }
            }
            None => {
                if (0..self.lay.ports).all(|p| self.claim(p) == 0) {
                    return false;
                }
            }
        }
        let n = n.min(self.lay.max_heard);
        let e = self.down_entry(k);
        // SAFETY: the entry lies in the mapping (down_entry checks its whole extent), the
        // stamp is its first aligned u64, the header follows at 16 and the records at
        // DOWN_HEARD; n <= max_heard records fit the entry (layout).
        unsafe {
            let stamp = &*e.cast::<AtomicU64>();
            stamp.store(2 * k + 1, Ordering::Relaxed);
            fence(Ordering::Release);
            std::ptr::write_volatile(e.add(8).cast::<u64>(), n as u64);
            std::ptr::write_volatile(e.add(16).cast::<DownlinkHeader>(), *header);
            let recs = e.add(DOWN_HEARD).cast::<HeardWire>();
            for i in 0..n {
                std::ptr::write_volatile(recs.add(i), heard(i));
            }
            stamp.store(2 * k + 2, Ordering::Release);
        }
        ctl.down_head.store(k + 1, Ordering::SeqCst);
        true
    }

    /// Wakes the slot's sleepers (after [`Slot::publish`]). Returns whether the tap's bell
    /// must ring too (a relayed slot).
    pub fn notify(&self) -> bool {
        let ctl = self.ctl();
        ctl.down_seq.fetch_add(1, Ordering::SeqCst);
        if ctl.down_sleepers.load(Ordering::SeqCst) != 0 {
            futex_wake(&ctl.down_seq);
        }
        self.relayed()
    }

    /// Whether port `p` has a frame to read.
    pub fn has_frame(&self, p: usize) -> bool {
        self.ctl().down_head.load(Ordering::SeqCst) > self.port(p).down_tail.load(Ordering::Relaxed)
    }

    /// Reads port `p`'s next frame: `take(header, records)` gets a copy (and may be called
    /// again for a later frame if this one was overwritten while it was read).
    pub fn read_frame(
        &self,
        p: usize,
        mut take: impl FnMut(&DownlinkHeader, &[HeardWire]),
        scratch: &mut Vec<HeardWire>,
    ) -> Down {
        let port = self.port(p);
        let ctl = self.ctl();
        let depth = self.lay.down_depth as u64;
        loop {
            let head = ctl.down_head.load(Ordering::Acquire);
            let mut t = port.down_tail.load(Ordering::Relaxed);
            if t >= head {
                if t > head {
                    // a reader ahead of the writer: the slot was reset; start from now
                    port.down_tail.store(head, Ordering::Release);
                }
                return Down::Empty;
            }
            if head - t > depth {
                t = head - depth;
            }
            let e = self.down_entry(t);
            // SAFETY: as in `publish`; every read is a volatile copy, checked against the
            // stamp afterwards (a torn copy is discarded).
            let (ok, header) = unsafe {
                let stamp = &*e.cast::<AtomicU64>();
                let s1 = stamp.load(Ordering::Acquire);
                let n = (std::ptr::read_volatile(e.add(8).cast::<u64>()) as usize)
                    .min(self.lay.max_heard);
                let header = std::ptr::read_volatile(e.add(16).cast::<DownlinkHeader>());
                let recs = e.add(DOWN_HEARD).cast::<HeardWire>();
                scratch.clear();
                scratch.extend((0..n).map(|i| std::ptr::read_volatile(recs.add(i))));
                fence(Ordering::Acquire);
                let s2 = stamp.load(Ordering::Relaxed);
                (s1 == 2 * t + 2 && s2 == s1, header)
            };
            port.down_tail.store(t + 1, Ordering::Release);
            if ok {
                take(&header, scratch);
                return Down::Frame;
            }
        }
    }

    /// Sleeps until a frame for port `p` is published and notified, or `timeout`.
    pub fn sleep_for_frame(&self, p: usize, timeout: Duration) {
        let ctl = self.ctl();
        let s = ctl.down_seq.load(Ordering::SeqCst);
        ctl.down_sleepers.fetch_add(1, Ordering::SeqCst);
        if !self.has_frame(p) {
            futex_wait(&ctl.down_seq, s, timeout);
        }
        ctl.down_sleepers.fetch_sub(1, Ordering::SeqCst);
    }

    /// Writes an uplink into port `p` tagged with `claim`; false if its ring is full.
    pub fn write_uplink(&self, p: usize, claim: u64, frame: &UplinkFrame) -> bool {
        let port = self.port(p);
        let k = port.up_head.load(Ordering::Relaxed);
        let tail = port.up_tail.load(Ordering::Acquire);
        if k.saturating_sub(tail) >= self.lay.up_depth as u64 {
            return false;
        }
        let e = self.up_entry(p, k);
        // SAFETY: the entry lies in the slot (layout: UP_ENTRY bytes, aligned to a line):
        // stamp, claim, then the frame at 16.
        unsafe {
            let stamp = &*e.cast::<AtomicU64>();
            stamp.store(2 * k + 1, Ordering::Relaxed);
            fence(Ordering::Release);
            (*e.add(8).cast::<AtomicU64>()).store(claim, Ordering::Relaxed);
            std::ptr::write_volatile(e.add(16).cast::<UplinkFrame>(), *frame);
            stamp.store(2 * k + 2, Ordering::Release);
        }
        port.up_head.store(k + 1, Ordering::SeqCst);
        true
    }

    /// Whether some port has an uplink the world has not taken.
    pub fn has_uplink(&self) -> bool {
        (0..self.lay.ports).any(|p| {
            let port = self.port(p);
            port.up_head.load(Ordering::Acquire) > port.up_tail.load(Ordering::Relaxed)
        })
    }

    /// Takes port `p`'s oldest unread uplink: `(writer's claim, frame, lost before it)`.
    pub fn read_uplink(&self, p: usize) -> Option<(u64, UplinkFrame, u64)> {
        let port = self.port(p);
        let depth = self.lay.up_depth as u64;
        let mut lost = 0;
        loop {
            let head = port.up_head.load(Ordering::Acquire);
            let mut t = port.up_tail.load(Ordering::Relaxed);
            if t >= head {
                if t > head {
                    port.up_tail.store(head, Ordering::Release);
                }
                return None;
            }
            if head - t > depth {
                // only a writer that ignores the ring's tail gets here
                lost += head - t - depth;
                t = head - depth;
            }
            let e = self.up_entry(p, t);
            // SAFETY: as in `write_uplink`; volatile copies checked against the stamp.
            let (ok, claim, frame) = unsafe {
                let stamp = &*e.cast::<AtomicU64>();
                let s1 = stamp.load(Ordering::Acquire);
                let claim = (*e.add(8).cast::<AtomicU64>()).load(Ordering::Relaxed);
                let frame = std::ptr::read_volatile(e.add(16).cast::<UplinkFrame>());
                fence(Ordering::Acquire);
                let s2 = stamp.load(Ordering::Relaxed);
                (s1 == 2 * t + 2 && s2 == s1, claim, frame)
            };
            port.up_tail.store(t + 1, Ordering::Release);
            if ok {
                return Some((claim, frame, lost));
            }
            lost += 1;
        }
    }
}

/// A bell that other code can `poll(2)`: a thread sleeps on the bell's futex word and makes
/// an eventfd readable whenever it is rung (for the relay's loops, which also wait on the
/// network). The eventfd is drained by [`FdBell::take`].
pub(crate) struct FdBell {
    efd: Arc<OwnedFd>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    view: Arc<Mapping>,
    which: usize,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FdBell {
    /// A bridge for the world's (`which` = 0) or the tap's (1) bell of `table`.
    pub fn new(table: &TableView, which: usize) -> std::io::Result<FdBell> {
        // SAFETY: eventfd returns a fresh descriptor (or -1), owned from here on.
        let fd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: fresh descriptor nobody else owns.
        let efd = Arc::new(unsafe { OwnedFd::from_raw_fd(fd) });
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let view = table.header.clone();
        let (e, s, v) = (efd.clone(), stop.clone(), view.clone());
        let thread = std::thread::Builder::new()
            .name("table-bell".into())
            .spawn(move || {
                let h: &Header = {
                    // SAFETY: the header mapping is kept alive by `v` for the thread's life.
                    unsafe { &*v.at::<Header>(0) }
                };
                let bell = if which == 0 {
                    Bell {
                        seq: &h.world_seq,
                        sleeping: &h.world_sleeping,
                    }
                } else {
                    Bell {
                        seq: &h.tap_seq,
                        sleeping: &h.tap_sleeping,
                    }
                };
                let mut last = bell.seq.load(Ordering::SeqCst);
                while !s.load(Ordering::SeqCst) {
                    bell.sleep(Duration::from_millis(100), || {
                        bell.seq.load(Ordering::SeqCst) != last
                    });
                    let now = bell.seq.load(Ordering::SeqCst);
                    if now != last {
                        last = now;
                        let one: u64 = 1;
                        // SAFETY: an 8-byte write to our own eventfd.
                        unsafe {
                            libc::write(e.as_raw_fd(), (&one as *const u64).cast(), 8);
                        }
                    }
                }
            })?;
        Ok(FdBell {
            efd,
            stop,
            view,
            which,
            thread: Some(thread),
        })
    }

    pub fn fd(&self) -> std::os::fd::RawFd {
        self.efd.as_raw_fd()
    }

    /// Whether it rang since the last call.
    pub fn take(&self) -> bool {
        let mut v: u64 = 0;
        // SAFETY: reading 8 bytes into a valid u64 from our own non-blocking eventfd.
        let n = unsafe { libc::read(self.efd.as_raw_fd(), (&mut v as *mut u64).cast(), 8) };
        n == 8 && v > 0
    }
}

impl Drop for FdBell {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        // SAFETY: the header mapping is alive (held by `self.view`).
        let h: &Header = unsafe { &*self.view.at::<Header>(0) };
        let word = if self.which == 0 {
            &h.world_seq
        } else {
            &h.tap_seq
        };
        word.fetch_add(1, Ordering::SeqCst);
        futex_wake(word);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{phase, BeaconWire};

    fn table(n: usize, max_heard: usize) -> (tempdir::Dir, TableView) {
        let dir = tempdir::Dir::new();
        let lay = Layout::new(n, max_heard, 2, 4, 2, page_size()).unwrap();
        let t = TableView::create(&dir.0.join(TABLE_FILE), lay, std::process::id(), 7).unwrap();
        (dir, t)
    }

    mod tempdir {
        pub struct Dir(pub std::path::PathBuf);
        impl Dir {
            pub fn new() -> Dir {
                let p = std::env::temp_dir().join(format!(
                    "swarm-table-test-{}-{:?}",
                    std::process::id(),
                    std::thread::current().id()
                ));
                let _ = std::fs::remove_dir_all(&p);
                std::fs::create_dir_all(&p).unwrap();
                Dir(p)
            }
        }
        impl Drop for Dir {
            fn drop(&mut self) {
                let _ = std::fs::remove_dir_all(&self.0);
            }
        }
    }

    #[test]
    fn a_frame_goes_through_a_slot_and_a_full_ring_drops_the_new_one() {
        let (_d, world) = table(3, 4);
        let agent = TableView::open(world.path(), 7, Some(2)).unwrap().unwrap();
        let a = agent.slot(2).unwrap();
        let (p, claim) = a.claim_port().unwrap();
        let w = world.slot(2).unwrap();
        let b = HeardWire::beacon(&BeaconWire::default());
        let mut h = DownlinkHeader::new(5, phase::FORAGER_ACT);
        for k in 0..2 {
            h.seq = k;
            assert!(w.publish(&h, 2, |_| b, Some(p)));
        }
        h.seq = 2;
        assert!(
            !w.publish(&h, 2, |_| b, Some(p)),
            "a full ring takes no more"
        );
        let mut scratch = Vec::new();
        let mut got = Vec::new();
        while let Down::Frame = a.read_frame(p, |h, r| got.push((h.seq, r.len())), &mut scratch) {}
        assert_eq!(got, vec![(0, 2), (1, 2)]);
        // uplinks: tagged with the claim, a full ring refuses
        let up = UplinkFrame::new(5, phase::FORAGER_ACT, 0);
        for _ in 0..4 {
            assert!(a.write_uplink(p, claim, &up));
        }
        assert!(!a.write_uplink(p, claim, &up));
        let (c, f, lost) = w.read_uplink(p).unwrap();
        assert_eq!((c, f.run_step, lost), (claim, 5, 0));
        assert!(a.release_port(p, claim));
        assert_eq!(w.claim(p), 0);
    }

    #[test]
    fn a_reader_that_fell_behind_skips_the_overwritten_frames() {
        let (_d, world) = table(1, 1);
        let s = world.slot(0).unwrap();
        let (p, _) = s.claim_port().unwrap();
        let (q, _) = s.claim_port().unwrap();
        assert_ne!(p, q);
        let mut h = DownlinkHeader::new(1, phase::FORAGER_ACT);
        let mut scratch = Vec::new();
        // the delivery port is q: p lags behind and loses the overwritten frames
        for k in 0..5 {
            h.seq = k;
            assert!(s.publish(&h, 0, |_| HeardWire::default(), Some(q)));
            let mut seq = None;
            assert!(matches!(
                s.read_frame(q, |h, _| seq = Some(h.seq), &mut scratch),
                Down::Frame
            ));
            assert_eq!(seq, Some(k));
        }
        let mut seq = None;
        assert!(matches!(
            s.read_frame(p, |h, _| seq = Some(h.seq), &mut scratch),
            Down::Frame
        ));
        assert_eq!(seq, Some(3), "the oldest frame still in the ring of two");
        assert!(
            s.claim_port().is_none(),
            "both ports are held by a live process"
        );
    }

    #[test]
    fn bitmaps_give_each_marked_agent_once() {
        let (_d, t) = table(130, 1);
        for a in [129, 0, 64, 0] {
            t.mark(0, a);
        }
        let mut out = Vec::new();
        assert_eq!(t.take_marked(0, &mut out), 3);
        assert_eq!(out, vec![0, 64, 129]);
        assert!(!t.any_marked(0));
    }

    #[test]
    fn a_slot_view_maps_only_its_slot_and_refuses_others() {
        let (_d, world) = table(4, 2);
        let one = TableView::open(world.path(), 7, Some(1)).unwrap().unwrap();
        assert!(one.slot(1).is_some());
        assert!(one.slot(0).is_none() && one.slot(2).is_none());
        assert!(matches!(
            TableView::open(world.path(), 8, Some(1)),
            Err(TransportError::TableMismatch { .. })
        ));
        assert!(matches!(
            TableView::open(world.path(), 7, Some(4)),
            Err(TransportError::NoSuchAgent { .. })
        ));
    }
}
