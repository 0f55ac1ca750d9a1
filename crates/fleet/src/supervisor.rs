//! The fleet's processes as the orchestrator holds them: one world-server and one process per
//! agent slot, with the one machinery to kill, pause, resume and respawn an agent — used by
//! the wall-clock chaos flags (`--kill`, `--respawn-after`), and meant for scheduled failures
//! and a live view alike.
//!
//! Every child gets a pipe as stdin. Its first line is the child's secret: the run secret for
//! the world-server, the slot [`Credential`](swarm_ipc::Credential) for an agent (`swarm_ipc::admission`) —
//! never argv or the environment, which other processes can read in `/proc`. The
//! world-server's pipe stays open here for its life (the control channel's answers follow the
//! secret). An agent's pipe is closed once its credential is written; every agent watches the
//! run's one **lifeline** instead (`--lifeline-fd`): a pipe whose read end every child
//! inherits and whose write end only this process holds (close-on-exec). When the
//! orchestrator dies, however, every child sees end of file on it and stops
//! (`swarm_ipc::process::watch_parent`). So the orchestrator holds one descriptor per agent
//! process (the pidfd its reaper watches), not two. Children are spawned from the thread that
//! runs the supervisor (a current-thread runtime), so their `PR_SET_PDEATHSIG` backstop fires
//! only when the orchestrator itself ends.

use crate::far::{FarAct, FarAgents, FarEvent};
use anyhow::{Context, Result};
use std::collections::VecDeque;
use std::ffi::OsString;
use std::fs::File;
use std::io::Write;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::PathBuf;
use std::process::{Child, Command};
use std::process::{ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use swarm_ipc::control::Sig;
use swarm_ipc::domain::cleanup_dead_nodes_of_run;
use swarm_ipc::{RunId, RunSecret, TransportOptions};
use tokio::process::{Child as WorldChild, Command as WorldCommand};

/// Lines of the world-server's stderr kept for the error message when it fails.
const STDERR_TAIL: usize = 20;

/// How every agent process of the run is started (besides its slot).
#[derive(Debug, Clone)]
pub struct AgentLaunch {
    /// The agent binary.
    pub bin: PathBuf,
    /// Which program each slot runs (the agent binary, or a Python robot started with the
    /// same arguments).
    pub programs: crate::programs::SlotPrograms,
    /// The run's configuration file.
    pub config: PathBuf,
    /// `Some(speed)`: `--clock realtime --speed speed`.
    pub realtime: Option<f64>,
    /// Testing: this slot sends malformed uplinks (its first process only).
    pub misbehave: Option<usize>,
}

#[derive(Default)]
struct Slot {
    /// The agent's process: a plain child, reaped with `waitpid` (no pidfd: a descriptor per
    /// agent would make every later spawn close them all again in its `exec`, which made
    /// spawning a 10 000-agent fleet quadratic).
    child: Option<Child>,
    /// Generation of the slot's current (or last) process: 0, then +1 per respawn.
    generation: Option<u32>,
    /// Run by another host (`--hosts`): nothing is spawned here; its daemon does what is
    /// asked ([`crate::far`]).
    remote: bool,
    /// A far slot's live process as last reported: `(generation, pid)`.
    far_live: Option<(u32, u32)>,
    /// The newest generation of a far slot whose end is logged (later reports of it are
    /// stale).
    far_ended: Option<u32>,
}

/// One entry of the orchestrator's log of a slot's processes (merged into `fleet.json`'s
/// `slots[i].events`, next to what the world saw).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ProcessEvent {
    /// Wall clock, seconds since the Unix epoch.
    pub at_unix_s: f64,
    /// The agent slot.
    #[serde(skip)]
    pub slot: usize,
    /// `spawned`, `killed` (by this orchestrator: see `by`), `exited` (it failed, or
    /// another process killed it: a scheduled crash, a user's `kill -9`), `ended` (told to
    /// stop: success at the run's end, or SIGINT/SIGTERM) or `lost` (it ran on a host that
    /// was lost: link cut, daemon gone; it counts as ended).
    pub event: &'static str,
    /// Who asked: `start`, `chaos` (`--kill`), `view`, `respawn` (`--respawn-after`, the
    /// view, a scheduled crash's respawn), `rejoin` (a fresh process of a lost host that
    /// came back).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub by: Option<&'static str>,
    /// The process's generation in the slot.
    pub generation: u32,
    /// Its pid (on the host that runs it).
    pub pid: Option<u32>,
    /// How it ended (`exited`: e.g. `signal: 9 (SIGKILL)`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub status: Option<String>,
}

