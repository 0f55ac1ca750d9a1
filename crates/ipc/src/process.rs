//! Process-level helpers shared by the fleet's binaries (Linux): the hand-over pipe from the
//! orchestrator, the parent-death watch, and signalling a slot's process safely.
//!
//! Every fleet process is spawned by `orchestrator run` with a pipe as stdin. The first line
//! on it is the process's secret (the world-server's run secret, an agent's
//! [`Credential`](crate::admission::Credential)); the orchestrator keeps its write end open
//! for the whole run, so end-of-file on the pipe means the orchestrator is gone, however it
//! died (even SIGKILL). [`watch_parent`] turns that — or a changed parent pid, or
//! `PR_SET_PDEATHSIG` — into a clean stop.

use std::os::fd::RawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Reads one line (without the newline) from the inherited file descriptor `fd`, one byte at
/// a time so that nothing after the line is consumed. Gives up at 4 KiB or end of file.
pub fn read_line_from_fd(fd: RawFd) -> std::io::Result<String> {
    let mut line = Vec::new();
    loop {
        let mut b = 0u8;
        // SAFETY: reading one byte into a valid buffer from a descriptor we were given.
        let n = unsafe { libc::read(fd, (&mut b as *mut u8).cast(), 1) };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            return Err(e);
        }
        if n == 0 || b == b'\n' {
            break;
        }
        line.push(b);
        if line.len() > 4096 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                "hand-over line longer than 4 KiB",
            ));
        }
    }
    String::from_utf8(line)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidData, "not UTF-8"))
}

/// Reads the one line a pipe holds before its end of file (the writer wrote it and closed
/// its end: an agent's credential with a lifeline), in one or a few reads instead of one per
/// byte. At most 4 KiB; the newline is not included.
pub fn read_closed_line_from_fd(fd: RawFd) -> std::io::Result<String> {
    let mut buf = Vec::with_capacity(128);
    let mut chunk = [0u8; 512];
    loop {
        // SAFETY: reading into a valid buffer from a descriptor we were given.
        let n = unsafe { libc::read(fd, chunk.as_mut_ptr().cast(), chunk.len()) };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            return Err(e);
        }
        let n = n as usize;
        buf.extend_from_slice(&chunk[..n]);
        if n == 0 || buf.contains(&b'\n') {
            break;
        }
        if buf.len() > 4096 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                "hand-over line longer than 4 KiB",
            ));
        }
    }
    let line = buf.split(|&b| b == b'\n').next().unwrap_or(&[]).to_vec();
    String::from_utf8(line)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidData, "not UTF-8"))
}

/// Asks the kernel to send `signal` to this process when the thread that spawned it exits
/// (`PR_SET_PDEATHSIG`), and returns the parent pid seen right after. A backstop only: the
/// pipe watch of [`watch_parent`] is what every process relies on.
pub fn set_parent_death_signal(signal: libc::c_int) -> u32 {
    // SAFETY: prctl with PR_SET_PDEATHSIG and a valid signal number has no memory effects.
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, signal as libc::c_ulong, 0, 0, 0);
    }
    // SAFETY: getppid cannot fail.
    unsafe { libc::getppid() as u32 }
}

/// How often [`watch_parent`] looks at the parent pid when nothing arrives on the pipe: a
/// fallback only (the orchestrator's death closes the pipe, which wakes the watch at once, and
/// `PR_SET_PDEATHSIG` is the kernel's own backstop). It was 200 ms, then 1 s: with one watch
/// thread per agent, 1 s is still 1000 wake-ups a second in a 1000-agent fleet — 0.85 % of
/// the CPU samples of a lockstep N = 1000 run (`perf record -a`).
pub const PARENT_CHECK: Duration = Duration::from_secs(10);

/// Set once the orchestrator is gone ([`orchestrator_gone`]).
static ORCHESTRATOR_GONE: AtomicBool = AtomicBool::new(false);

/// When the orchestrator was first seen gone ([`monotonic_ns`]; 0: not yet): the grace of
/// [`watch_parent`] counts from the first notice, the death signal often being well ahead
/// of the pipe's end of file.
static GONE_AT_NS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// `CLOCK_MONOTONIC` in nanoseconds (async-signal-safe; at least 1).
fn monotonic_ns() -> u64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime fills the timespec we pass; it is async-signal-safe.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut t) };
    (t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64).max(1)
}

