//! A Python robot as a [`Program`] of the robot process loop (`swarm_fleet::robot`): the
//! loop, the credential, the transport and the wire are the `swarm-agent`'s; only the
//! decisions come from Python. Each step's [`Input`] goes to the Python adapter
//! (`foraging_swarm.robot._Adapter.step`) as plain values; its answer — the robot's role
//! after the step, where it moves, what it broadcasts, its beacon memory — becomes the
//! controller's [`Output`] and [`Snapshot`], which the loop encodes like the swarm
//! controller's. Nothing here checks the values: the world validates the uplink (a NaN or
//! an over-fast move is rejected and counted there, as from any robot).

use anyhow::{anyhow, bail, Context, Result};
use pyo3::prelude::*;
use pyo3::types::{PyList, PyTuple};
use swarm_controller::setup::AgentSetup;
use swarm_controller::step::{Input, Output, Snapshot};
use swarm_controller::{
    initial_state, BeaconAction, BeaconMsg, ForagerAction, ForagerMsg, Foraging, Region, State,
    Trip, Vec2, MAX_LEGS,
};
use swarm_fleet::robot::Program;

/// What the Python adapter answered for one step.
struct Answer {
    role: State,
    velocity: Option<Vec2>,
    say: Option<([f64; 2], Vec2, bool)>,
    memory: Option<([f64; MAX_LEGS], [Vec2; MAX_LEGS])>,
    heading: Option<f64>,
}

/// A Python robot: its adapter object and what the world knows of it.
pub struct PyProgram {
    adapter: Py<PyAny>,
    snap: Snapshot,
    legs: usize,
}

/// A role's name as the Python side spells it: `"B"` (beacon), `"F1"`, `"F2"`, ….
fn role_name(s: State) -> &'static str {
    s.name()
}

fn role_of(name: &str) -> Result<State> {
    match name {
        "B" | "beacon" => Ok(State::Beacon),
        other => Foraging::try_from(other.to_string())
            .map(State::Forager)
            .map_err(|e| anyhow!("the robot's role: {e} (\"B\", \"F1\", \"F2\", …)")),
    }
}

fn vec2(t: (f64, f64)) -> Vec2 {
    Vec2::new(t.0, t.1)
}

impl PyProgram {
    /// Robot `id` of a run with `setup`: `adapter.start_robot(id, setup_json)` builds the
    /// user's robot.
    pub fn new(adapter: Py<PyAny>, setup: &AgentSetup, id: usize) -> Result<PyProgram> {
        let json = serde_json::to_string(setup).context("the agent setup as JSON")?;
        Python::attach(|py| {
            adapter
                .bind(py)
                .call_method1("start_robot", (id, json))
                .map(|_| ())
                .map_err(|e| python_error(py, e, "starting the robot"))
        })?;
        Ok(PyProgram {
            adapter,
            snap: Snapshot {
                state: initial_state(id as u64, &setup.controller),
                heading: 0.0,
                w: [0.0; MAX_LEGS],
                v: [Vec2::zeros(); MAX_LEGS],
            },
            legs: setup.controller.legs.clamp(2, MAX_LEGS),
        })
    }

    fn beacons<'py>(&self, py: Python<'py>, list: &[BeaconMsg]) -> PyResult<Bound<'py, PyList>> {
        let legs = self.legs;
        let items: Vec<Bound<'py, PyTuple>> = list
            .iter()
            .map(|b| {
                let w = PyTuple::new(py, &b.w[..legs])?;
                let v = PyTuple::new(py, b.v[..legs].iter().map(|v| (v.x, v.y)))?;
                PyTuple::new(py, [w.into_any(), v.into_any()])
            })
            .collect::<PyResult<_>>()?;
        PyList::new(py, items)
    }

    fn foragers<'py>(py: Python<'py>, list: &[ForagerMsg]) -> PyResult<Bound<'py, PyList>> {
        let items: Vec<_> = list
            .iter()
            .map(|f| {
                (
                    f.state.name(),
                    (f.delta[0], f.delta[1]),
                    (f.v.x, f.v.y),
                    f.in_region,
                )
            })
            .collect();
        PyList::new(py, items)
    }

    /// Calls the adapter's `step(phase, compass, in_nest, in_food, waypoints, beacons,
    /// foragers, own_on_air, role)` and reads its answer.
    fn ask(&self, phase: &str, region: Option<Region>, heard: Heard<'_>) -> Result<Answer> {
        Python::attach(|py| {
            let r = region.unwrap_or_default();
            let args = (
                phase,
                self.snap.heading,
                r.in_nest,
                r.in_food,
                r.waypoints,
                self.beacons(py, heard.beacons)?,
                Self::foragers(py, heard.foragers)?,
                heard.own_on_air,
                role_name(self.snap.state),
            );
            let answer = self.adapter.bind(py).call_method1("step", args)?;
            #[allow(clippy::type_complexity)]
            let (role, velocity, say, memory, heading): (
                String,
                Option<(f64, f64)>,
                Option<((f64, f64), (f64, f64), bool)>,
                Option<(Vec<f64>, Vec<(f64, f64)>)>,
                Option<f64>,
            ) = answer.extract()?;
            Ok::<_, PyErr>((role, velocity, say, memory, heading))
        })
        .map_err(|e| Python::attach(|py| python_error(py, e, "the robot's step")))
        .and_then(|(role, velocity, say, memory, heading)| {
            let memory = match memory {
                None => None,
                Some((w, v)) => {
                    if w.len() > MAX_LEGS || v.len() > MAX_LEGS {
                        bail!("the robot's memory holds at most {MAX_LEGS} legs");
                    }
                    let mut wa = [0.0; MAX_LEGS];
                    let mut va = [Vec2::zeros(); MAX_LEGS];
                    wa[..w.len()].copy_from_slice(&w);
                    for (slot, x) in va.iter_mut().zip(v) {
                        *slot = vec2(x);
                    }
                    Some((wa, va))
                }
            };
            Ok(Answer {
                role: role_of(&role)?,
                velocity: velocity.map(vec2),
                say: say.map(|(d, v, inside)| ([d.0, d.1], vec2(v), inside)),
                memory,
                heading,
            })
        })
    }

    /// A forager's phase-B decision from the answer (its role after it: `to`).
    fn forager_action(&self, a: &Answer) -> ForagerAction {
        match a.role {
            State::Beacon => ForagerAction::BecameBeacon,
            State::Forager(now) => ForagerAction::Move {
                broadcast: a.say.map(|(delta, v, in_region)| ForagerMsg {
                    state: now,
                    delta,
                    v,
                    in_region,
                }),
                velocity: a.velocity.unwrap_or_else(Vec2::zeros),
            },
        }
    }

    /// The trip a forager in `before` made by turning into `after` (its next leg's state).
    fn trip(&self, before: State, after: State) -> Option<Trip> {
        match (before, after) {
            (State::Forager(from), State::Forager(to))
                if to == from.next(self.legs) && to != from =>
            {
                Some(Trip { from, to })
            }
            _ => None,
        }
    }

    /// What the world learns of the robot after the answer.
    fn update(&mut self, a: &Answer, before: State) {
        if a.role == State::Beacon && !before.is_beacon() && a.memory.is_none() {
            // a fresh beacon starts with zeroed memory, as the controller's
            self.snap.w = [0.0; MAX_LEGS];
            self.snap.v = [Vec2::zeros(); MAX_LEGS];
        }
        if let Some((w, v)) = a.memory {
            self.snap.w = w;
            self.snap.v = v;
        }
        if let Some(h) = a.heading {
            self.snap.heading = h;
        }
        self.snap.state = a.role;
    }
}