/// The run's processes.
pub struct Fleet {
    run: RunId,
    secret: RunSecret,
    opts: TransportOptions,
    launch: AgentLaunch,
    world: WorldChild,
    world_pid: u32,
    _world_pipe: File,
    world_stderr: Arc<Mutex<VecDeque<String>>>,
    world_stderr_task: Option<std::thread::JoinHandle<()>>,
    /// The run's lifeline (see the module doc): every child inherits the read end; the write
    /// end is ours alone, and its end of file tells every agent the orchestrator is gone.
    lifeline: (OwnedFd, File),
    slots: Vec<Slot>,
    /// Processes spawned into a slot that had one before.
    pub respawned: u64,
    /// Descriptors the orchestrator held once every agent was spawned (`fleet.json`).
    pub open_files: usize,
    /// Every spawn, kill and exit of an agent process, in order.
    pub log: Vec<ProcessEvent>,
    /// Agent processes that ended and that the world has not been told of yet:
    /// `(slot, generation)` ([`Fleet::take_deaths`]).
    deaths: Vec<(u32, u32)>,
    /// The daemons of the far slots (`--hosts`).
    far: Option<Arc<dyn FarAgents>>,
}

fn unix_now() -> f64 {
    crate::host::unix_now()
}

/// Whether an agent's exit status says it stopped because it was told to: success (the
/// run's end), or SIGINT/SIGTERM (a Ctrl-C reaches the whole process group).
fn told_to_stop(status: &ExitStatus) -> bool {
    use std::os::unix::process::ExitStatusExt;
    status.success() || matches!(status.signal(), Some(libc::SIGINT | libc::SIGTERM))
}

/// The run's lifeline: a pipe whose read end every child inherits (not close-on-exec, so it
/// keeps its number in every child) and whose write end is close-on-exec (only this process
/// holds it).
fn lifeline_pipe() -> Result<(OwnedFd, File)> {
    let (r, w) = handover_pipe()?;
    // SAFETY: clearing FD_CLOEXEC on a descriptor we own.
    if unsafe { libc::fcntl(r.as_raw_fd(), libc::F_SETFD, 0) } != 0 {
        return Err(std::io::Error::last_os_error()).context("making the lifeline inheritable");
    }
    Ok((r, w))
}

/// A pipe whose write end is close-on-exec (only the child gets the read end, as its stdin).
fn handover_pipe() -> Result<(OwnedFd, File)> {
    let mut fds = [0; 2];
    // SAFETY: pipe2 fills two descriptors we then own.
    if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) } != 0 {
        return Err(std::io::Error::last_os_error()).context("creating a hand-over pipe");
    }
    // SAFETY: both descriptors are fresh and owned by nobody else.
    let (r, w) = unsafe { (OwnedFd::from_raw_fd(fds[0]), File::from_raw_fd(fds[1])) };
    Ok((r, w))
}

/// Whether some child of this process has ended and waits to be reaped (one `waitid` that
/// reaps nothing), so that a look for ended agents costs one system call, not one per slot.
fn any_child_exited() -> bool {
    // SAFETY: waitid fills the siginfo we pass; WNOWAIT leaves the child to be reaped.
    let mut info: libc::siginfo_t = unsafe { std::mem::zeroed() };
    // SAFETY: as above.
    let r = unsafe {
        libc::waitid(
            libc::P_ALL,
            0,
            &mut info,
            libc::WEXITED | libc::WNOHANG | libc::WNOWAIT,
        )
    };
    // SAFETY: si_pid is valid for a waitid result (0: no child has changed state).
    r != 0 || unsafe { info.si_pid() } != 0
}