/// Marks the orchestrator gone (first notice wins the time). Async-signal-safe.
fn mark_orchestrator_gone() {
    let _ = GONE_AT_NS.compare_exchange(0, monotonic_ns(), Ordering::SeqCst, Ordering::SeqCst);
    ORCHESTRATOR_GONE.store(true, Ordering::SeqCst);
}

/// Whether the orchestrator is known to be gone: [`watch_parent`] saw end of file on the
/// hand-over pipe or a changed parent pid, or the world's death signal came
/// ([`ORCHESTRATOR_DEATH_SIGNAL`]). From then on every agent of the run is being ended with it
/// (`PR_SET_PDEATHSIG`, and its own watch exits it at once), so the world may remove the
/// run's files without waiting for anyone.
pub fn orchestrator_gone() -> bool {
    ORCHESTRATOR_GONE.load(Ordering::SeqCst)
}

/// Watches the orchestrator from a background thread: when `fd` (the hand-over pipe) reaches
/// end of file or reports a hang-up, or the parent pid is no longer `parent`, it marks the
/// orchestrator gone ([`orchestrator_gone`]), sets `stop` (the process then ends its loop and
/// cleans up) and, if the process is still there `grace` after the first notice of it (this
/// or the world's death signal, see [`take_run_secret`]), exits it with status 3. A
/// zero `grace` exits at once: for a process with nothing worth saving once the orchestrator
/// is gone (an agent; the world removes the run's files, see `WorldTransport::shutdown`).
///
/// Lines that arrive on the pipe after the secret are passed to `lines` when given (the
/// world-server's control channel shares the pipe), else discarded.
///
/// End of file and lines wake the thread at once; the parent pid is looked at every
/// [`PARENT_CHECK`] (a fallback only: the pipe's write end is close-on-exec in the
/// orchestrator, so its end of file is what stops a process).
///
/// From end of file on, the thread neither logs nor blocks: the process's stderr is often a
/// pipe the dead orchestrator read (a write there fails, and `tracing`'s fallback report of
/// a failed write panics the writing thread), or a full pipe nobody reads. Its one note goes
/// out with a single non-blocking write, or not at all.
pub fn watch_parent(
    fd: RawFd,
    parent: u32,
    stop: &'static AtomicBool,
    grace: Duration,
    lines: Option<std::sync::mpsc::Sender<String>>,
) {
    let name = std::env::args_os()
        .next()
        .and_then(|a| {
            std::path::Path::new(&a)
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
        })
        .unwrap_or_else(|| "fleet process".into());
    let exiting = format!("{name}: the orchestrator is gone: exiting\n");
    let stopping = format!("{name}: the orchestrator is gone: stopping\n");
    let late =
        format!("{name}: the orchestrator is gone and the process did not stop in time: exiting\n");
    let spawned = std::thread::Builder::new()
        .name("parent-watch".into())
        .spawn(move || {
            let mut pending: Vec<u8> = Vec::new();
            loop {
                let mut p = libc::pollfd {
                    fd,
                    events: libc::POLLIN,
                    revents: 0,
                };
                // SAFETY: one valid pollfd, a timeout in ms.
                let r = unsafe { libc::poll(&mut p, 1, PARENT_CHECK.as_millis() as libc::c_int) };
                let mut gone = false;
                if r > 0 {
                    if p.revents & (libc::POLLHUP | libc::POLLERR | libc::POLLNVAL) != 0 {
                        gone = true;
                    } else if p.revents & libc::POLLIN != 0 {
                        let mut buf = [0u8; 256];
                        // SAFETY: reading into a valid buffer.
                        let n = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
                        gone = n == 0;
                        if let (Some(tx), true) = (&lines, n > 0) {
                            pending.extend_from_slice(&buf[..n as usize]);
                            while let Some(end) = pending.iter().position(|&b| b == b'\n') {
                                let line: Vec<u8> = pending.drain(..=end).collect();
                                let _ = tx.send(String::from_utf8_lossy(&line).into_owned());
                            }
                        }
                    }
                }
                // SAFETY: getppid cannot fail.
                if unsafe { libc::getppid() } as u32 != parent {
                    gone = true;
                }
                if gone {
                    break;
                }
            }
            mark_orchestrator_gone();
            stop.store(true, Ordering::SeqCst);
            // Never block or panic from here on: stderr may be a pipe nobody reads any more
            // (or a full one), and the main thread may hold std's stdout/stderr locks or be
            // inside its own exit (which is what `std::process::exit` would wait on). So: one
            // short write, only if the pipe has room, then `_exit` (no handlers, no locks, no
            // flush).
            if grace.is_zero() {
                write_if_room(2, exiting.as_bytes());
                // SAFETY: _exit ends the process at once; nothing of ours runs after it.
                unsafe { libc::_exit(3) }
            }
            write_if_room(2, stopping.as_bytes());
            let deadline = GONE_AT_NS
                .load(Ordering::SeqCst)
                .saturating_add(grace.as_nanos() as u64);
            while monotonic_ns() < deadline {
                std::thread::sleep(Duration::from_millis(20));
            }
            write_if_room(2, late.as_bytes());
            // SAFETY: _exit ends the process at once; nothing of ours runs after it.
            unsafe { libc::_exit(3) }
        });
    if let Err(e) = spawned {
        tracing::warn!(error = %e, "could not start the parent watch");
    }
}

