//! The daemon's agent processes of one run (`crate::daemon`'s run thread owns them): spawned
//! with their credential handed over a pipe, reaped as soon as they end (SIGCHLD rings the
//! run's [`ChildBell`]), and the process actions of [`crate::far`] done to them.

use crate::far::{ActAnswer, AgentAct, AgentReply, Ended};
use anyhow::{Context, Result};
use std::io::Write;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicI32, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::time::{Duration, Instant};
use swarm_ipc::{RunId, TransportOptions};

/// A pipe whose write end is close-on-exec (only the child gets the read end).
pub(crate) fn handover_pipe() -> Result<(OwnedFd, std::fs::File)> {
    let mut fds = [0; 2];
    // SAFETY: pipe2 fills two descriptors we then own.
    if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) } != 0 {
        return Err(std::io::Error::last_os_error()).context("creating a hand-over pipe");
    }
    // SAFETY: both descriptors are fresh and owned by nobody else.
    Ok(unsafe {
        (
            OwnedFd::from_raw_fd(fds[0]),
            std::fs::File::from_raw_fd(fds[1]),
        )
    })
}

struct Agent {
    slot: usize,
    generation: u32,
    child: Child,
    pipe: Option<std::fs::File>,
}

impl Agent {
    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn ended(&self, status: std::process::ExitStatus) -> Ended {
        Ended {
            slot: self.slot,
            generation: self.generation,
            pid: self.pid(),
            status: status.to_string(),
            told_to_stop: told_to_stop(&status),
        }
    }

    fn signal(&self, sig: libc::c_int) {
        // SAFETY: signalling our own unreaped child (its pid cannot be reused).
        unsafe {
            libc::kill(self.pid() as libc::pid_t, sig);
        }
    }

    /// SIGKILL and reap.
    fn kill(mut self) -> Ended {
        let _ = self.child.kill();
        match self.child.wait() {
            Ok(st) => self.ended(st),
            Err(e) => Ended {
                slot: self.slot,
                generation: self.generation,
                pid: self.pid(),
                status: format!("not reaped: {e}"),
                told_to_stop: false,
            },
        }
    }
}

/// Whether an agent's exit status says it stopped because it was told to: success (the
/// run's end), or SIGINT/SIGTERM (as the orchestrator's log has it for local agents).
fn told_to_stop(status: &std::process::ExitStatus) -> bool {
    use std::os::unix::process::ExitStatusExt;
    status.success() || matches!(status.signal(), Some(libc::SIGINT | libc::SIGTERM))
}

/// How the agents of one run are started.
pub(crate) struct Launch {
    /// The `swarm-agent` binary.
    pub bin: PathBuf,
    /// The host's local run id.
    pub local: RunId,
    /// The agents' setup file.
    pub setup: PathBuf,
    /// The daemon's transport options.
    pub opts: TransportOptions,
    /// `Some(speed)`: `--clock realtime --speed speed`.
    pub realtime: Option<f64>,
}

/// The live (unreaped) agent processes of a run on this host.
pub(crate) struct Agents {
    launch: Launch,
    /// The run's slots on this host.
    slots: Vec<usize>,
    live: Vec<Agent>,
}

impl Agents {
    pub fn new(launch: Launch, slots: &[usize]) -> Agents {
        Agents {
            launch,
            slots: slots.to_vec(),
            live: Vec::new(),
        }
    }

    /// Spawns generation `generation` of `slot` (it waits for its credential on stdin).
    pub fn spawn(&mut self, slot: usize, generation: u32) -> Result<u32> {
        let l = &self.launch;
        let (r, w) = handover_pipe()?;
        let mut cmd = Command::new(&l.bin);
        cmd.args(["--run", l.local.as_str(), "--id", &slot.to_string()])
            .args(["--world-pid", &std::process::id().to_string()])
            .arg("--config")
            .arg(&l.setup)
            .arg("--iox-root")
            .arg(&l.opts.root_base)
            .args(["--secret-fd", "0"]);
        if let Some(speed) = l.realtime {
            cmd.args(["--clock", "realtime", "--speed", &speed.to_string()]);
        }
        let child = cmd
            .stdin(Stdio::from(r))
            .spawn()
            .with_context(|| format!("spawning agent {slot}"))?;
        let pid = child.id();
        self.live.push(Agent {
            slot,
            generation,
            child,
            pipe: Some(w),
        });
        Ok(pid)
    }

    /// `(slot, pid)` of every live process.
    pub fn pids(&self) -> Vec<(usize, u32)> {
        self.live.iter().map(|a| (a.slot, a.pid())).collect()
    }

    /// How many processes live.
    pub fn len(&self) -> usize {
        self.live.len()
    }

    /// Whether none lives.
    pub fn is_empty(&self) -> bool {
        self.live.is_empty()
    }

    /// Hands each `(slot, credential line)` to the slot's live process.
    pub fn hand_credentials(&mut self, lines: Vec<(usize, String)>) {
        for (slot, line) in lines {
            let Some(a) = self.live.iter_mut().rev().find(|a| a.slot == slot) else {
                tracing::warn!(slot, "a credential for a slot with no process here");
                continue;
            };
            if let Some(p) = a.pipe.as_mut() {
                if let Err(e) = writeln!(p, "{line}") {
                    tracing::warn!(slot, error = %e, "handing a credential over failed");
                }
            }
        }
    }

