//! The emulator's core: base station + Elisa-3 robots + tracker in one value. It reads the
//! gateway's 64-byte OUT packets, drives the rapier2d bodies of
//! [`swarm_engine::elisa3::Elisa3World`] (the simulated world's own physics) from the decoded
//! wheel speeds, answers IN packets whose acks carry the simulated IR readings, and makes the
//! tracker's pose datagrams. Faults from `[lab.emulator]`: a slot's transfer fails with
//! probability `drop` (status 2, command not applied), a robot is missing from a tracking
//! frame with probability `tracking_loss`; a robot whose last command is older than
//! `command_timeout_s` stops (what a robot left without a gateway should do).

use crate::lab::LabConfig;
use crate::packet::{decode_out, encode_in, Ack, BLOCK_SENSORS, PACKET_SIZE, ROBOTS_PER_PACKET};
use crate::pose::{self, PoseRecord, MAX_RECORDS};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;
use std::collections::BTreeMap;
use swarm_engine::config::Config;
use swarm_engine::elisa3::{Elisa3Error, Elisa3World};

/// The blocks an emulated robot answers, in turn (proximity twice as often as the rest, as
/// the motor loop needs it most).
const BLOCK_CYCLE: [u8; 7] = [3, 4, 3, 4, 5, 6, 7];

/// What the emulator counted (its `--report`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct EmulatorReport {
    /// OUT packets decoded.
    pub packets: u64,
    /// OUT packets that did not decode.
    pub bad_packets: u64,
    /// Non-empty robot slots received.
    pub slots: u64,
    /// Slots failed on purpose (`drop`).
    pub slots_dropped: u64,
    /// Slots for an address no emulated robot has.
    pub unknown_address: u64,
    /// Robots stopped because their command went stale.
    pub timeout_stops: u64,
    /// Robot-ticks with the robot's centre outside the free space.
    pub outside_free: u64,
    /// Tracking frames made.
    pub tracking_frames: u64,
    /// Robots left out of a tracking frame on purpose (`tracking_loss`).
    pub tracking_lost: u64,
    /// Simulated time reached (s).
    pub sim_time_s: f64,
    /// Wheel commands (speed units, [left, right]) per robot at the end.
    pub final_wheels: Vec<[i16; 2]>,
}

/// The emulated base station, robots and tracker.
pub struct Emulator {
    /// The simulated robots' physics.
    pub world: Elisa3World,
    lab: LabConfig,
    index: BTreeMap<u16, usize>,
    /// Applied command (units) and the simulated time it was applied.
    cmd: Vec<([i16; 2], f64)>,
    block: Vec<usize>,
    rng: Pcg64Mcg,
    next_frame: f64,
    /// What it counted so far.
    pub report: EmulatorReport,
}

impl Emulator {
    /// The robots of `cfg` in formation at the nest, all free to move, wheels stopped.
    pub fn new(cfg: &Config, lab: &LabConfig) -> Result<Emulator, Elisa3Error> {
        let n = lab.addresses.len();
        let world = Elisa3World::new(&cfg.geometry(), n, &cfg.elisa3, cfg.run.seed)?;
        Ok(Emulator {
            world,
            lab: lab.clone(),
            index: lab
                .addresses
                .iter()
                .enumerate()
                .map(|(i, &a)| (a, i))
                .collect(),
            cmd: vec![([0, 0], 0.0); n],
            block: vec![0; n],
            rng: Pcg64Mcg::seed_from_u64(cfg.run.seed ^ 0xE1_15A3),
            next_frame: 0.0,
            report: EmulatorReport {
                final_wheels: vec![[0, 0]; n],
                ..EmulatorReport::default()
            },
        })
    }

    /// The applied wheel command of robot `i` (speed units, [left, right]).
    pub fn wheels_units(&self, i: usize) -> [i16; 2] {
        self.cmd[i].0
    }