/// The lifeline's own open file description ([`watch_lifeline`]); -1: none.
static LIFELINE: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(-1);
/// The parent pid seen when the watch began ([`watch_lifeline`]).
static LIFELINE_PARENT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);

/// Whether the orchestrator is gone by the lifeline: end of file (hang-up) on it, or another
/// parent. Async-signal-safe.
fn lifeline_cut() -> bool {
    let fd = LIFELINE.load(Ordering::SeqCst);
    if fd < 0 {
        return false;
    }
    let mut p = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    // SAFETY: one valid pollfd, zero timeout; poll is async-signal-safe.
    let r = unsafe { libc::poll(&mut p, 1, 0) };
    // SAFETY: getppid cannot fail and is async-signal-safe.
    let parent = unsafe { libc::getppid() } as u32;
    (r > 0 && p.revents & (libc::POLLHUP | libc::POLLERR | libc::POLLNVAL) != 0)
        || parent != LIFELINE_PARENT.load(Ordering::SeqCst)
}

extern "C" fn on_lifeline_signal(_: libc::c_int) {
    if lifeline_cut() {
        mark_orchestrator_gone();
        // SAFETY: _exit ends the process at once (async-signal-safe); nothing of ours runs
        // after it.
        unsafe { libc::_exit(3) }
    }
}