fn signal(pid: u32, sig: libc::c_int) {
    // SAFETY: signalling a child we spawned and have not reaped (its pid cannot be reused).
    unsafe {
        libc::kill(pid as libc::pid_t, sig);
    }
}

impl Fleet {
    /// Starts the world-server (`bin` with `args`; `--secret-fd 0` is added) and hands it a
    /// fresh run secret. Its stderr is passed through and its tail kept
    /// ([`Fleet::world_stderr_tail`]).
    pub fn start(
        run: &RunId,
        world_bin: &PathBuf,
        args: Vec<OsString>,
        n_agents: usize,
        launch: AgentLaunch,
    ) -> Result<Fleet> {
        let secret = RunSecret::generate().context("reading the OS random source")?;
        let lifeline = lifeline_pipe()?;
        let (r, mut w) = handover_pipe()?;
        // the world's stderr: through a pipe read by a thread (passed on, tail kept)
        let (err_r, err_w) = handover_pipe()?;
        let err_w = OwnedFd::from(err_w);
        let world = WorldCommand::new(world_bin)
            .args(args)
            .args(["--secret-fd", "0"])
            .stdin(Stdio::from(r))
            .stdout(Stdio::piped())
            .stderr(Stdio::from(err_w))
            .kill_on_drop(true)
            .spawn()
            .context("spawning the world-server")?;
        let world_pid = world.id().context("world-server pid")?;
        writeln!(w, "{}", secret.to_hex()).context("handing the run secret over")?;
        let tail = Arc::new(Mutex::new(VecDeque::new()));
        let task = {
            let tail = tail.clone();
            let err = File::from(err_r);
            std::thread::Builder::new()
                .name("world-stderr".into())
                .spawn(move || {
                    use std::io::BufRead;
                    for line in std::io::BufReader::new(err).lines() {
                        let Ok(line) = line else { break };
                        let _ = writeln!(std::io::stderr(), "{line}");
                        let mut t = tail.lock().unwrap_or_else(|e| e.into_inner());
                        if t.len() == STDERR_TAIL {
                            t.pop_front();
                        }
                        t.push_back(line);
                    }
                })
                .ok()
        };
        Ok(Fleet {
            run: run.clone(),
            secret,
            opts: TransportOptions::default(),
            launch,
            world,
            world_pid,
            _world_pipe: w,
            world_stderr: tail,
            world_stderr_task: task,
            lifeline,
            slots: (0..n_agents).map(|_| Slot::default()).collect(),
            respawned: 0,
            open_files: 0,
            log: Vec::new(),
            deaths: Vec::new(),
            far: None,
        })
    }

    /// The world-server's control channel (`crate::control`): its requests on its stdout,
    /// our answers on the hand-over pipe after the secret. Once per run.
    pub fn control(&mut self) -> Result<crate::channel::Channel> {
        let out = self
            .world
            .stdout
            .take()
            .context("the world-server's control channel is taken already")?;
        let to_world = self
            ._world_pipe
            .try_clone()
            .context("the world-server's hand-over pipe")?;
        crate::channel::Channel::new(out, to_world)
    }

    /// The run id.
    pub fn run(&self) -> &RunId {
        &self.run
    }

    /// The world-server's pid.
    pub fn world_pid(&self) -> u32 {
        self.world_pid
    }

    /// Number of agent slots.
    pub fn n_agents(&self) -> usize {
        self.slots.len()
    }

    /// The world-server's exit status if it has exited.
    pub fn world_exited(&mut self) -> Option<ExitStatus> {
        self.world.try_wait().ok().flatten()
    }

