//! The agent side: opens the services the world created for agent i.

use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::prelude::*;

use crate::admission::Credential;
use crate::domain::{
    create_node, finalize_if_idle, iceoryx_config, iox_service_name, node_name_of_agent, Role,
    RunId, ServiceKind, TransportOptions,
};
use crate::error::{iox_err, Result, TransportError};
use crate::links::{
    seq_gap, wait_readable, DownService, DownSub, DownlinkFrame, TransportStats, UpPub, UpService,
    Wake, WakeListener, WakeNotifier,
};
use crate::wire::{kind, phase, HeardWire, UplinkFrame};

struct AgentInner {
    ports: AgentPorts,
    world_wake: WakeNotifier,
    _world_wake_service: Wake,
    _node: Node<ipc::Service>,
}

/// Agent i's end of the transport. Not `Send` (iceoryx2 `ipc::Service` ports are not).
///
/// The node never scans for dead nodes (creation, destruction and service open all have the
/// cleanup flags off): that is the world's job, and it keeps start-up at a few ms even with
/// a thousand live agents.
pub struct AgentTransport {
    inner: Option<AgentInner>,
    run: RunId,
    agent: usize,
    opts: TransportOptions,
    config: Config,
    stats: TransportStats,
    expect_down_seq: u64,
    next_up_seq: u64,
}