    /// Reaps every process that ended: what each was and how it ended.
    pub fn reap(&mut self) -> Vec<Ended> {
        let mut ended = Vec::new();
        self.live.retain_mut(|a| match a.child.try_wait() {
            Ok(None) => true,
            Ok(Some(st)) => {
                ended.push(a.ended(st));
                false
            }
            Err(e) => {
                tracing::warn!(slot = a.slot, error = %e, "waiting for an agent failed");
                true
            }
        });
        ended
    }

    fn take(&mut self, slot: usize) -> Option<Agent> {
        let k = self.live.iter().rposition(|a| a.slot == slot)?;
        Some(self.live.remove(k))
    }

    /// Does `acts` in order: `(slot, what)` each, its answer each. The old processes of the
    /// respawns among them are killed and reaped first, and the ports of dead processes freed
    /// once for all (a fresh process would take such a port by itself: the sweep reports who
    /// died
    /// "Respawning into a slot").
    pub fn act_all(&mut self, acts: &[(usize, AgentAct)]) -> Vec<ActAnswer> {
        let mut old: Vec<(usize, Option<Ended>)> = Vec::new();
        for &(slot, act) in acts {
            if matches!(act, AgentAct::Respawn { .. }) && self.slots.contains(&slot) {
                let k = self.take(slot).map(Agent::kill);
                old.push((slot, k));
            }
        }
        if !old.is_empty() {
            self.cleanup_dead_nodes();
        }
        acts.iter()
            .map(|&(slot, act)| self.act(slot, act, &mut old))
            .collect()
    }

    /// Frees the ports of the local run's ended processes (killed agents').
    fn cleanup_dead_nodes(&self) {
        let t0 = Instant::now();
        match swarm_ipc::domain::cleanup_dead_nodes_of_run(&self.launch.local, &self.launch.opts) {
            Ok(r) => tracing::debug!(
                dead = r.dead,
                cleaned = r.cleaned,
                ms = t0.elapsed().as_millis() as u64,
                "dead nodes cleaned before respawns"
            ),
            Err(e) => tracing::warn!(error = %e, "dead-node clean-up before respawns failed"),
        }
    }

    /// Does `act` to `slot`'s process (a respawn's old process is in `old` already).
    fn act(
        &mut self,
        slot: usize,
        act: AgentAct,
        old: &mut Vec<(usize, Option<Ended>)>,
    ) -> ActAnswer {
        if !self.slots.contains(&slot) {
            return Err(format!(
                "slot {slot} is not run here (slots {:?})",
                self.slots
            ));
        }
        Ok(match act {
            AgentAct::Signal(sig) => {
                let a = self.live.iter().rev().find(|a| a.slot == slot);
                if let Some(a) = a {
                    a.signal(sig.number());
                }
                AgentReply::Signalled(a.is_some())
            }
            AgentAct::Kill => AgentReply::Killed(self.take(slot).map(Agent::kill)),
            AgentAct::Respawn { generation } => {
                let killed = match old.iter().position(|(s, _)| *s == slot) {
                    Some(k) => old.remove(k).1,
                    // a second respawn of the slot in one request: the first's process
                    None => {
                        let k = self.take(slot).map(Agent::kill);
                        if k.is_some() {
                            self.cleanup_dead_nodes();
                        }
                        k
                    }
                };
                let pid = self.spawn(slot, generation).map_err(|e| format!("{e:#}"))?;
                tracing::info!(slot, generation, pid, "agent respawned");
                AgentReply::Respawned { killed, pid }
            }
        })
    }

    /// SIGCONT to every live process (a paused one then reads its shutdown frame).
    pub fn resume_all(&self) {
        for a in &self.live {
            a.signal(libc::SIGCONT);
        }
    }

    /// SIGTERM (and SIGCONT) to every live process, SIGKILL after `grace`; reaps all.
    pub fn stop_all(&mut self, grace: Duration) {
        for a in self.live.iter_mut() {
            a.pipe = None; // end of file: the agent stops by itself too
            if matches!(a.child.try_wait(), Ok(None)) {
                a.signal(libc::SIGCONT);
                a.signal(libc::SIGTERM);
            }
        }
        let t0 = Instant::now();
        while t0.elapsed() < grace
            && self
                .live
                .iter_mut()
                .any(|a| matches!(a.child.try_wait(), Ok(None)))
        {
            std::thread::sleep(Duration::from_millis(20));
        }
        for a in self.live.iter_mut() {
            if matches!(a.child.try_wait(), Ok(None)) {
                let _ = a.child.kill();
            }
            let _ = a.child.wait();
        }
        self.live.clear();
    }
}

/// The process-wide eventfd the SIGCHLD handler rings (made once, never closed).
static SIGCHLD_FD: AtomicI32 = AtomicI32::new(-1);

/// The runs' bells, rung by the forwarding thread on every SIGCHLD.
static BELLS: Mutex<Vec<Weak<OwnedFd>>> = Mutex::new(Vec::new());