/// Watches the orchestrator without a thread, for a process with nothing to save once it is
/// gone (an agent): `fd` is the read end of the run's lifeline, a pipe every agent inherits
/// and whose write end only the orchestrator holds. The process takes an open file
/// description of its own on that pipe (`/proc/self/fd/<fd>`: `O_ASYNC` and its owner belong
/// to a description, and the inherited one is shared by every agent) and asks for `SIGIO` on
/// it; the orchestrator's end, however it dies, closes the write end, the kernel signals every
/// agent, and each exits at once with status 3. `parent` is the parent pid seen after
/// `PR_SET_PDEATHSIG`: a parent already gone before the watch began is found by the first
/// look, which also runs on every [`lifeline_check`]. One task per agent process instead of
/// two: it halves the tasks of a fleet (pid and thread limits) and one wake-up less per agent.
pub fn watch_lifeline(fd: RawFd, parent: u32) -> std::io::Result<()> {
    let path = std::ffi::CString::new(format!("/proc/self/fd/{fd}"))
        .map_err(|_| std::io::Error::from(std::io::ErrorKind::InvalidInput))?;
    // SAFETY: a valid C path; the descriptor returned (or -1) is ours.
    let own = unsafe {
        libc::open(
            path.as_ptr(),
            libc::O_RDONLY | libc::O_NONBLOCK | libc::O_CLOEXEC,
        )
    };
    if own < 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: closing the inherited description; our own keeps the pipe's read side open.
    unsafe { libc::close(fd) };
    LIFELINE_PARENT.store(parent, Ordering::SeqCst);
    LIFELINE.store(own, Ordering::SeqCst);
    // SAFETY: the handler only calls poll, getppid and _exit and stores to atomics, all
    // async-signal-safe; it is in place before SIGIO is asked for. The fcntl calls act on our
    // own descriptor.
    unsafe {
        libc::signal(
            libc::SIGIO,
            on_lifeline_signal as *const () as libc::sighandler_t,
        );
        if libc::fcntl(own, libc::F_SETOWN, libc::getpid()) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        let flags = libc::fcntl(own, libc::F_GETFL);
        if flags < 0 || libc::fcntl(own, libc::F_SETFL, flags | libc::O_ASYNC) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    // the orchestrator may have gone before SIGIO was asked for
    lifeline_check();
    Ok(())
}

/// Exits with status 3 if the lifeline ([`watch_lifeline`]) says the orchestrator is gone
/// (its end of file, or a changed parent pid): what its signal does, for a look of one's own
/// (an idle robot's, every few seconds).
pub fn lifeline_check() {
    on_lifeline_signal(libc::SIGIO);
}

/// Writes `msg` (at most 512 bytes, POSIX's least `PIPE_BUF`, so one atomic write) to `fd`
/// only if `fd` can take it at once; otherwise drops it.
fn write_if_room(fd: RawFd, msg: &[u8]) {
    let mut p = libc::pollfd {
        fd,
        events: libc::POLLOUT,
        revents: 0,
    };
    // SAFETY: one valid pollfd, zero timeout.
    let ready = unsafe { libc::poll(&mut p, 1, 0) } == 1 && p.revents & libc::POLLOUT != 0;
    if ready && msg.len() <= 512 {
        // SAFETY: writing from a valid buffer of the given length.
        unsafe {
            libc::write(fd, msg.as_ptr().cast(), msg.len());
        }
    }
}

/// Whether process `pid` is agent `slot` of run `run`: its command line holds
/// `--run <run>` and `--id <slot>`. Guards signals against a reused pid.
pub fn is_agent_process(pid: u32, run: &str, slot: usize) -> bool {
    let Ok(cmd) = std::fs::read(format!("/proc/{pid}/cmdline")) else {
        return false;
    };
    let args: Vec<&[u8]> = cmd.split(|&b| b == 0).collect();
    let has = |flag: &[u8], value: &[u8]| args.windows(2).any(|w| w[0] == flag && w[1] == value);
    has(b"--run", run.as_bytes()) && has(b"--id", slot.to_string().as_bytes())
}

/// Sends `signal` to `pid` if it is still agent `slot` of run `run` ([`is_agent_process`]).
/// Returns whether the signal was sent.
pub fn signal_agent_process(pid: u32, run: &str, slot: usize, signal: libc::c_int) -> bool {
    if !is_agent_process(pid, run, slot) {
        tracing::debug!(
            pid,
            slot,
            "not signalling: the pid is not this slot's process"
        );
        return false;
    }
    // SAFETY: sending a signal to a process checked to be the slot's agent.
    unsafe { libc::kill(pid as libc::pid_t, signal) == 0 }
}

/// The scheduler state of `pid` from `/proc/<pid>/stat` (`R`, `S`, `T` stopped, `Z`, ...).
pub fn process_state(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // the command name is in parentheses and may contain spaces: the state follows the last ')'
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().next()?.chars().next()
}

/// Whether a process `pid` exists (and is not a zombie).
pub fn process_alive(pid: u32) -> bool {
    !matches!(process_state(pid), None | Some('Z') | Some('X'))
}

/// The world side's hand-over (world-server and hardware gateway alike): asks for
/// [`ORCHESTRATOR_DEATH_SIGNAL`] when the orchestrator ends (`PR_SET_PDEATHSIG`; its handler
/// marks the orchestrator gone and sets `stop`), reads the run secret (one hex line) from `fd`,
/// then watches the pipe ([`watch_parent`]): the lines after the secret (the control
/// channel's answers) go to `lines`; end of file marks the orchestrator gone and sets `stop`.
pub fn take_run_secret(
    fd: RawFd,
    stop: &'static AtomicBool,
    grace: Duration,
    lines: std::sync::mpsc::Sender<String>,
) -> std::io::Result<crate::RunSecret> {
    let _ = DEATH_STOP.set(stop);
    // SAFETY: the handler only loads an initialised `OnceLock` and stores to atomics, both
    // async-signal-safe; it is in place before the kernel may send the signal.
    unsafe {
        libc::signal(
            ORCHESTRATOR_DEATH_SIGNAL,
            on_orchestrator_death as *const () as libc::sighandler_t,
        );
    }
    let parent = set_parent_death_signal(ORCHESTRATOR_DEATH_SIGNAL);
    let line = read_line_from_fd(fd)?;
    let secret = crate::RunSecret::from_hex(&line).ok_or_else(|| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            "the run secret is not 64 hex digits",
        )
    })?;
    watch_parent(fd, parent, stop, grace, Some(lines));
    Ok(secret)
}