    fn ack_for(&mut self, i: usize) -> Ack {
        let kind = BLOCK_CYCLE[self.block[i] % BLOCK_CYCLE.len()];
        self.block[i] += 1;
        let raw = |v: f64| (v / self.lab.ir_scale).round().clamp(0.0, u16::MAX as f64) as u16;
        match kind {
            3 | 4 => {
                let ir = self.world.read_ir(i, self.world.ticks());
                if kind == 3 {
                    Ack::Proximity {
                        prox: std::array::from_fn(|k| raw(ir[BLOCK_SENSORS[k]])),
                        flags: 0,
                    }
                } else {
                    Ack::Ground {
                        prox4: raw(ir[4]),
                        ground: [0; 4],
                        acc_x: 0,
                        acc_y: 0,
                        tv_remote: 0,
                    }
                }
            }
            5 => Ack::Ambient {
                ambient: [0; 7],
                selector: 0,
            },
            6 => Ack::AmbientGround {
                ambient4: 0,
                ground_ambient: [0; 4],
                acc_z: 64,
                battery: 900,
                heading_half: 0,
            },
            _ => {
                let (p, h) = self.world.pose(i);
                Ack::Odometry {
                    left_steps: 0,
                    right_steps: 0,
                    theta_decideg: (h.to_degrees() * 10.0).round() as i16,
                    x: (p.x * 1000.0).round() as i16,
                    y: (p.y * 1000.0).round() as i16,
                    gyro_z: 0,
                }
            }
        }
    }

    /// Answer one OUT packet: apply the commands that get through, fill the acks.
    /// `changed` gets `(robot, [left, right])` for every command that changed.
    pub fn handle(
        &mut self,
        out: &[u8; PACKET_SIZE],
        changed: &mut Vec<(usize, [i16; 2])>,
    ) -> [u8; PACKET_SIZE] {
        changed.clear();
        let mut acks = [Ack::Sent; ROBOTS_PER_PACKET];
        let Ok(p) = decode_out(out) else {
            self.report.bad_packets += 1;
            return encode_in(&acks);
        };
        self.report.packets += 1;
        let now = self.world.time();
        for (s, slot) in p.slots.iter().enumerate() {
            let Some(slot) = slot else { continue };
            self.report.slots += 1;
            let Some(&i) = self.index.get(&slot.address) else {
                self.report.unknown_address += 1;
                acks[s] = Ack::Failed;
                continue;
            };
            if self.lab.emulator.drop > 0.0 && self.rng.random::<f64>() < self.lab.emulator.drop {
                self.report.slots_dropped += 1;
                acks[s] = Ack::Failed;
                continue;
            }
            let w = [slot.command.left, slot.command.right];
            if w != self.cmd[i].0 {
                changed.push((i, w));
            }
            self.cmd[i] = (w, now);
            self.world
                .set_wheels(i, self.lab.speed_mps(w[0]), self.lab.speed_mps(w[1]));
            acks[s] = self.ack_for(i);
        }
        encode_in(&acks)
    }

    /// One physics tick; stale commands stop their robots (`stopped` gets them).
    pub fn step(&mut self, stopped: &mut Vec<usize>) {
        stopped.clear();
        let now = self.world.time();
        for i in 0..self.cmd.len() {
            let (w, at) = self.cmd[i];
            if w != [0, 0] && now - at > self.lab.emulator.command_timeout_s {
                self.cmd[i].0 = [0, 0];
                self.world.set_wheels(i, 0.0, 0.0);
                self.report.timeout_stops += 1;
                stopped.push(i);
            }
        }
        self.world.step();
        let geo = self.world.geometry();
        let outside = (0..self.cmd.len())
            .filter(|&i| !geo.is_free(self.world.position(i)))
            .count();
        self.report.outside_free += outside as u64;
        self.report.sim_time_s = self.world.time();
    }

    /// The pose datagrams of a tracking frame, if one is due at the current simulated time.
    pub fn tracking_frame(&mut self) -> Vec<Vec<u8>> {
        let t = self.world.time();
        if t + 1e-12 < self.next_frame {
            return Vec::new();
        }
        self.next_frame = t + 1.0 / self.lab.emulator.tracking_hz;
        self.report.tracking_frames += 1;
        let mut recs = Vec::with_capacity(self.cmd.len());
        for (i, &a) in self.lab.addresses.iter().enumerate() {
            if self.lab.emulator.tracking_loss > 0.0
                && self.rng.random::<f64>() < self.lab.emulator.tracking_loss
            {
                self.report.tracking_lost += 1;
                continue;
            }
            let (p, h) = self.world.pose(i);
            recs.push(PoseRecord {
                id: a as u32,
                x: p.x,
                y: p.y,
                theta: h,
            });
        }
        recs.chunks(MAX_RECORDS)
            .map(|c| pose::encode(t, c))
            .collect()
    }

    /// The final report, with every robot's last wheel command.
    pub fn finish(&mut self) -> EmulatorReport {
        for i in 0..self.cmd.len() {
            self.report.final_wheels[i] = self.cmd[i].0;
        }
        self.report.clone()
    }
}
