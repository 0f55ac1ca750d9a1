//! The `[lab]` section of a run configuration: the roster (agent id → radio address), the
//! tracker's pose stream, the base-station link, the time scale, and (`[lab.emulator]`) what
//! the emulator plays. Parsed from the table `swarm_engine::config::Config::lab` carries;
//! unknown keys are rejected and every error names the file and the key.

use serde::{Deserialize, Serialize};
use swarm_engine::config::{Config, ConfigError};

/// How the gateway reaches the base station.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LinkKind {
    /// The GCtronic USB dongle (needs the `usb` cargo feature).
    Usb,
    /// The emulator's Unix socket at `lab.socket`.
    Emulator,
}

/// What the emulator plays (`[lab.emulator]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EmulatorConfig {
    /// Probability that one robot's transfer fails (status 2; the command is not applied).
    pub drop: f64,
    /// Extra wall delay before each IN packet (ms).
    pub delay_ms: f64,
    /// Probability that a robot is missing from a tracking frame.
    pub tracking_loss: f64,
    /// An emulated robot whose last command is older than this (simulated s) stops, as a
    /// robot left without a gateway should.
    pub command_timeout_s: f64,
    /// Tracking frames per simulated second.
    pub tracking_hz: f64,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        EmulatorConfig {
            drop: 0.0,
            delay_ms: 0.0,
            tracking_loss: 0.0,
            command_timeout_s: 0.5,
            tracking_hz: 50.0,
        }
    }
}

/// The `[lab]` section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabConfig {
    /// Radio address of agent `i`'s robot at index `i` (one per agent, distinct, non-zero).
    pub addresses: Vec<u16>,
    /// How packets reach the base station (default: the emulator's socket).
    #[serde(default = "default_link")]
    pub link: LinkKind,
    /// The emulator's socket (`link = "emulator"`).
    #[serde(default = "default_socket")]
    pub socket: String,
    /// Where the gateway listens for the tracker's pose datagrams.
    #[serde(default = "default_pose_listen")]
    pub pose_listen: String,
    /// Simulated seconds per wall second (1 with real robots; the emulator can run faster).
    #[serde(default = "one")]
    pub time_scale: f64,
    /// A robot without a tracked pose for this long (simulated s) is stale: its agent hears
    /// nothing and the robot is stopped.
    #[serde(default = "half")]
    pub pose_timeout_s: f64,
    /// A wheel command older than this (simulated s) is not sent again: the robot is stopped.
    #[serde(default = "half")]
    pub command_timeout_s: f64,
    /// Wheel speed (m/s) of the largest speed magnitude, 127.
    #[serde(default = "full_scale")]
    pub speed_full_scale: f64,
    /// IR reading = raw proximity value × this.
    #[serde(default = "one")]
    pub ir_scale: f64,
    /// How long (wall s) the gateway waits for a first pose of every robot.
    #[serde(default = "wait_poses")]
    pub wait_poses_s: f64,
    /// The emulator's `[lab.emulator]` settings.
    #[serde(default)]
    pub emulator: EmulatorConfig,
}

fn default_link() -> LinkKind {
    LinkKind::Emulator
}
fn default_socket() -> String {
    "/tmp/elisa3-emulator.sock".into()
}
fn default_pose_listen() -> String {
    "127.0.0.1:47011".into()
}
fn one() -> f64 {
    1.0
}
fn half() -> f64 {
    0.5
}
fn full_scale() -> f64 {
    0.6
}
fn wait_poses() -> f64 {
    10.0
}

fn err(file: &str, key: &str, rule: impl Into<String>) -> ConfigError {
    ConfigError {
        file: file.to_string(),
        key: format!("lab.{key}"),
        rule: rule.into(),
    }
}

