//! The agent side: opens the run's table, claims a port of its slot and talks to the world.

use std::time::{Duration, Instant};

use crate::admission::Credential;
use crate::domain::{RunId, TransportOptions};
use crate::error::{Result, TransportError};
use crate::links::{seq_gap, DownlinkFrame, TransportStats};
use crate::table::{Down, Slot, TableView, STATE_READY};
use crate::wire::{kind, phase, HeardWire, UplinkFrame};
use crate::world::table_path;

/// Opens the run's table, waiting until `deadline` for the world to create it; `only` maps
/// only that slot (an agent), `None` all of them (the relay's tap).
pub(crate) fn open_table(
    run: &RunId,
    opts: &TransportOptions,
    only: Option<usize>,
    deadline: Instant,
) -> Result<TableView> {
    let started = Instant::now();
    let path = table_path(run, opts);
    loop {
        if let Some(t) = TableView::open(&path, crate::relay::WIRE_FINGERPRINT, only)? {
            return Ok(t);
        }
        if Instant::now() >= deadline {
            return Err(TransportError::WorldNotFound {
                run: run.to_string(),
                waited_ms: started.elapsed().as_millis() as u64,
                detail: format!("no ready table at {}", path.display()),
            });
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Agent i's end of the transport.
///
/// It holds one port of its slot (a claim with its pid) and maps only the table's header and
/// its own slot; no descriptor stays open. Dropping it gives the port back.
pub struct AgentTransport {
    table: TableView,
    port: usize,
    claim: u64,
    run: RunId,
    agent: usize,
    stats: TransportStats,
    expect_down_seq: u64,
    next_up_seq: u64,
    scratch: Vec<HeardWire>,
}

impl AgentTransport {
    /// Opens agent `agent`'s slot of run `run` (waiting up to `opts.open_timeout` for the
    /// world to create the table), claims a port and sends the HELLO hand-shake uplink so the
    /// world knows this agent reads its downlinks.
    pub fn open(run: &RunId, agent: usize, opts: TransportOptions) -> Result<Self> {
        Self::open_with(run, agent, opts, None)
    }

    /// [`open`](Self::open) with the slot credential the orchestrator handed over: the HELLO
    /// carries it so that a world requiring credentials admits this process (see
    /// [`crate::admission`]).
    pub fn open_with(
        run: &RunId,
        agent: usize,
        opts: TransportOptions,
        credential: Option<Credential>,
    ) -> Result<Self> {
        let started = Instant::now();
        let deadline = started + opts.open_timeout;
        let table = open_table(run, &opts, Some(agent), deadline)?;
        let slot = table.slot(agent).ok_or(TransportError::NoSuchAgent {
            agent,
            n_agents: table.layout().n_agents,
        })?;
        let (port, claim) = slot
            .claim_port()
            .ok_or(TransportError::SlotTaken { agent })?;
        let mut me = AgentTransport {
            table,
            port,
            claim,
            run: run.clone(),
            agent,
            stats: TransportStats::default(),
            expect_down_seq: 0,
            next_up_seq: 0,
            scratch: Vec::new(),
        };
        let mut hello = UplinkFrame::new(0, phase::CONTROL, kind::HELLO);
        if let Some(c) = credential {
            hello.hello = c.hello();
        }
        // The port's ring is empty now; a HELLO that found it full (a previous holder's
        // frames the world has not read yet) is sent again until the open deadline.
        loop {
            me.next_up_seq = 0;
            if me.send(&hello)? {
                break;
            }
            if Instant::now() >= deadline {
                return Err(TransportError::WorldNotFound {
                    run: run.to_string(),
                    waited_ms: started.elapsed().as_millis() as u64,
                    detail: "the HELLO uplink found no room in the slot".into(),
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        me.notify_world()?;
        tracing::debug!(
            run = %run,
            agent,
            port,
            elapsed_ms = started.elapsed().as_millis() as u64,
            "agent transport open"
        );
        Ok(me)
    }

    fn slot(&self) -> Slot<'_> {
        self.table
            .slot(self.agent)
            .unwrap_or_else(|| unreachable!("the agent's own slot is mapped"))
    }

    /// This agent's index.
    pub fn agent(&self) -> usize {
        self.agent
    }

    /// The run id.
    pub fn run(&self) -> &RunId {
        &self.run
    }

    /// Counters so far.
    pub fn stats(&self) -> &TransportStats {
        &self.stats
    }

    /// Takes the next downlink frame if one is queued (non-blocking; for busy-wait loops).
    pub fn try_frame_into(&mut self, out: &mut DownlinkFrame) -> Result<bool> {
        let mut malformed = 0u64;
        let slot = self
            .table
            .slot(self.agent)
            .unwrap_or_else(|| unreachable!("the agent's own slot is mapped"));
        let got = slot.read_frame(
            self.port,
            |h, heard| {
                out.header = *h;
                out.beacons.clear();
                out.foragers.clear();
                malformed = 0;
                for rec in heard {
                    if let Some(b) = rec.as_beacon() {
                        out.beacons.push(b);
                    } else if let Some(f) = rec.as_forager() {
                        out.foragers.push(f);
                    } else {
                        malformed += 1;
                    }
                }
            },
            &mut self.scratch,
        );
        if let Down::Empty = got {
            return Ok(false);
        }
        self.stats.frames_received += 1;
        if malformed > 0 {
            self.stats.heard_malformed += malformed;
            tracing::warn!(
                agent = self.agent,
                malformed,
                "heard records with unknown tag"
            );
        }
        let lost = seq_gap(&mut self.expect_down_seq, out.header.seq);
        if lost > 0 {
            self.stats.frames_lost += lost;
            tracing::warn!(agent = self.agent, lost, "downlink frames lost");
        }
        Ok(true)
    }

    /// Waits up to `timeout` for the next downlink frame and copies it into `out` (reusing its
    /// vectors). Returns `false` on timeout. Sleeps on the slot's futex word only after a look
    /// that found nothing (announced first, so the world's notification cannot slip in
    /// between); a signal (SIGSTOP/SIGCONT of a paused robot, or any other) ends the sleep
    /// early and it looks again.
    pub fn wait_frame_into(&mut self, out: &mut DownlinkFrame, timeout: Duration) -> Result<bool> {
        let deadline = Instant::now() + timeout;
        loop {
            if self.try_frame_into(out)? {
                return Ok(true);
            }
            let now = Instant::now();
            if now >= deadline {
                self.stats.wait_timeouts += 1;
                return Ok(false);
            }
            self.slot().sleep_for_frame(self.port, deadline - now);
            if !self.slot().has_frame(self.port) && Instant::now() < deadline {
                self.stats.empty_wakeups += 1;
            }
        }
    }

    /// Like [`AgentTransport::wait_frame_into`] but returns an owned frame.
    pub fn wait_frame(&mut self, timeout: Duration) -> Result<Option<DownlinkFrame>> {
        let mut f = DownlinkFrame::default();
        Ok(self.wait_frame_into(&mut f, timeout)?.then_some(f))
    }

    /// Publishes an uplink (its `seq` is set here). Returns whether the world will get it
    /// (`false`: the world has ended the run, or its ring for this port is full; counted).
    /// Does not wake the world: call [`AgentTransport::notify_world`] (or use
    /// [`AgentTransport::send_and_notify`]).
    pub fn send(&mut self, frame: &UplinkFrame) -> Result<bool> {
        let mut f = *frame;
        f.seq = self.next_up_seq;
        self.next_up_seq += 1;
        let open = self.table.state() == STATE_READY;
        let written = open && self.slot().write_uplink(self.port, self.claim, &f);
        self.stats.uplinks_sent += 1;
        if !written {
            self.stats.uplinks_undelivered += 1;
            tracing::debug!(agent = self.agent, open, "uplink not taken");
        }
        Ok(written)
    }

    /// Wakes the world (it looks at this agent's slot first: a hint only).
    pub fn notify_world(&self) -> Result<()> {
        self.table.mark(0, self.agent);
        self.table.world_bell().ring();
        Ok(())
    }

    /// [`send`](Self::send) then [`notify_world`](Self::notify_world).
    pub fn send_and_notify(&mut self, frame: &UplinkFrame) -> Result<bool> {
        let delivered = self.send(frame)?;
        self.notify_world()?;
        Ok(delivered)
    }
}

impl Drop for AgentTransport {
    fn drop(&mut self) {
        // the port is free for the slot's next process at once
        self.slot().release_port(self.port, self.claim);
    }
}