/// The signal the world side asks the kernel for when the orchestrator ends
/// (`PR_SET_PDEATHSIG`). Not SIGTERM: the orchestrator also stops a run it lives on with
/// SIGTERM, and the world must tell the two apart — an orphaned world removes the run's files
/// at once, without waiting for its agents ([`orchestrator_gone`]). The kernel sends it while
/// the orchestrator exits, often well before its pipes are closed. (It fires when the thread
/// that spawned the world ends: the orchestrator spawns every child from the one thread that
/// lives as long as it does, see `swarm_fleet::supervisor`; the agents' own `SIGKILL` backstop
/// relies on the same.)
pub const ORCHESTRATOR_DEATH_SIGNAL: libc::c_int = libc::SIGUSR1;

/// The stop flag [`on_orchestrator_death`] sets.
static DEATH_STOP: std::sync::OnceLock<&'static AtomicBool> = std::sync::OnceLock::new();

extern "C" fn on_orchestrator_death(_: libc::c_int) {
    mark_orchestrator_gone();
    if let Some(stop) = DEATH_STOP.get() {
        stop.store(true, Ordering::SeqCst);
    }
}

/// The stop flag shared by every fleet binary's signal handler ([`stop_on_signals`]).
static STOP: std::sync::OnceLock<std::sync::Arc<std::sync::atomic::AtomicBool>> =
    std::sync::OnceLock::new();

extern "C" fn on_stop_signal(_: libc::c_int) {
    if let Some(stop) = STOP.get() {
        stop.store(true, std::sync::atomic::Ordering::SeqCst);
    }
}

/// A flag that turns true on SIGINT or SIGTERM: the handlers are installed on the first call
/// and every call returns the same flag. A process polls it to end its run cleanly (stop the
/// robots, remove its services) instead of dying where it stands.
pub fn stop_on_signals() -> &'static std::sync::Arc<std::sync::atomic::AtomicBool> {
    let mut first = false;
    let stop = STOP.get_or_init(|| {
        first = true;
        std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false))
    });
    if first {
        // SAFETY: the handler only loads an initialised `OnceLock` and stores to an atomic,
        // both async-signal-safe; `signal` itself has no memory-safety precondition.
        unsafe {
            libc::signal(
                libc::SIGINT,
                on_stop_signal as *const () as libc::sighandler_t,
            );
            libc::signal(
                libc::SIGTERM,
                on_stop_signal as *const () as libc::sighandler_t,
            );
        }
    }
    stop
}

/// Logs of a fleet binary to stderr through `tracing`, filtered by `RUST_LOG` or else by
/// `default_filter` (e.g. `"warn"`). A failed write is dropped, never a panic. A second call
/// (a test harness, a library user who set up logging first) leaves the first subscriber in
/// place.
pub fn init_logging(default_filter: &str) {
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        // a write to a stderr nobody reads any more (the orchestrator that read it is gone)
        // fails; its fallback report (`eprintln!`) would panic the logging thread
        .log_internal_errors(false)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter)),
        )
        .try_init();
}

