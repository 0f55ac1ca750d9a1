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
use std::time::{Duration, Instant};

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

/// Watches the orchestrator from a background thread: when `fd` (the hand-over pipe) reaches
/// end of file or reports a hang-up, or the parent pid is no longer `parent`, it sets `stop`
/// (the process then ends its loop and cleans up) and, if the process is still there
/// `grace` later, exits it with status 3.
///
/// Lines that arrive on the pipe after the secret are passed to `lines` when given (the
/// world-server's control channel shares the pipe), else discarded.
///
/// End of file and lines wake the thread at once; the parent pid is looked at every
/// [`PARENT_CHECK`] (a fallback only: the pipe's write end is close-on-exec in the
/// orchestrator, so its end of file is what stops a process).
pub fn watch_parent(
    fd: RawFd,
    parent: u32,
    stop: &'static AtomicBool,
    grace: Duration,
    lines: Option<std::sync::mpsc::Sender<String>>,
) {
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
            tracing::warn!("the orchestrator is gone: stopping");
            stop.store(true, Ordering::SeqCst);
            let t0 = Instant::now();
            while t0.elapsed() < grace {
                std::thread::sleep(Duration::from_millis(20));
            }
            // Never block or panic here: stderr may be a full pipe nobody reads, and the main
            // thread may hold std's stdout/stderr locks or be inside its own exit (which is
            // what `std::process::exit` would wait on). So: one short write, only if the pipe
            // has room, then `_exit` (no handlers, no locks, no flush).
            write_if_room(
                2,
                b"the orchestrator is gone and the process did not stop in time: exiting\n",
            );
            // SAFETY: _exit ends the process at once; nothing of ours runs after it.
            unsafe { libc::_exit(3) }
        });
    if let Err(e) = spawned {
        tracing::warn!(error = %e, "could not start the parent watch");
    }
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

/// The world side's hand-over (world-server and hardware gateway alike): sets the
/// parent-death signal, reads the run secret (one hex line) from `fd`, then watches the pipe
/// ([`watch_parent`]): the lines after the secret (the control channel's answers) go to
/// `lines`; end of file sets `stop`.
pub fn take_run_secret(
    fd: RawFd,
    stop: &'static AtomicBool,
    grace: Duration,
    lines: std::sync::mpsc::Sender<String>,
) -> std::io::Result<crate::RunSecret> {
    let parent = set_parent_death_signal(libc::SIGTERM);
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
/// `default_filter` (e.g. `"warn"`). A second call (a test harness, a library user who set
/// up logging first) leaves the first subscriber in place.
pub fn init_logging(default_filter: &str) {
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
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
}
