//! A run's files outside shared memory, and the clean-up of earlier runs.
//!
//! Each `orchestrator run` has a folder `<tmp>/swarm-run-<run id>/` (the resolved config, the
//! world's ready file) with an `owner.lock` the orchestrator holds an exclusive `flock` on for
//! as long as it lives. [`RunDir`] removes the folder when dropped, so no folder outlives its
//! run however the run ends (error, signal); after a SIGKILL the lock is released by the
//! kernel and the next run's [`sweep_stale_runs`] removes the folder — and the run's shared-memory
//! files if no process of the run is alive any more. A folder whose lock is held belongs to a
//! live run and is never touched.

use anyhow::{Context, Result};
use std::fs::File;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::Duration;
use swarm_ipc::{RunId, TransportOptions};

const PREFIX: &str = "swarm-run-";
const LOCK: &str = "owner.lock";

/// Runs found without an orchestrator folder are purged only once their files are this old
/// (a run created by another tool has no folder; it may be starting right now).
const UNOWNED_MIN_AGE: Duration = Duration::from_secs(60);

/// The run's folder, removed on drop.
pub struct RunDir {
    path: PathBuf,
    _lock: File,
}

fn try_lock(f: &File) -> bool {
    // SAFETY: flock on a descriptor we own.
    unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) == 0 }
}

/// The folder of run `run`.
pub fn run_dir_of(run: &RunId) -> PathBuf {
    std::env::temp_dir().join(format!("{PREFIX}{}", run.as_str()))
}

impl RunDir {
    /// Creates the folder and takes its owner lock.
    pub fn create(run: &RunId) -> Result<RunDir> {
        let path = run_dir_of(run);
        std::fs::create_dir_all(&path).with_context(|| format!("creating {}", path.display()))?;
        let lock_path = path.join(LOCK);
        let lock = File::create(&lock_path)
            .with_context(|| format!("creating {}", lock_path.display()))?;
        if !try_lock(&lock) {
            anyhow::bail!("{} is locked by another process", lock_path.display());
        }
        Ok(RunDir { path, _lock: lock })
    }

    /// The folder's path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for RunDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// Whether `dir` (an orchestrator run folder) belongs to a run whose orchestrator is gone.
fn orphaned(dir: &Path) -> bool {
    let age = std::fs::metadata(dir)
        .and_then(|m| m.modified())
        .ok()
        .and_then(|t| t.elapsed().ok());
    if age.is_none_or(|a| a < Duration::from_secs(2)) {
        // just created: its owner may not hold the lock yet
        return false;
    }
    match File::open(dir.join(LOCK)) {
        Ok(f) => try_lock(&f),
        // a folder without a lock file: from an older version, or being created right now
        Err(_) => age.is_some_and(|a| a > UNOWNED_MIN_AGE),
    }
}

/// What [`sweep_stale_runs`] removed.
#[derive(Debug, Default)]
pub struct Swept {
    /// Orphaned run folders removed.
    pub folders: usize,
    /// Dead runs whose shared-memory files were removed.
    pub runs: usize,
    /// Shared-memory files removed.
    pub files: usize,
}

/// Removes what earlier runs left behind: folders of runs whose orchestrator is gone, and
/// the shared-memory files of every run whose processes are all gone (an orphaned folder's run at
/// once, a run without a folder once its files are a minute old). Never touches a run with a
/// live orchestrator or a live process of the run.
pub fn sweep_stale_runs() -> Swept {
    let opts = TransportOptions::default();
    let mut swept = Swept::default();
    let mut orphans = Vec::new();
    if let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let Some(id) = name.strip_prefix(PREFIX) else {
                continue;
            };
            let Ok(run) = RunId::new(id) else { continue };
            if orphaned(&e.path()) {
                orphans.push((run, e.path()));
            }
        }
    }
    // orphaned runs at once; runs without any folder only when old
    for (min_age, only) in [(Duration::ZERO, true), (UNOWNED_MIN_AGE, false)] {
        let purged = swarm_ipc::domain::sweep_stale_runs(&opts, min_age, |run| {
            if only {
                orphans.iter().any(|(r, _)| r == run)
            } else {
                !run_dir_of(run).exists()
            }
        });
        for (run, report) in purged {
            tracing::info!(run = %run, files = report.removed_files, "removed the files of a dead run");
            swept.runs += 1;
            swept.files += report.removed_files;
        }
    }
    for (run, dir) in orphans {
        // keep the folder while the run still has files (an agent of it still alive): the
        // next sweep retries
        let left = swarm_ipc::shm_leftovers(&run, &opts).unwrap_or_default();
        if left.is_empty() && std::fs::remove_dir_all(&dir).is_ok() {
            swept.folders += 1;
        }
    }
    swarm_ipc::domain::remove_root_base_if_empty(&opts);
    swept
}