/// What a step heard.
#[derive(Clone, Copy, Default)]
struct Heard<'a> {
    beacons: &'a [BeaconMsg],
    foragers: &'a [ForagerMsg],
    own_on_air: Option<f64>,
}

/// A Python exception as the robot's error: its traceback goes to stderr.
fn python_error(py: Python<'_>, e: PyErr, what: &str) -> anyhow::Error {
    let text = e.to_string();
    e.print(py);
    anyhow!("{what} raised {text}")
}

impl Program for PyProgram {
    fn start(&mut self, compass: f64) {
        if compass.is_finite() {
            self.snap.heading = compass;
        }
    }

    fn step(&mut self, input: &Input<'_>) -> Result<Output> {
        let before = self.snap.state;
        let mut out = Output::default();
        match *input {
            Input::ForagerAct { region, beacons } => {
                let heard = Heard {
                    beacons,
                    ..Heard::default()
                };
                let a = self.ask("act", Some(region), heard)?;
                out.forager = Some(self.forager_action(&a));
                self.update(&a, before);
            }
            Input::PostMove { compass, region } => {
                if compass.is_finite() {
                    self.snap.heading = compass;
                }
                let a = self.ask("moved", Some(region), Heard::default())?;
                out.trip = self.trip(before, a.role);
                self.update(&a, before);
            }
            Input::BeaconUpdate {
                foragers,
                beacons,
                own_on_air,
            } => {
                let heard = Heard {
                    beacons,
                    foragers,
                    own_on_air,
                };
                let a = self.ask("update", None, heard)?;
                out.beacon = Some(beacon_action(&a));
                self.update(&a, before);
            }
            Input::Pushed => {
                let a = self.ask("pushed", None, Heard::default())?;
                out.beacon = Some(beacon_action(&a));
                self.update(&a, before);
            }
            Input::Async {
                compass,
                region,
                beacons,
                foragers,
            } => {
                if compass.is_finite() {
                    self.snap.heading = compass;
                }
                let heard = Heard {
                    beacons,
                    foragers,
                    own_on_air: None,
                };
                let a = self.ask("async", Some(region), heard)?;
                match before {
                    State::Forager(_) => {
                        out.trip = self.trip(before, a.role);
                        out.forager = Some(self.forager_action(&a));
                    }
                    State::Beacon => out.beacon = Some(beacon_action(&a)),
                }
                self.update(&a, before);
            }
        }
        Ok(out)
    }

    fn snapshot(&self) -> Snapshot {
        self.snap
    }
}

/// A beacon's phase-C decision from the answer: it stays, moves, or turns forager.
fn beacon_action(a: &Answer) -> BeaconAction {
    BeaconAction {
        velocity: a.velocity,
        became_forager: match a.role {
            State::Forager(f) => Some(f),
            State::Beacon => None,
        },
    }
}

/// `foraging_swarm._native.robot_main(argv, adapter)`: run this process as agent slot
/// `--id` of run `--run` with the `swarm-agent`'s arguments (`argv[0]` is the program name),
/// the Python `adapter` deciding. Returns the process's exit status.
#[pyfunction]
pub fn robot_main(py: Python<'_>, argv: Vec<String>, adapter: Py<PyAny>) -> i32 {
    use clap::Parser;
    let args = match swarm_fleet::robot::RobotArgs::try_parse_from(&argv) {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { 2 } else { 0 };
        }
    };
    swarm_ipc::process::init_logging("warn");
    let result = py.detach(|| {
        swarm_fleet::robot::run_program(args, |setup, id| PyProgram::new(adapter, setup, id))
    });
    match result {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("swarm-agent (python): error: {e:#}");
            1
        }
    }
}
