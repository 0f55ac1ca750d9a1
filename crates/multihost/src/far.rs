//! Process actions on far agents, and their ends: what the orchestrator asks of the daemon
//! that runs a slot, and what the daemon reports back. One path for every origin: the
//! world's requests that need a process (a pause failure's SIGSTOP / SIGCONT, a scheduled
//! crash's SIGKILL and respawn) reach the orchestrator over the control channel
//! (`swarm_ipc::control`), the orchestrator's own (`--kill`, `--respawn-after`, the live
//! view's buttons) start there; [`swarm_fleet::supervisor::Fleet`] hands those of far slots
//! to a [`swarm_fleet::far::FarAgents`], which this module implements ([`FarHandle`]):
//!
//! * the actions go as [`Request::Agents`] on the daemon's control key, made by
//!   [`agent_call`] (the one function that sends them), from one worker thread per host, in
//!   the order they were submitted — those that queued up meanwhile in one request (a
//!   fleet's pause failures come in bursts) — never on the supervisor's thread;
//! * the daemon executes it on the run's thread, which holds the agents' processes
//!   (`crate::daemon`): a signal, a kill (reaped at once), or a respawn — the old process
//!   killed and reaped, its port in the table freed, generation g+1 spawned and handed
//!   the credential this side computes from the run secret (a [`Request::Credentials`],
//!   exactly as at the start), so the world verifies it like any other;
//! * the daemon reaps every agent of the run as soon as it ends (SIGCHLD) and publishes
//!   a [`DeathReport`] on `swarm/<run>/<h>/events`; the orchestrator subscribes, logs it
//!   and tells the world (`{"died":..}`), as for a local process.

use crate::{Link, Reply, Request};
use serde::{Deserialize, Serialize};
use std::sync::atomic::Ordering;
use std::time::Duration;
use swarm_fleet::far::{FarAct, FarAgents, FarEvent, FarEventSender};
use swarm_ipc::control::Sig;

/// How long the daemon may take to do one process action (a respawn spawns a process).
pub const ACT_TIMEOUT: Duration = Duration::from_secs(5);

/// Process actions on slots of a run, for the daemon that runs them: done in order (but the
/// old processes of the respawns among them end first, so that one clean-up of dead
/// ports serves them all).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AgentRequest {
    /// The world's run id (as in [`crate::StartRun::run`]).
    pub run: String,
    /// `(slot, what to do)`, in order.
    pub acts: Vec<(usize, AgentAct)>,
}

/// What came of one action of an [`AgentRequest`] (`Err`: why it could not be done).
pub type ActAnswer = std::result::Result<AgentReply, String>;

/// At most this many queued actions go in one request.
const MAX_BATCH: usize = 256;

/// What to do to a slot's process ([`FarAct`], as it travels).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum AgentAct {
    /// Send its live process this signal (if it has one).
    Signal(Sig),
    /// SIGKILL its live process and reap it.
    Kill,
    /// Kill and reap its process if it still runs, free its port in the table, and spawn
    /// generation `generation` (its credential follows in a [`Request::Credentials`]).
    Respawn {
        /// The fresh process's generation.
        generation: u32,
    },
}

impl From<FarAct> for AgentAct {
    fn from(a: FarAct) -> AgentAct {
        match a {
            FarAct::Signal(s) => AgentAct::Signal(s),
            FarAct::Kill => AgentAct::Kill,
            FarAct::Respawn { generation } => AgentAct::Respawn { generation },
        }
    }
}

/// An agent process that ended, as the daemon reaped it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ended {
    /// Its slot.
    pub slot: usize,
    /// Its generation.
    pub generation: u32,
    /// Its pid on the daemon's host.
    pub pid: u32,
    /// How it ended (`ExitStatus`'s text, e.g. `signal: 9 (SIGKILL)`).
    pub status: String,
    /// Whether it was told to stop: success (the run's end), or SIGINT/SIGTERM.
    pub told_to_stop: bool,
}

/// What the daemon publishes on `swarm/<run>/<h>/events` ([`crate::events_key`]) for every
/// agent process it reaps on its own (not those a [`AgentAct::Kill`] or
/// [`AgentAct::Respawn`] ended: their answer says so).
pub type DeathReport = Ended;

/// What came of one action of an [`AgentRequest`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum AgentReply {
    /// The signal went to the slot's live process (false: it had none).
    Signalled(bool),
    /// The slot's process, killed and reaped (`None`: it had none).
    Killed(Option<Ended>),
    /// The fresh process's pid, and the old one if it still ran (killed and reaped).
    Respawned {
        /// The process that ran before, if any.
        killed: Option<Ended>,
        /// The fresh process's pid.
        pid: u32,
    },
}