impl LabConfig {
    /// The `[lab]` section of `cfg` (loaded from `file`), validated against it.
    pub fn of(cfg: &Config, file: &str) -> Result<LabConfig, ConfigError> {
        let Some(table) = cfg.lab.clone() else {
            return Err(ConfigError {
                file: file.to_string(),
                key: "lab".into(),
                rule: "the gateway and the emulator need a [lab] section (lab.addresses at least)"
                    .into(),
            });
        };
        let lab: LabConfig =
            serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
                let key = e.path().to_string();
                err(
                    file,
                    if key == "." { "-" } else { &key },
                    e.into_inner().message().to_string(),
                )
            })?;
        lab.validate(cfg, file)?;
        Ok(lab)
    }

    fn validate(&self, cfg: &Config, file: &str) -> Result<(), ConfigError> {
        let n = cfg.swarm.agents as usize;
        if self.addresses.len() != n {
            return Err(err(
                file,
                "addresses",
                format!(
                    "one radio address per agent: {} given, swarm.agents = {n}",
                    self.addresses.len()
                ),
            ));
        }
        let mut seen = std::collections::BTreeSet::new();
        for (i, &a) in self.addresses.iter().enumerate() {
            if a == 0 {
                return Err(err(
                    file,
                    "addresses",
                    format!("agent {i}: address 0 marks an empty slot"),
                ));
            }
            if !seen.insert(a) {
                return Err(err(
                    file,
                    "addresses",
                    format!("address {a} is given twice"),
                ));
            }
        }
        if cfg.world.model != swarm_engine::config::WorldModel::Elisa3 {
            return Err(ConfigError {
                file: file.to_string(),
                key: "world.model".into(),
                rule: "the gateway drives Elisa-3 robots: world.model must be \"elisa3\"".into(),
            });
        }
        let pos = |x: f64| x.is_finite() && x > 0.0;
        let prob = |x: f64| (0.0..=1.0).contains(&x);
        for (key, v) in [
            ("time_scale", self.time_scale),
            ("pose_timeout_s", self.pose_timeout_s),
            ("command_timeout_s", self.command_timeout_s),
            ("speed_full_scale", self.speed_full_scale),
            ("ir_scale", self.ir_scale),
            ("wait_poses_s", self.wait_poses_s),
            (
                "emulator.command_timeout_s",
                self.emulator.command_timeout_s,
            ),
            ("emulator.tracking_hz", self.emulator.tracking_hz),
        ] {
            if !pos(v) {
                return Err(err(file, key, "must be > 0 and finite"));
            }
        }
        if self.time_scale > 50.0 {
            return Err(err(
                file,
                "time_scale",
                "at most 50 (the base station cycle is 4 ms of wall time / scale)",
            ));
        }
        for (key, v) in [
            ("emulator.drop", self.emulator.drop),
            ("emulator.tracking_loss", self.emulator.tracking_loss),
        ] {
            if !prob(v) {
                return Err(err(file, key, "a probability: 0 ≤ p ≤ 1"));
            }
        }
        if !(self.emulator.delay_ms.is_finite() && (0.0..=1000.0).contains(&self.emulator.delay_ms))
        {
            return Err(err(file, "emulator.delay_ms", "0 ≤ delay ≤ 1000 ms"));
        }
        if self.pose_listen.parse::<std::net::SocketAddr>().is_err() {
            return Err(err(
                file,
                "pose_listen",
                "an address like \"127.0.0.1:47011\"",
            ));
        }
        // the motor rate: every motor tick's command must reach its robot before the next
        // (the motor loop turns on the spot assuming its command drives one tick)
        let (motor_hz, radio_hz) = (1.0 / cfg.elisa3.physics_dt, crate::packet::refresh_hz(n));
        if motor_hz > radio_hz * (1.0 + 1e-9) {
            return Err(ConfigError {
                file: file.to_string(),
                key: "elisa3.physics_dt".into(),
                rule: format!(
                    "the motor rate 1/physics_dt = {motor_hz} Hz is faster than the base \
                     station refreshes each of {n} robots (250/⌈N/4⌉ = {radio_hz} Hz): use a \
                     physics_dt of at least {} s that divides τ",
                    1.0 / radio_hz
                ),
            });
        }
        if self.link == LinkKind::Emulator && self.socket.is_empty() {
            return Err(err(file, "socket", "the emulator's socket path"));
        }
        Ok(())
    }

    /// Wall seconds between two base-station packets (4 ms / time scale).
    pub fn packet_period_wall(&self) -> f64 {
        crate::packet::PACKET_PERIOD_S / self.time_scale
    }

    /// Wheel speed (m/s) → signed speed magnitude −127..=127.
    pub fn speed_units(&self, mps: f64) -> i16 {
        if !mps.is_finite() {
            return 0;
        }
        let u = (mps / self.speed_full_scale * crate::packet::SPEED_MAX as f64).round();
        u.clamp(
            -(crate::packet::SPEED_MAX as f64),
            crate::packet::SPEED_MAX as f64,
        ) as i16
    }

    /// Signed speed magnitude → wheel speed (m/s).
    pub fn speed_mps(&self, units: i16) -> f64 {
        units as f64 / crate::packet::SPEED_MAX as f64 * self.speed_full_scale
    }
}