pub(crate) fn retry_open<T, E: std::fmt::Debug>(
    run: &RunId,
    what: &str,
    deadline: Instant,
    mut open: impl FnMut() -> std::result::Result<T, E>,
) -> Result<T> {
    let start = Instant::now();
    loop {
        match open() {
            Ok(v) => return Ok(v),
            Err(e) => {
                if Instant::now() >= deadline {
                    return Err(TransportError::WorldNotFound {
                        run: run.to_string(),
                        waited_ms: start.elapsed().as_millis() as u64,
                        detail: format!("{what}: {e:?}"),
                    });
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        }
    }
}

/// An agent's ends of its three services: downlink subscriber, uplink publisher, wake
/// listener, and the services they keep alive.
pub(crate) struct AgentPorts {
    pub down: DownSub,
    pub up: UpPub,
    pub wake: WakeListener,
    // the services outlive the ports on them (fields drop in order)
    _down_service: DownService,
    _up_service: UpService,
    _wake_service: Wake,
}

/// Opens agent `agent`'s three services (downlink, uplink, wake) as the world created them,
/// retrying until `deadline`, and creates the agent's ports on them: the agent's side of the
/// contract, shared with the cross-host relay's tap ([`crate::relay`]), which stands in for
/// remote agents (`who` names the latter in errors, e.g. "tap's ").
pub(crate) fn open_agent_ports(
    node: &Node<ipc::Service>,
    run: &RunId,
    agent: usize,
    deadline: Instant,
    who: &str,
) -> Result<AgentPorts> {
    let name = iox_service_name(run, ServiceKind::Downlink(agent))?;
    let down_service = retry_open(run, "downlink service", deadline, || {
        node.service_builder(&name)
            .publish_subscribe::<[HeardWire]>()
            .user_header::<crate::wire::DownlinkHeader>()
            .enable_safe_overflow(false)
            .open()
    })?;
    let name = iox_service_name(run, ServiceKind::Uplink(agent))?;
    let up_service = retry_open(run, "uplink service", deadline, || {
        node.service_builder(&name)
            .publish_subscribe::<UplinkFrame>()
            .enable_safe_overflow(false)
            .open()
    })?;
    let name = iox_service_name(run, ServiceKind::AgentWake(agent))?;
    let wake_service = retry_open(run, "wake service", deadline, || {
        node.service_builder(&name).event().open()
    })?;
    let ctx = |what: &str| format!("creating the {who}{what} of agent {agent}");
    let down = down_service
        .subscriber_builder()
        .create()
        .map_err(|e| iox_err(ctx("downlink subscriber"), e))?;
    let up = up_service
        .publisher_builder()
        .max_loaned_samples(1)
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| iox_err(ctx("uplink publisher"), e))?;
    let wake = wake_service
        .listener_builder()
        .create()
        .map_err(|e| iox_err(ctx("wake listener"), e))?;
    Ok(AgentPorts {
        down,
        up,
        wake,
        _down_service: down_service,
        _up_service: up_service,
        _wake_service: wake_service,
    })
}

impl AgentTransport {
    /// Opens agent `agent`'s services of run `run` (waiting up to `opts.open_timeout` for the
    /// world to create them), creates the ports and sends the HELLO hand-shake uplink so the
    /// world knows this agent's downlink subscriber exists.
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
        let config = iceoryx_config(run, &opts, Role::Agent)?;
        let node = create_node(
            &config,
            &node_name_of_agent(agent),
            &format!("the node of agent {agent}"),
        )?;

        let name = iox_service_name(run, ServiceKind::WorldWake)?;
        let world_wake_service = retry_open(run, "world wake service", deadline, || {
            node.service_builder(&name).event().open()
        })?;
        let ports = open_agent_ports(&node, run, agent, deadline, "")?;

        let world_wake = world_wake_service
            .notifier_builder()
            .default_event_id(EventId::new(agent))
            .create()
            .map_err(|e| iox_err(format!("creating the world notifier of agent {agent}"), e))?;

        let mut me = AgentTransport {
            inner: Some(AgentInner {
                ports,
                world_wake,
                _world_wake_service: world_wake_service,
                _node: node,
            }),
            run: run.clone(),
            agent,
            opts,
            config,
            stats: TransportStats::default(),
            expect_down_seq: 0,
            next_up_seq: 0,
        };
        let mut hello = UplinkFrame::new(0, phase::CONTROL, kind::HELLO);
        if let Some(c) = credential {
            hello.hello = c.hello();
        }
        // The world creates its uplink subscriber just after the services: a HELLO that
        // reached nobody is sent again (as sequence number 0) until the open deadline.
        loop {
            me.next_up_seq = 0;
            if me.send(&hello)? {
                break;
            }
            if Instant::now() >= deadline {
                return Err(TransportError::WorldNotFound {
                    run: run.to_string(),
                    waited_ms: started.elapsed().as_millis() as u64,
                    detail: "the HELLO uplink reached no world subscriber".into(),
                });
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        me.notify_world()?;
        tracing::debug!(
            run = %run,
            agent,
            elapsed_ms = started.elapsed().as_millis() as u64,
            "agent transport open"
        );
        Ok(me)
    }

    fn inner(&self) -> &AgentInner {
        // `inner` is only `None` inside `drop`.
        self.inner
            .as_ref()
            .unwrap_or_else(|| unreachable!("used after drop"))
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
        let sample =
            self.inner().ports.down.receive().map_err(|e| {
                iox_err(format!("receiving the downlink of agent {}", self.agent), e)
            })?;
        let Some(sample) = sample else {
            return Ok(false);
        };
        out.header = *sample.user_header();
        out.beacons.clear();
        out.foragers.clear();
        let mut malformed = 0u64;
        for heard in sample.payload() {
            if let Some(b) = heard.as_beacon() {
                out.beacons.push(b);
            } else if let Some(f) = heard.as_forager() {
                out.foragers.push(f);
            } else {
                malformed += 1;
            }
        }
        drop(sample);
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
    /// vectors). Returns `false` on timeout. Checks the queue before every sleep and, after a
    /// timed-out sleep, polls the listener and the queue once more (NOTES' wake workaround).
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
            let listener = &self.inner().ports.wake;
            // Take a wake-up that is already pending first (it clears the "notified, socket
            // empty" state iceoryx2 can leave behind, see `WorldTransport::wait_any`), then
            // sleep on the socket and take the wake-up without blocking (see
            // `wait_readable`). A signal (SIGSTOP/SIGCONT of a paused robot, or any other)
            // ends the sleep early: not an error, just look again.
            match listener.try_wait(|_| {}) {
                Ok(0) | Err(ListenerWaitError::InterruptSignal) => {}
                Ok(_) => continue,
                Err(e) => return Err(iox_err("taking the agent's pending wake-up", e)),
            }
            let woke = wait_readable(listener, deadline - now, None);
            let n = match listener.try_wait(|_| {}) {
                Ok(n) => n,
                Err(ListenerWaitError::InterruptSignal) => 0,
                Err(e) => return Err(iox_err("taking the agent's wake-up", e)),
            };
            if n > 0 && !woke {
                self.stats.late_events += 1;
            } else if n == 0 && Instant::now() < deadline {
                self.stats.empty_wakeups += 1;
            }
        }
    }

    /// Like [`AgentTransport::wait_frame_into`] but returns an owned frame.
    pub fn wait_frame(&mut self, timeout: Duration) -> Result<Option<DownlinkFrame>> {
        let mut f = DownlinkFrame::default();
        Ok(self.wait_frame_into(&mut f, timeout)?.then_some(f))
    }

    /// Publishes an uplink (its `seq` is set here). Returns whether the world's subscriber got
    /// it (`false`: world gone or its queue for this agent full; counted). Does not wake the
    /// world: call [`AgentTransport::notify_world`] (or use [`AgentTransport::send_and_notify`]).
    pub fn send(&mut self, frame: &UplinkFrame) -> Result<bool> {
        let mut f = *frame;
        f.seq = self.next_up_seq;
        self.next_up_seq += 1;
        let receivers = self
            .inner()
            .ports
            .up
            .send_copy(f)
            .map_err(|e| iox_err(format!("sending the uplink of agent {}", self.agent), e))?;
        self.stats.uplinks_sent += 1;
        if receivers == 0 {
            self.stats.uplinks_undelivered += 1;
            tracing::debug!(agent = self.agent, "uplink reached no subscriber");
        }
        Ok(receivers > 0)
    }

    /// Wakes the world (event id = this agent's index, a hint only).
    pub fn notify_world(&self) -> Result<()> {
        self.inner()
            .world_wake
            .notify()
            .map_err(|e| iox_err(format!("notifying the world from agent {}", self.agent), e))?;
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
        if let Some(inner) = self.inner.take() {
            drop(inner);
            // the last one out (normally the world) finalizes; cheap when others remain
            finalize_if_idle(&self.run, &self.opts, &self.config);
        }
    }
}