extern "C" fn on_sigchld(_: libc::c_int) {
    let fd = SIGCHLD_FD.load(Ordering::Relaxed);
    if fd < 0 {
        return;
    }
    let one: u64 = 1;
    // SAFETY: async-signal-safe: errno saved and restored around one write(2) of 8 bytes
    // from a valid u64 to the eventfd, which is never closed.
    unsafe {
        let errno = *libc::__errno_location();
        libc::write(fd, (&one as *const u64).cast(), 8);
        *libc::__errno_location() = errno;
    }
}

fn eventfd() -> std::io::Result<OwnedFd> {
    // SAFETY: eventfd returns a fresh descriptor or -1.
    let fd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
    if fd < 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: fresh, owned by nobody else.
    Ok(unsafe { OwnedFd::from_raw_fd(fd) })
}

fn ring(fd: RawFd) {
    let one: u64 = 1;
    // SAFETY: writing 8 bytes from a valid u64 to an eventfd we hold open.
    unsafe {
        libc::write(fd, (&one as *const u64).cast(), 8);
    }
}

/// Installs the SIGCHLD handler and its forwarding thread once per process.
fn install() -> std::io::Result<()> {
    static ONCE: std::sync::OnceLock<std::result::Result<(), String>> = std::sync::OnceLock::new();
    let r = ONCE.get_or_init(|| {
        let fd = eventfd().map_err(|e| e.to_string())?;
        let raw = fd.as_raw_fd();
        // never closed: the handler may write to it at any time
        std::mem::forget(fd);
        SIGCHLD_FD.store(raw, Ordering::SeqCst);
        std::thread::Builder::new()
            .name("sigchld".into())
            .spawn(move || loop {
                let mut p = libc::pollfd {
                    fd: raw,
                    events: libc::POLLIN,
                    revents: 0,
                };
                // SAFETY: one valid pollfd; no timeout.
                if unsafe { libc::poll(&mut p, 1, -1) } <= 0 {
                    continue;
                }
                let mut v: u64 = 0;
                // SAFETY: reading 8 bytes into a valid u64 from the non-blocking eventfd.
                unsafe {
                    libc::read(raw, (&mut v as *mut u64).cast(), 8);
                }
                let mut bells = BELLS.lock().unwrap_or_else(|e| e.into_inner());
                bells.retain(|b| match b.upgrade() {
                    Some(fd) => {
                        ring(fd.as_raw_fd());
                        true
                    }
                    None => false,
                });
            })
            .map_err(|e| e.to_string())?;
        // SAFETY: a handler that only writes to an eventfd (async-signal-safe); restarted
        // system calls; no signal for stopped children (a paused agent is not an end).
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_sigchld as *const () as libc::sighandler_t;
            sa.sa_flags = libc::SA_RESTART | libc::SA_NOCLDSTOP;
            libc::sigemptyset(&mut sa.sa_mask);
            if libc::sigaction(libc::SIGCHLD, &sa, std::ptr::null_mut()) != 0 {
                return Err(std::io::Error::last_os_error().to_string());
            }
        }
        Ok(())
    });
    r.clone().map_err(std::io::Error::other)
}

/// A run's bell: readable as soon as a child of the daemon ended (any run's: the run looks
/// at its own), or the control loop handed the run work ([`ChildBell::ring`]). The run's
/// relay loop sleeps on it (`crate::pump_host`'s `wake`).
#[derive(Clone)]
pub(crate) struct ChildBell {
    fd: Arc<OwnedFd>,
}

impl ChildBell {
    pub fn new() -> std::io::Result<ChildBell> {
        install()?;
        let fd = Arc::new(eventfd()?);
        BELLS
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(Arc::downgrade(&fd));
        Ok(ChildBell { fd })
    }

    pub fn fd(&self) -> RawFd {
        self.fd.as_raw_fd()
    }

    /// Rings it (from another thread: work for the run is waiting).
    pub fn ring(&self) {
        ring(self.fd.as_raw_fd());
    }

    /// Whether it rang since the last call (and silences it).
    pub fn take(&self) -> bool {
        let mut v: u64 = 0;
        // SAFETY: reading 8 bytes into a valid u64 from our own non-blocking eventfd.
        let n = unsafe { libc::read(self.fd.as_raw_fd(), (&mut v as *mut u64).cast(), 8) };
        n == 8 && v > 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_child_that_ends_rings_the_bell() {
        let bell = ChildBell::new().unwrap();
        let mut child = Command::new("true").spawn().unwrap();
        let mut p = libc::pollfd {
            fd: bell.fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let t0 = Instant::now();
        let r = loop {
            // SAFETY: one valid pollfd.
            let r = unsafe { libc::poll(&mut p, 1, 10_000) };
            // the SIGCHLD itself may interrupt this poll
            if r >= 0 || t0.elapsed() > Duration::from_secs(10) {
                break r;
            }
        };
        let _ = child.wait();
        assert_eq!(r, 1, "no ring within 10 s of the child's end");
        assert!(bell.take());
        assert!(!bell.take(), "taken once");
    }
}