/// The run as the far actions need it: its id, secret (the credentials of fresh far
/// processes) and what a host needs to start its agents again (a rejoin).
pub(crate) struct RunInfo {
    pub run: swarm_ipc::RunId,
    pub secret: swarm_ipc::RunSecret,
    pub n_agents: usize,
    pub setup: String,
    pub realtime: Option<f64>,
}

/// A host's key file and key, as its requests are signed with (none: unsigned, refused).
pub(crate) type HostKey<'a> = Option<&'a (std::path::PathBuf, crate::Key)>;

/// Sends process actions to the daemon at the other end of `link`, signed with `key` (the
/// one place these requests are made); one answer per action.
pub(crate) fn agent_call(
    link: &Link,
    key: HostKey<'_>,
    req: AgentRequest,
    timeout: Duration,
) -> anyhow::Result<Vec<ActAnswer>> {
    let n = req.acts.len();
    match crate::hosts::call(link, key, &Request::Agents(req), timeout)? {
        Reply::Agents(r) if r.len() == n => Ok(r),
        other => anyhow::bail!(
            "host {}: unexpected answer to {n} process actions: {other:?}",
            link.endpoint
        ),
    }
}

/// Hands the credential lines of freshly spawned processes to the daemon of `link`.
pub(crate) fn hand_credentials(
    link: &Link,
    key: HostKey<'_>,
    run: &str,
    lines: Vec<(usize, String)>,
    timeout: Duration,
) -> anyhow::Result<()> {
    let req = Request::Credentials {
        run: run.into(),
        lines,
    };
    crate::hosts::call(link, key, &req, timeout).map(|_| ())
}

/// One far action, as queued for a host's worker.
pub(crate) struct Job {
    pub slot: usize,
    pub act: FarAct,
    pub by: &'static str,
}

/// A host's worker: takes the jobs as they come (those queued meanwhile in one request)
/// and does them on `link` until the queue closes; `lost` jobs fail at once.
pub(crate) fn work(
    link: &Link,
    key: HostKey<'_>,
    info: &RunInfo,
    jobs: std::sync::mpsc::Receiver<Job>,
    lost: impl Fn() -> bool,
    events: &FarEventSender,
) {
    while let Ok(first) = jobs.recv() {
        let mut batch = vec![first];
        batch.extend(jobs.try_iter().take(MAX_BATCH - 1));
        if lost() {
            for j in batch {
                let _ = events.send(FarEvent::Failed {
                    slot: j.slot,
                    act: j.act,
                    error: format!("host {} is lost", link.endpoint),
                });
            }
            continue;
        }
        do_jobs(link, key, info, batch, events);
    }
}

/// Does `jobs` on `link` in one request, and hands the respawned processes their
/// credentials; what came of each goes to `events`.
fn do_jobs(link: &Link, key: HostKey<'_>, info: &RunInfo, jobs: Vec<Job>, events: &FarEventSender) {
    let failed = |job: &Job, error: String| {
        tracing::warn!(agent = job.slot, act = job.act.name(), %error, host = %link.endpoint, "a far agent's action failed");
        let _ = events.send(FarEvent::Failed {
            slot: job.slot,
            act: job.act,
            error,
        });
    };
    let req = AgentRequest {
        run: info.run.as_str().into(),
        acts: jobs.iter().map(|j| (j.slot, j.act.into())).collect(),
    };
    let answers = match agent_call(link, key, req, ACT_TIMEOUT) {
        Ok(a) => a,
        Err(e) => {
            let e = format!("{e:#}");
            for j in &jobs {
                failed(j, e.clone());
            }
            return;
        }
    };
    let killed = |slot: usize, e: Ended, by: &'static str| FarEvent::Killed {
        slot,
        generation: e.generation,
        pid: Some(e.pid),
        by,
        status: Some(e.status),
    };
    // the fresh processes, reported once they have their credentials
    let mut spawned = Vec::new();
    for (job, answer) in jobs.iter().zip(answers) {
        let slot = job.slot;
        match (job.act, answer) {
            (_, Err(e)) => failed(job, e),
            (FarAct::Signal(_), Ok(AgentReply::Signalled(sent))) => {
                tracing::debug!(
                    agent = slot,
                    act = job.act.name(),
                    sent,
                    "far agent signalled"
                );
            }
            (FarAct::Kill, Ok(AgentReply::Killed(k))) => {
                if let Some(e) = k {
                    let _ = events.send(killed(slot, e, job.by));
                }
            }
            (FarAct::Respawn { generation }, Ok(AgentReply::Respawned { killed: k, pid })) => {
                if let Some(e) = k {
                    let _ = events.send(killed(slot, e, "respawn"));
                }
                spawned.push((job, generation, pid));
            }
            (_, Ok(other)) => failed(job, format!("unexpected answer: {other:?}")),
        }
    }
    if spawned.is_empty() {
        return;
    }
    let lines = spawned
        .iter()
        .map(|&(job, generation, pid)| {
            let cred = info.secret.credential(&info.run, job.slot, generation, pid);
            (job.slot, cred.to_line())
        })
        .collect();
    if let Err(e) = hand_credentials(link, key, info.run.as_str(), lines, ACT_TIMEOUT) {
        for (job, _, _) in spawned {
            failed(
                job,
                format!("handing the fresh process its credential: {e:#}"),
            );
        }
        return;
    }
    for (job, generation, pid) in spawned {
        let _ = events.send(FarEvent::Spawned {
            slot: job.slot,
            generation,
            pid,
            by: job.by,
        });
    }
}

