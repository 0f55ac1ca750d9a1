//! The robot-side motor loop of an Elisa-3 (thesis 5.1.3): turn on the spot to the commanded
//! heading, then drive straight; Algorithm 6 (collision avoidance on the IR proximity
//! sensors) runs at every physics tick while driving.
//!
//! Pure: no I/O, no clock, no randomness. The host calls [`Reflex::tick`] once per physics
//! tick (`ReflexParams::dt`, 62.5 ms by default) with the controller's chosen heading, the compass and the
//! eight IR readings, and applies the two wheel speeds it returns.
//!
//! # Conventions
//!
//! * Headings and the compass are world-frame angles in radians, **counter-clockwise
//!   positive**, 0 along +x (the same as the controller's α and `atan2(y, x)`).
//! * The IR sensors are numbered **clockwise** seen from above: ps0 faces forward, ps_k looks
//!   along `heading − k·45°`, so ps2 points to the robot's right, ps4 backwards and ps6 left.
//! * "Turn left" means counter-clockwise: it **adds** to the heading; "turn right" subtracts.
//! * Wheel speeds are `[left, right]` in m/s, positive forward. A body moving with wheel speeds
//!   (l, r) has forward speed `(l + r)/2` and yaw rate `(r − l)/track` (counter-clockwise
//!   positive), so `r > l` turns left.
//!
//! # Behaviour
//!
//! The reflex keeps a *travel heading*: the direction it wants to move along. A new command
//! (a `target_heading` that differs bitwise from the one of the previous call) replaces it;
//! repeating the same value means "keep going", so the changes made by Algorithm 6 persist
//! until the controller commands again. The controller never sees the travel heading: it reads
//! where the robot actually went from the compass.
//!
//! Each tick:
//! 1. With `reverse` on, the robot drives **backwards** when the travel heading is more than
//!    90° from where it faces (the four movements of 5.1.3: turn left, turn right, forward,
//!    backward); it then aligns its *rear* with the travel heading.
//! 2. If the facing error exceeds `heading_tolerance`, it turns on the spot (yaw rate
//!    `error/dt`, capped at `turn_rate`, so it lands on the heading without overshoot).
//! 3. Otherwise it is driving, and Algorithm 6 looks at the sensors of the driving direction
//!    (first trigger wins): forwards ps1 → turn 10° left, else ps7 → 10° right, else ps0 →
//!    180°; backwards ps5 → 10° left, else ps3 → 10° right, else ps4 → 180°. A trigger changes
//!    the travel heading; if the robot is then no longer aligned it turns this tick instead of
//!    driving (so it never drives into an obstacle its driving-side sensors see). A 180° turn
//!    with `reverse` on simply flips the driving direction.
//! 4. Driving: speed ±v0 with a small heading-holding correction (below `heading_tolerance/dt`).

use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, PI};

use crate::controller::wrap_angle;

/// The motor command (heading, speed) of a velocity the controller chose: what the robot
/// side drives until the controller decides again.
pub fn command_of(vx: f64, vy: f64) -> (f64, f64) {
    let speed = (vx * vx + vy * vy).sqrt();
    if speed.is_finite() && speed > 0.0 {
        (vy.atan2(vx), speed)
    } else {
        (0.0, 0.0)
    }
}

/// Parameters of the motor loop. Angles in radians, speeds in m/s, times in s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReflexParams {
    /// v0, driving speed (m/s).
    pub v0: f64,
    /// Largest yaw rate of an on-the-spot turn (rad/s). The default 12 rad/s needs wheel
    /// speeds of ±0.245 m/s (with the 0.0408 m track), about v0.
    pub turn_rate: f64,
    /// The robot drives once its facing is within this of the travel heading (rad).
    pub heading_tolerance: f64,
    /// A sensor triggers when its reading exceeds this (Algorithm 6; ≈ 3.7 cm).
    pub trigger_threshold: f64,
    /// The small avoidance turn of Algorithm 6 (rad; 10°).
    pub avoid_turn: f64,
    /// Distance between the wheels (m).
    pub wheel_track: f64,
    /// Wheel speeds are clamped to ±this (m/s).
    pub max_wheel_speed: f64,
    /// Period of [`Reflex::tick`] (s): the physics step (1/16 s, the divisor of τ = 1 s
    /// nearest to the specification's 64 ms).
    pub dt: f64,
    /// Drive backwards when the travel heading is behind the robot (see the module docs).
    pub reverse: bool,
}

impl Default for ReflexParams {
    fn default() -> Self {
        ReflexParams {
            v0: 0.25,
            turn_rate: 12.0,
            heading_tolerance: 5f64.to_radians(),
            trigger_threshold: 50.0,
            avoid_turn: 10f64.to_radians(),
            wheel_track: 0.0408,
            max_wheel_speed: 0.6,
            dt: 0.0625,
            reverse: true,
        }
    }
}