    /// The last lines the world-server wrote to stderr (waits briefly for the pipe to drain
    /// once it has exited).
    pub async fn world_stderr_tail(&mut self) -> String {
        let t0 = Instant::now();
        while self
            .world_stderr_task
            .as_ref()
            .is_some_and(|t| !t.is_finished())
            && t0.elapsed() < Duration::from_secs(1)
        {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let t = self.world_stderr.lock().unwrap_or_else(|e| e.into_inner());
        t.iter().cloned().collect::<Vec<_>>().join("\n")
    }

    /// The run secret (the credentials of agents a remote host spawned: `swarm-multihost`).
    pub fn secret(&self) -> &RunSecret {
        &self.secret
    }

    /// Marks `slots` as run by another host: they are never spawned here; what is asked of
    /// them goes to their daemon ([`Fleet::set_far`]).
    pub fn set_remote(&mut self, slots: &[usize]) {
        for &s in slots {
            if let Some(slot) = self.slots.get_mut(s) {
                slot.remote = true;
            }
        }
    }

    /// Whether `slot` is run by another host.
    pub fn is_remote(&self, slot: usize) -> bool {
        self.slots.get(slot).is_some_and(|s| s.remote)
    }

    /// Who does what is asked of the far slots: their hosts' daemons.
    pub fn set_far(&mut self, far: Arc<dyn FarAgents>) {
        self.far = Some(far);
    }

    /// Stops handing actions to the far hosts (the run is over); returns the handle.
    pub fn take_far(&mut self) -> Option<Arc<dyn FarAgents>> {
        self.far.take()
    }

    /// The generation the next process of `slot` gets (and reserves it for a far slot).
    fn next_generation(&mut self, slot: usize) -> u32 {
        let s = &mut self.slots[slot];
        let g = s.generation.map_or(0, |g| g + 1);
        if s.remote {
            s.generation = Some(g);
        }
        g
    }

    /// Hands `act` on far `slot` to its daemon; false without one.
    fn submit_far(&self, slot: usize, act: FarAct, by: &'static str) -> bool {
        match &self.far {
            Some(far) => {
                far.submit(slot, act, by);
                true
            }
            None => {
                tracing::warn!(agent = slot, act = act.name(), "no far host to ask");
                false
            }
        }
    }

    /// Applies what a far host reported ([`crate::far`]): the process log, the world's
    /// death notices ([`Fleet::take_deaths`]), and for a lost host its rejoin (each slot's
    /// next generation).
    pub fn apply_far(&mut self, ev: FarEvent) {
        match ev {
            FarEvent::Spawned {
                slot,
                generation,
                pid,
                by,
            } => {
                let Some(s) = self.slots.get_mut(slot).filter(|s| s.remote) else {
                    return;
                };
                if by != "start" {
                    self.respawned += 1;
                }
                s.generation = Some(s.generation.map_or(generation, |g| g.max(generation)));
                // a report of its end may have overtaken this one
                if s.far_ended.is_none_or(|e| e < generation) {
                    s.far_live = Some((generation, pid));
                }
                tracing::info!(
                    agent = slot,
                    generation,
                    pid,
                    by,
                    "agent spawned on its host"
                );
                self.log_spawn(slot, by, generation, pid);
            }
            FarEvent::Exited {
                slot,
                generation,
                pid,
                status,
                told_to_stop,
            } => {
                let event = if told_to_stop { "ended" } else { "exited" };
                self.far_ended(slot, generation, pid, event, None, Some(status));
            }
            FarEvent::Killed {
                slot,
                generation,
                pid,
                by,
                status,
            } => self.far_ended(slot, generation, pid, "killed", Some(by), status),
            FarEvent::Failed { slot, act, error } => {
                tracing::warn!(agent = slot, act = act.name(), %error, "a far agent's action failed");
            }
            FarEvent::Lost { host, slots } => {
                let mut fresh = Vec::with_capacity(slots.len());
                for slot in slots {
                    let Some(s) = self.slots.get(slot).filter(|s| s.remote) else {
                        continue;
                    };
                    if let Some((generation, pid)) = s.far_live {
                        self.far_ended(slot, generation, Some(pid), "lost", None, None);
                    }
                    fresh.push((slot, self.next_generation(slot)));
                }
                if let Some(far) = &self.far {
                    far.rejoin(host, fresh);
                }
            }
        }
    }

    /// A far slot's process of `generation` ended: logged once, and the world told.
    fn far_ended(
        &mut self,
        slot: usize,
        generation: u32,
        pid: Option<u32>,
        event: &'static str,
        by: Option<&'static str>,
        status: Option<String>,
    ) {
        let Some(s) = self.slots.get_mut(slot).filter(|s| s.remote) else {
            return;
        };
        if s.far_ended.is_some_and(|e| e >= generation) {
            return; // reported already (a kill's answer and the daemon's reaper, say)
        }
        s.far_ended = Some(generation);
        if s.far_live.is_some_and(|(g, _)| g <= generation) {
            s.far_live = None;
        }
        tracing::info!(agent = slot, generation, event, "far agent process ended");
        self.log_end(slot, generation, pid, (event, by), status);
    }

    /// Logs a spawn into `slot`.
    fn log_spawn(&mut self, slot: usize, by: &'static str, generation: u32, pid: u32) {
        self.log.push(ProcessEvent {
            at_unix_s: unix_now(),
            slot,
            event: "spawned",
            by: Some(by),
            generation,
            pid: Some(pid),
            status: None,
        });
    }

    /// Logs the end of `slot`'s process of `generation` (`what`: the event and who asked)
    /// and queues the world's death notice.
    fn log_end(
        &mut self,
        slot: usize,
        generation: u32,
        pid: Option<u32>,
        what: (&'static str, Option<&'static str>),
        status: Option<String>,
    ) {
        self.log.push(ProcessEvent {
            at_unix_s: unix_now(),
            slot,
            event: what.0,
            by: what.1,
            generation,
            pid,
            status,
        });
        self.deaths.push((slot as u32, generation));
    }

    /// Spawns the next generation of `slot` (0 for its first process) and hands it its
    /// credential. Returns the new pid.
    pub fn spawn_agent(&mut self, slot: usize) -> Result<u32> {
        if self.is_remote(slot) {
            anyhow::bail!(
                "agent {slot} runs on another host: it is not spawned (or respawned) here"
            );
        }
        let generation = self.slots[slot].generation.map_or(0, |g| g + 1);
        let l = &self.launch;
        let (r, mut w) = handover_pipe()?;
        let (bin, lead) = l.programs.command(slot, &l.bin);
        let mut cmd = Command::new(bin);
        cmd.args(lead)
            .args(["--run", self.run.as_str(), "--id", &slot.to_string()])
            .args(["--world-pid", &self.world_pid.to_string()])
            .arg("--config")
            .arg(&l.config)
            .args(["--secret-fd", "0"])
            .args(["--lifeline-fd", &self.lifeline.0.as_raw_fd().to_string()]);
        if l.misbehave == Some(slot) && generation == 0 {
            cmd.arg("--misbehave");
        }
        if let Some(speed) = l.realtime {
            cmd.args(["--clock", "realtime", "--speed", &speed.to_string()]);
        }
        let child = cmd
            .stdin(Stdio::from(r))
            .spawn()
            .with_context(|| format!("spawning agent {slot}"))?;
        let pid = child.id();
        let cred = self.secret.credential(&self.run, slot, generation, pid);
        writeln!(w, "{}", cred.to_line())
            .with_context(|| format!("handing agent {slot} its credential"))?;
        // the credential is in the pipe: the agent reads it and watches the lifeline
        drop(w);
        let s = &mut self.slots[slot];
        let by = if s.generation.is_some() {
            self.respawned += 1;
            "respawn"
        } else {
            "start"
        };
        s.child = Some(child);
        s.generation = Some(generation);
        self.log_spawn(slot, by, generation, pid);
        Ok(pid)
    }

    /// The pid of `slot`'s process while it runs on this machine.
    pub fn agent_pid(&mut self, slot: usize) -> Option<u32> {
        let c = self.slots.get_mut(slot)?.child.as_mut()?;
        match c.try_wait() {
            Ok(None) => Some(c.id()),
            _ => None,
        }
    }

    /// Whether `slot` has a running process (here, or on its host as last reported).
    pub fn is_running(&mut self, slot: usize) -> bool {
        if self.is_remote(slot) {
            return self.slots[slot].far_live.is_some();
        }
        self.agent_pid(slot).is_some()
    }

    /// Slots with a running process, on this machine or another.
    pub fn running(&mut self) -> Vec<usize> {
        (0..self.slots.len())
            .filter(|&i| self.is_running(i))
            .collect()
    }

    /// SIGKILLs `slot`'s process (memory lost) and reaps it; `by` says who asked (the
    /// log). Returns whether one was running (one that had ended already is reaped and
    /// logged as `exited`). Either way the world is told ([`Fleet::take_deaths`]). A far
    /// slot's kill is handed to its daemon (true: it was running as last reported); the
    /// log and the world's notice follow its answer ([`Fleet::apply_far`]).
    pub async fn kill_agent(&mut self, slot: usize, by: &'static str) -> bool {
        if self.is_remote(slot) {
            return self.is_running(slot) && self.submit_far(slot, FarAct::Kill, by);
        }
        let Some(s) = self.slots.get_mut(slot) else {
            return false;
        };
        let Some(mut child) = s.child.take() else {
            return false;
        };
        let pid = Some(child.id());
        let running = matches!(child.try_wait(), Ok(None));
        let _ = child.kill();
        // a SIGKILLed process is reaped at once
        let status = child.wait().ok();
        let generation = s.generation.unwrap_or(0);
        let what = if running {
            ("killed", Some(by))
        } else {
            ("exited", None)
        };
        self.log_end(slot, generation, pid, what, status.map(|st| st.to_string()));
        running
    }

    /// Reaps every agent process that has ended (on its own, by a scheduled crash, by
    /// another process's signal): no zombie stays, each is logged as `exited` and the
    /// world is told ([`Fleet::take_deaths`]). Returns how many.
    pub fn reap_exited(&mut self) -> usize {
        if !any_child_exited() {
            return 0;
        }
        let mut ended = Vec::new();
        for (slot, s) in self.slots.iter_mut().enumerate() {
            let Some(child) = s.child.as_mut() else {
                continue;
            };
            let Ok(Some(status)) = child.try_wait() else {
                continue;
            };
            let pid = Some(child.id());
            s.child = None;
            let generation = s.generation.unwrap_or(0);
            tracing::info!(agent = slot, generation, %status, "agent process ended");
            let event = if told_to_stop(&status) {
                "ended"
            } else {
                "exited"
            };
            ended.push((slot, generation, pid, event, status.to_string()));
        }
        let n = ended.len();
        for (slot, generation, pid, event, status) in ended {
            self.log_end(slot, generation, pid, (event, None), Some(status));
        }
        n
    }

    /// The agent processes that ended since the last call, `(slot, generation)`, for the
    /// world's death notices.
    pub fn take_deaths(&mut self) -> Vec<(u32, u32)> {
        std::mem::take(&mut self.deaths)
    }

    /// Pauses (SIGSTOP) or resumes (SIGCONT) the world-server (the whole run, with
    /// [`Fleet::pause_agent`] for every agent).
    pub fn pause_world(&mut self, pause: bool) {
        if matches!(self.world.try_wait(), Ok(None)) {
            signal(
                self.world_pid,
                if pause { libc::SIGSTOP } else { libc::SIGCONT },
            );
        }
    }

    /// Pauses (SIGSTOP) or resumes (SIGCONT) `slot`'s running process (a far one through its
    /// daemon). Returns whether it had one.
    pub fn pause_agent(&mut self, slot: usize, pause: bool) -> bool {
        self.signal_agent(slot, if pause { Sig::Stop } else { Sig::Cont })
    }

    /// Sends `sig` to `slot`'s running process, a far one through its daemon (the world's
    /// `{"signal":..}` requests: pause failures, scheduled crashes). Returns whether it
    /// had one.
    pub fn signal_agent(&mut self, slot: usize, sig: Sig) -> bool {
        if self.is_remote(slot) {
            return self.is_running(slot) && self.submit_far(slot, FarAct::Signal(sig), "world");
        }
        self.signal_local(slot, sig.number())
    }

    fn signal_local(&mut self, slot: usize, sig: libc::c_int) -> bool {
        match self.agent_pid(slot) {
            Some(pid) => {
                signal(pid, sig);
                true
            }
            None => false,
        }
    }

    /// Replaces `slot`'s process by a fresh one (memory lost): kills and reaps the old one if
    /// it still runs, frees the ports of ended processes (the fresh one would also take a
    /// dead process's port by itself), then spawns the slot's next generation,
    /// whose HELLO takes the slot over in the world. Returns the new pid; `None` for a far
    /// slot, whose respawn is handed to its daemon (its pid follows as a
    /// [`FarEvent::Spawned`]).
    pub async fn respawn_agent(&mut self, slot: usize) -> Result<Option<u32>> {
        if self.is_remote(slot) {
            let generation = self.next_generation(slot);
            if !self.submit_far(slot, FarAct::Respawn { generation }, "respawn") {
                anyhow::bail!("agent {slot} runs on another host, which cannot be asked");
            }
            return Ok(None);
        }
        self.kill_agent(slot, "respawn").await;
        let t0 = Instant::now();
        match cleanup_dead_nodes_of_run(&self.run, &self.opts) {
            Ok(r) => tracing::debug!(
                slot,
                dead = r.dead,
                cleaned = r.cleaned,
                ms = t0.elapsed().as_millis() as u64,
                "dead nodes cleaned before a respawn"
            ),
            Err(e) => {
                tracing::warn!(slot, error = %e, "dead-node clean-up before a respawn failed")
            }
        }
        let pid = self.spawn_agent(slot)?;
        tracing::info!(agent = slot, pid, "respawned");
        Ok(Some(pid))
    }

    /// Stops everything here: SIGTERM (agents also SIGCONT, in case they are paused),
    /// SIGKILL of whatever is left after `grace`; reaps every child. (A far host's daemon
    /// resumes and stops its agents itself when the world's shutdown reaches them.)
    pub async fn stop_all(&mut self, grace: Duration) {
        if matches!(self.world.try_wait(), Ok(None)) {
            signal(self.world_pid, libc::SIGTERM);
        }
        for slot in 0..self.slots.len() {
            if self.signal_local(slot, libc::SIGCONT) {
                if let Some(pid) = self.agent_pid(slot) {
                    signal(pid, libc::SIGTERM);
                }
            }
        }
        let t0 = Instant::now();
        while t0.elapsed() < grace {
            let world_done = !matches!(self.world.try_wait(), Ok(None));
            let agents_done = self
                .slots
                .iter_mut()
                .filter_map(|s| s.child.as_mut())
                .all(|c| !matches!(c.try_wait(), Ok(None)));
            if world_done && agents_done {
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let _ = self.world.start_kill();
        let _ = self.world.wait().await;
        self.kill_agents();
    }

    /// SIGKILLs and reaps every agent process still here.
    fn kill_agents(&mut self) {
        for s in &mut self.slots {
            if let Some(mut c) = s.child.take() {
                if matches!(c.try_wait(), Ok(None)) {
                    let _ = c.kill();
                }
                let _ = c.wait();
            }
        }
    }
}

impl Drop for Fleet {
    fn drop(&mut self) {
        // whatever ended the supervision early: no agent outlives its fleet (the
        // world-server is killed on drop by its runtime handle)
        self.kill_agents();
    }
}