/// Send `signal` to process `pid` (a child of ours, or a process known to be ours); whether
/// the signal was delivered.
pub fn send_signal(pid: u32, signal: libc::c_int) -> bool {
    // SAFETY: kill(2) has no memory-safety precondition.
    unsafe { libc::kill(pid as libc::pid_t, signal) == 0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufRead, Read, Write};
    use std::process::{Command, Stdio};
    use std::time::Instant;

    static CHILD_STOP: AtomicBool = AtomicBool::new(false);

    /// Only does something as the child of the test below: watches its stdin as the
    /// hand-over pipe, then blocks its main thread in a write to a full stderr pipe while
    /// holding std's stderr lock — the worst a stuck process can do to its watch.
    #[test]
    fn watch_child_helper() {
        if std::env::var_os("SWARM_WATCH_CHILD").is_none() {
            return;
        }
        // SAFETY: getppid cannot fail.
        let parent = unsafe { libc::getppid() } as u32;
        watch_parent(0, parent, &CHILD_STOP, Duration::from_millis(200), None);
        println!("ready");
        std::io::stdout().flush().unwrap();
        let mut err = std::io::stderr().lock();
        let block = [b'x'; 4096];
        loop {
            let _ = err.write_all(&block);
        }
    }

    #[test]
    fn a_process_stuck_on_a_full_stderr_still_exits_when_the_orchestrator_is_gone() {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "process::tests::watch_child_helper",
                "--nocapture",
            ])
            .env("SWARM_WATCH_CHILD", "1")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        while !line.contains("ready") {
            line.clear();
            assert!(
                out.read_line(&mut line).unwrap() > 0,
                "the child ended early"
            );
        }
        // let the child fill its stderr pipe (never read here) and block in it
        std::thread::sleep(Duration::from_millis(300));
        let err = child.stderr.take().unwrap();
        drop(child.stdin.take()); // the "orchestrator" is gone: end of file
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break Some(s);
            }
            if t0.elapsed() > Duration::from_secs(3) {
                let _ = child.kill();
                let _ = child.wait();
                break None;
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        let mut rest = Vec::new();
        let _ = std::io::BufReader::new(err)
            .take(1 << 20)
            .read_to_end(&mut rest);
        let status = status.expect("still alive 3 s after its hand-over pipe closed");
        assert_eq!(status.code(), Some(3), "exited by the watch's deadline");
        assert!(t0.elapsed() < Duration::from_secs(2), "{:?}", t0.elapsed());
    }

    static LOGGING_CHILD_STOP: AtomicBool = AtomicBool::new(false);

    /// Only does something as the child of the test below: logs through `tracing` (as every
    /// fleet binary does), watches its stdin as the hand-over pipe with a grace of 200 ms (or
    /// none, with `SWARM_WATCH_LOGGING_CHILD=at-once`), says it is ready, then never stops on its own.
    #[test]
    fn logging_watch_child_helper() {
        let Some(mode) = std::env::var_os("SWARM_WATCH_LOGGING_CHILD") else {
            return;
        };
        init_logging("warn");
        // SAFETY: getppid cannot fail.
        let parent = unsafe { libc::getppid() } as u32;
        let grace = if mode == "at-once" {
            Duration::ZERO
        } else {
            Duration::from_millis(200)
        };
        watch_parent(0, parent, &LOGGING_CHILD_STOP, grace, None);
        println!("ready");
        std::io::stdout().flush().unwrap();
        loop {
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Starts the helper, closes its hand-over pipe and returns its exit status (None: alive
    /// 3 s later) and what it wrote to stderr. With `dead_stderr` its stderr is a pipe that
    /// nobody reads any more, like a child's once the orchestrator that read it is dead.
    fn orphan(mode: &str, dead_stderr: bool) -> (Option<std::process::ExitStatus>, String) {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "process::tests::logging_watch_child_helper",
                "--nocapture",
            ])
            .env("SWARM_WATCH_LOGGING_CHILD", mode)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        while !line.contains("ready") {
            line.clear();
            assert!(
                out.read_line(&mut line).unwrap() > 0,
                "the child ended early"
            );
        }
        let err = child.stderr.take().unwrap();
        let err = if dead_stderr {
            drop(err); // its reader is gone: every write to stderr fails
            None
        } else {
            Some(err)
        };
        drop(child.stdin.take()); // the "orchestrator" is gone: end of file
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break Some(s);
            }
            if t0.elapsed() > Duration::from_secs(3) {
                let _ = child.kill();
                let _ = child.wait();
                break None;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        let mut text = String::new();
        if let Some(err) = err {
            let _ = std::io::BufReader::new(err)
                .take(1 << 20)
                .read_to_string(&mut text);
        }
        (status, text)
    }

    #[test]
    fn a_logging_process_whose_stderr_reader_is_gone_still_exits_by_its_deadline() {
        // (`tracing`'s report of a failed write used to panic the watch thread: the process
        // then lived on, never reaching its deadline)
        let (status, _) = orphan("grace", true);
        let status = status.expect("still alive 3 s after its hand-over pipe closed");
        assert_eq!(status.code(), Some(3), "exited by the watch's deadline");
    }

    #[test]
    fn a_zero_grace_exits_as_soon_as_the_orchestrator_is_gone() {
        let (status, err) = orphan("at-once", false);
        let status = status.expect("still alive 3 s after its hand-over pipe closed");
        assert_eq!(status.code(), Some(3));
        assert!(
            err.contains("the orchestrator is gone: exiting") && !err.contains("stopping"),
            "{err}"
        );
    }
}