impl ReflexParams {
    /// The motor loop of a robot driving at `v0` (m/s), ticking every `dt` s, with wheel
    /// track `track` (m), wheels ≤ `max_wheel` m/s and IR trigger `trigger`.
    pub fn for_robot(v0: f64, dt: f64, track: f64, max_wheel: f64, trigger: f64) -> ReflexParams {
        ReflexParams {
            v0,
            dt,
            wheel_track: track,
            max_wheel_speed: max_wheel,
            trigger_threshold: trigger,
            ..ReflexParams::default()
        }
    }

    /// Every rule broken as (key, rule), in a fixed order; empty when valid.
    pub fn validate(&self) -> Vec<(&'static str, String)> {
        let mut e = Vec::new();
        let mut pos = |key: &'static str, x: f64| {
            if !(x.is_finite() && x > 0.0) {
                e.push((key, format!("must be > 0 and finite (got {x})")));
            }
        };
        pos("v0", self.v0);
        pos("turn_rate", self.turn_rate);
        pos("heading_tolerance", self.heading_tolerance);
        pos("trigger_threshold", self.trigger_threshold);
        pos("avoid_turn", self.avoid_turn);
        pos("wheel_track", self.wheel_track);
        pos("max_wheel_speed", self.max_wheel_speed);
        pos("dt", self.dt);
        if self.heading_tolerance.is_finite() && self.heading_tolerance >= FRAC_PI_2 {
            e.push(("heading_tolerance", "must be < π/2".to_string()));
        }
        e
    }
}

/// What the robot did in its last tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Motion {
    /// Standing still (not driving, or a non-finite input).
    Stand,
    /// Turning on the spot.
    Turn,
    /// Driving forwards.
    Forward,
    /// Driving backwards.
    Backward,
}

/// Which rule of Algorithm 6 fired in the last tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Avoidance {
    /// The sensor index (0..8) that triggered.
    pub sensor: usize,
    /// The change of travel heading (rad): +avoid_turn, −avoid_turn or π.
    pub turn: f64,
}

/// The motor-loop state of one robot.
#[derive(Clone, Debug)]
pub struct Reflex {
    params: ReflexParams,
    /// Bits of the last commanded heading (None: no command yet, or standing).
    last_target: Option<u64>,
    /// The heading the robot wants to travel along (world frame, wrapped).
    travel: f64,
    motion: Motion,
    avoidance: Option<Avoidance>,
}

/// Algorithm 6 for one driving direction: (sensor, turn) pairs, first trigger wins.
fn rules(backward: bool, small: f64) -> [(usize, f64); 3] {
    if backward {
        [(5, small), (3, -small), (4, PI)]
    } else {
        [(1, small), (7, -small), (0, PI)]
    }
}

impl Reflex {
    /// A motor loop with `params`, standing still, with no target yet.
    pub fn new(params: ReflexParams) -> Reflex {
        Reflex {
            params,
            last_target: None,
            travel: 0.0,
            motion: Motion::Stand,
            avoidance: None,
        }
    }

    /// Its parameters.
    pub fn params(&self) -> &ReflexParams {
        &self.params
    }

    /// The heading the robot currently wants to travel along (after Algorithm 6).
    pub fn travel_heading(&self) -> f64 {
        self.travel
    }

    /// What the last tick did.
    pub fn motion(&self) -> Motion {
        self.motion
    }

    /// The Algorithm 6 rule that fired in the last tick, if any.
    pub fn avoidance(&self) -> Option<Avoidance> {
        self.avoidance
    }

    /// One tick at the default speed v0 (`drive = false`: stand still, as a beacon does).
    /// Returns `[left, right]` wheel speeds in m/s.
    pub fn tick(
        &mut self,
        target_heading: f64,
        compass: f64,
        ir: &[f64; 8],
        drive: bool,
    ) -> [f64; 2] {
        let speed = if drive { self.params.v0 } else { 0.0 };
        self.tick_at(target_heading, compass, ir, speed)
    }