/// The far slots' side of the orchestrator's Fleet ([`FarAgents`]): each action goes to the
/// worker of the host that runs the slot; a lost host's fail at once.
pub struct FarHandle {
    /// Not kept alive by the handle: once the run is over (the `Remote` finished) nothing
    /// is asked any more.
    pub(crate) shared: std::sync::Weak<crate::hosts::Shared>,
}

impl FarAgents for FarHandle {
    fn submit(&self, slot: usize, act: FarAct, by: &'static str) {
        let Some(sh) = self.shared.upgrade() else {
            return;
        };
        let Some(h) = sh.hosts.iter().position(|h| h.slots.contains(&slot)) else {
            let _ = sh.events.send(FarEvent::Failed {
                slot,
                act,
                error: "no host runs this slot".into(),
            });
            return;
        };
        let host = &sh.hosts[h];
        if host.lost.load(Ordering::SeqCst) {
            let _ = sh.events.send(FarEvent::Failed {
                slot,
                act,
                error: format!("host {} is lost", host.endpoint),
            });
            return;
        }
        let queued = host
            .jobs
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .as_ref()
            .is_some_and(|q| q.send(Job { slot, act, by }).is_ok());
        if !queued {
            let _ = sh.events.send(FarEvent::Failed {
                slot,
                act,
                error: format!(
                    "host {} takes no more requests (the run is over)",
                    host.endpoint
                ),
            });
        }
    }

    fn rejoin(&self, host: usize, slots: Vec<(usize, u32)>) {
        if let Some(sh) = self.shared.upgrade() {
            crate::hosts::start_rejoin(&sh, host, slots);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn process_actions_and_their_answers_survive_the_link() {
        let req = Request::Agents(AgentRequest {
            run: "r1".into(),
            acts: vec![
                (15, FarAct::Signal(Sig::Stop).into()),
                (16, FarAct::Kill.into()),
                (17, FarAct::Respawn { generation: 3 }.into()),
            ],
        });
        let text = serde_json::to_string(&req).unwrap();
        let Request::Agents(back) = serde_json::from_str(&text).unwrap() else {
            panic!("{text}")
        };
        assert_eq!(
            back.acts,
            vec![
                (15, AgentAct::Signal(Sig::Stop)),
                (16, AgentAct::Kill),
                (17, AgentAct::Respawn { generation: 3 })
            ]
        );
        let ended = Ended {
            slot: 16,
            generation: 0,
            pid: 4242,
            status: "signal: 9 (SIGKILL)".into(),
            told_to_stop: false,
        };
        let answers: Vec<ActAnswer> = vec![
            Ok(AgentReply::Signalled(true)),
            Ok(AgentReply::Killed(Some(ended.clone()))),
            Ok(AgentReply::Respawned {
                killed: None,
                pid: 7,
            }),
            Err("slot 99 is not run here".into()),
        ];
        let text = serde_json::to_string(&Reply::Agents(answers.clone())).unwrap();
        let Reply::Agents(back) = serde_json::from_str(&text).unwrap() else {
            panic!("{text}")
        };
        assert_eq!(back, answers);
        // a death report is the same record
        let report: DeathReport =
            serde_json::from_slice(&serde_json::to_vec(&ended).unwrap()).unwrap();
        assert_eq!(report, ended);
    }
}