    /// One tick driving at `speed` m/s (e.g. v_b0 for a moving beacon); `speed <= 0` (or NaN)
    /// stands still and forgets the command, so the next call's heading is a new command.
    pub fn tick_at(
        &mut self,
        target_heading: f64,
        compass: f64,
        ir: &[f64; 8],
        speed: f64,
    ) -> [f64; 2] {
        self.avoidance = None;
        if speed.is_nan() || speed <= 0.0 || !target_heading.is_finite() || !compass.is_finite() {
            self.last_target = None;
            self.motion = Motion::Stand;
            return [0.0, 0.0];
        }
        let p = &self.params;
        if self.last_target != Some(target_heading.to_bits()) {
            self.last_target = Some(target_heading.to_bits());
            self.travel = wrap_angle(target_heading);
        }
        // facing error and driving direction
        let facing = |travel: f64| -> (f64, bool) {
            let e = wrap_angle(travel - compass);
            if p.reverse && e.abs() > FRAC_PI_2 {
                (wrap_angle(travel + PI - compass), true)
            } else {
                (e, false)
            }
        };
        let (mut err, mut backward) = facing(self.travel);
        if err.abs() <= p.heading_tolerance {
            // driving: Algorithm 6 on the sensors of the driving direction
            let fired = rules(backward, p.avoid_turn)
                .into_iter()
                .find(|&(k, _)| ir[k] > p.trigger_threshold);
            if let Some((sensor, turn)) = fired {
                self.travel = wrap_angle(self.travel + turn);
                self.avoidance = Some(Avoidance { sensor, turn });
                (err, backward) = facing(self.travel);
            }
        }
        let max_w = p.turn_rate;
        let omega = (err / p.dt).clamp(-max_w, max_w);
        let (v, w) = if err.abs() > p.heading_tolerance {
            self.motion = Motion::Turn;
            (0.0, omega)
        } else if backward {
            self.motion = Motion::Backward;
            (-speed, omega)
        } else {
            self.motion = Motion::Forward;
            (speed, omega)
        };
        let half = 0.5 * w * p.wheel_track;
        let m = p.max_wheel_speed;
        [(v - half).clamp(-m, m), (v + half).clamp(-m, m)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CLEAR: [f64; 8] = [0.0; 8];

    fn body(w: [f64; 2]) -> (f64, f64) {
        let p = ReflexParams::default();
        ((w[0] + w[1]) / 2.0, (w[1] - w[0]) / p.wheel_track)
    }

    /// Integrates the heading with the wheel speeds (no translation needed here).
    fn run_turn(r: &mut Reflex, target: f64, mut compass: f64, ticks: usize) -> f64 {
        for _ in 0..ticks {
            let (_, w) = body(r.tick(target, compass, &CLEAR, true));
            compass = wrap_angle(compass + w * r.params().dt);
        }
        compass
    }

    #[test]
    fn default_params_are_valid_and_bad_ones_are_named() {
        assert!(ReflexParams::default().validate().is_empty());
        let p = ReflexParams {
            v0: 0.0,
            dt: f64::NAN,
            heading_tolerance: 2.0,
            ..Default::default()
        };
        let keys: Vec<_> = p.validate().into_iter().map(|(k, _)| k).collect();
        assert_eq!(keys, vec!["v0", "dt", "heading_tolerance"]);
    }

    #[test]
    fn turns_on_the_spot_then_drives_straight_at_v0() {
        let mut r = Reflex::new(ReflexParams::default());
        // target 60° left of the facing: turn on the spot (v = 0, ω > 0 = counter-clockwise)
        let (v, w) = body(r.tick(60f64.to_radians(), 0.0, &CLEAR, true));
        assert_eq!(r.motion(), Motion::Turn);
        assert_eq!(v, 0.0);
        assert!(w > 0.0);
        // it lands on the heading within the tolerance, then drives at exactly v0
        let c = run_turn(&mut r, 60f64.to_radians(), 0.0, 10);
        assert!((c - 60f64.to_radians()).abs() < 1e-9, "{c}");
        let (v, w) = body(r.tick(60f64.to_radians(), c, &CLEAR, true));
        assert_eq!(r.motion(), Motion::Forward);
        assert!((v - 0.25).abs() < 1e-12 && w.abs() < 1e-9);
    }

    #[test]
    fn turn_rate_is_capped() {
        let mut r = Reflex::new(ReflexParams::default());
        let (_, w) = body(r.tick(-80f64.to_radians(), 0.0, &CLEAR, true));
        assert!((w + 12.0).abs() < 1e-9, "{w}");
    }

    #[test]
    fn target_behind_drives_backwards_without_turning() {
        let mut r = Reflex::new(ReflexParams::default());
        let (v, w) = body(r.tick(PI, 0.0, &CLEAR, true));
        assert_eq!(r.motion(), Motion::Backward);
        assert!((v + 0.25).abs() < 1e-12 && w.abs() < 1e-9);
        // without reverse it turns around first
        let mut r = Reflex::new(ReflexParams {
            reverse: false,
            ..Default::default()
        });
        let (v, _) = body(r.tick(PI, 0.0, &CLEAR, true));
        assert_eq!((r.motion(), v), (Motion::Turn, 0.0));
    }

    #[test]
    fn not_driving_stands_still() {
        let mut r = Reflex::new(ReflexParams::default());
        assert_eq!(r.tick(1.0, 0.0, &CLEAR, false), [0.0, 0.0]);
        assert_eq!(r.motion(), Motion::Stand);
        assert_eq!(r.tick(f64::NAN, 0.0, &CLEAR, true), [0.0, 0.0]);
        assert_eq!(r.tick(0.0, f64::INFINITY, &CLEAR, true), [0.0, 0.0]);
    }

    fn ir_with(k: &[usize]) -> [f64; 8] {
        let mut ir = [0.0; 8];
        for &i in k {
            ir[i] = 100.0;
        }
        ir
    }

    #[test]
    fn algorithm_6_forward_ps1_left_ps7_right_ps0_reverse() {
        let ten = 10f64.to_radians();
        // ps1 (front-right) → travel heading +10° (left), and it turns instead of driving
        let mut r = Reflex::new(ReflexParams::default());
        let (v, w) = body(r.tick(0.0, 0.0, &ir_with(&[1]), true));
        assert_eq!(
            r.avoidance(),
            Some(Avoidance {
                sensor: 1,
                turn: ten
            })
        );
        assert!((r.travel_heading() - ten).abs() < 1e-12);
        assert!(v == 0.0 && w > 0.0);
        // ps1 wins over ps7 and ps0
        let mut r = Reflex::new(ReflexParams::default());
        r.tick(0.0, 0.0, &ir_with(&[0, 1, 7]), true);
        assert_eq!(r.avoidance().map(|a| a.sensor), Some(1));
        // ps7 (front-left) → −10° (right)
        let mut r = Reflex::new(ReflexParams::default());
        let (_, w) = body(r.tick(0.0, 0.0, &ir_with(&[7, 0]), true));
        assert!((r.travel_heading() + ten).abs() < 1e-12 && w < 0.0);
        // ps0 → 180°: with reverse on it backs away at once
        let mut r = Reflex::new(ReflexParams::default());
        let (v, _) = body(r.tick(0.0, 0.0, &ir_with(&[0]), true));
        assert!((r.travel_heading().abs() - PI).abs() < 1e-12);
        assert_eq!(r.motion(), Motion::Backward);
        assert!(v < 0.0);
        // side and rear sensors are ignored while driving forwards
        let mut r = Reflex::new(ReflexParams::default());
        r.tick(0.0, 0.0, &ir_with(&[2, 3, 4, 5, 6]), true);
        assert_eq!((r.avoidance(), r.motion()), (None, Motion::Forward));
    }

    #[test]
    fn algorithm_6_backward_ps5_left_ps3_right_ps4_forward_again() {
        let ten = 10f64.to_radians();
        // facing 0, travelling along π (backwards)
        let mut r = Reflex::new(ReflexParams::default());
        r.tick(PI, 0.0, &ir_with(&[5, 3, 4]), true);
        assert_eq!(
            r.avoidance(),
            Some(Avoidance {
                sensor: 5,
                turn: ten
            })
        );
        let mut r = Reflex::new(ReflexParams::default());
        r.tick(PI, 0.0, &ir_with(&[3, 4]), true);
        assert_eq!(
            r.avoidance(),
            Some(Avoidance {
                sensor: 3,
                turn: -ten
            })
        );
        let mut r = Reflex::new(ReflexParams::default());
        let (v, _) = body(r.tick(PI, 0.0, &ir_with(&[4, 0, 1, 7]), true));
        assert_eq!(r.avoidance().map(|a| a.sensor), Some(4));
        assert_eq!(r.motion(), Motion::Forward);
        assert!(v > 0.0);
    }

    #[test]
    fn avoidance_persists_until_a_new_command() {
        let ten = 10f64.to_radians();
        let mut r = Reflex::new(ReflexParams::default());
        r.tick(0.0, 0.0, &ir_with(&[1]), true);
        // same command, clear sensors: keeps the adjusted travel heading
        r.tick(0.0, 0.0, &CLEAR, true);
        assert!((r.travel_heading() - ten).abs() < 1e-12);
        // a new command replaces it
        r.tick(0.5, 0.0, &CLEAR, true);
        assert_eq!(r.travel_heading(), 0.5);
    }

    #[test]
    fn wheel_speeds_are_clamped() {
        let mut r = Reflex::new(ReflexParams {
            v0: 5.0,
            ..Default::default()
        });
        let w = r.tick(0.0, 0.0, &CLEAR, true);
        assert_eq!(w, [0.6, 0.6]);
    }
}
