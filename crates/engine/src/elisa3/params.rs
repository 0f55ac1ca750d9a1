//! Parameters of the Elisa-3 world (docs/spec.md §6, thesis 5.1.3) and their validation.

use serde::{Deserialize, Serialize};

/// One point of the IR proximity table: a surface `distance` metres from the sensor reads
/// `value` (0…1023) with relative noise `noise` (the standard deviation of the factor
/// `1 + N(0, noise²)` the value is multiplied by).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IrPoint {
    /// Distance from the sensor to the surface (m).
    pub distance: f64,
    /// The reading at that distance (0…1023).
    pub value: f64,
    /// Relative noise: the standard deviation of the factor the value is multiplied by.
    pub noise: f64,
}

/// The specification's table (docs/spec.md §6): distance (m) → value, relative noise. Linear in between; 0 beyond the
/// last point.
pub const SPEC_IR_TABLE: [IrPoint; 8] = [
    IrPoint {
        distance: 0.0,
        value: 1023.0,
        noise: 0.005,
    },
    IrPoint {
        distance: 0.005,
        value: 868.0,
        noise: 0.037,
    },
    IrPoint {
        distance: 0.01,
        value: 552.0,
        noise: 0.071,
    },
    IrPoint {
        distance: 0.02,
        value: 169.0,
        noise: 0.105,
    },
    IrPoint {
        distance: 0.03,
        value: 76.0,
        noise: 0.125,
    },
    IrPoint {
        distance: 0.04,
        value: 41.0,
        noise: 0.206,
    },
    IrPoint {
        distance: 0.05,
        value: 18.0,
        noise: 0.269,
    },
    IrPoint {
        distance: 0.06,
        value: 10.0,
        noise: 0.438,
    },
];

/// The most physics regions ([`Elisa3Params::regions`]).
pub const MAX_REGIONS: usize = 64;

/// The largest reading of an IR sensor.
pub const IR_MAX: f64 = 1023.0;

/// Physical and numerical parameters of the Elisa-3 world. Lengths in m, masses in kg,
/// speeds in m/s, times in s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Elisa3Params {
    /// Collision radius of the disc body.
    pub body_radius: f64,
    /// Mass of a robot.
    pub mass: f64,
    /// Distance between the two wheels.
    pub wheel_track: f64,
    /// Wheel radius (converts wheel speeds to wheel rotation rates; informative).
    pub wheel_radius: f64,
    /// Wheel speeds are clamped to ±this.
    pub max_wheel_speed: f64,
    /// Length of one physics tick (Algorithm 6 runs once per tick). Must divide τ.
    ///
    /// Default 1/16 s = 62.5 ms, not the specification's 64 ms: 64 ms does not divide the default
    /// τ = 1 s (τ/dt = 15.625), and 62.5 ms is the divisor nearest to it (16 ticks per step).
    pub physics_dt: f64,
    /// Distance of the IR sensors from the robot centre (the rays start there).
    pub sensor_radius: f64,
    /// Distance → value table of the IR sensors, by increasing distance from 0.
    pub ir_table: Vec<IrPoint>,
    /// Apply the table's relative noise to the readings (off: exact table values).
    pub sensor_noise: bool,
    /// A reading above this triggers (Algorithm 6), ≈ 3.7 cm.
    pub trigger_threshold: f64,
    /// Distance between neighbouring robots of the start formation (centre to centre).
    pub formation_spacing: f64,
    /// Coulomb friction coefficient of every contact (robot–robot and robot–wall).
    pub friction: f64,
    /// Restitution coefficient of every contact (0: plastic bumps, no bounce).
    pub restitution: f64,
    /// Constraint-solver iterations per physics tick.
    pub solver_iterations: usize,
    /// The body's moment of inertia as a multiple of a uniform disc's ½·m·r². Large by
    /// default (100): it stands for the wheels' grip, which keeps a glancing contact from
    /// spinning a differential-drive robot (the commanded yaw rate is imposed each tick
    /// regardless of the inertia).
    pub inertia_factor: f64,
    /// Physics regions stepped in parallel, for large swarms: the arena cut into this many
    /// vertical strips with about as many robots each, each its own rapier world (see
    /// [`super::Elisa3World`]). 1: one world, the whole arena (the default; every shipped
    /// configuration). Another count gives another run (robots meet across a cut through
    /// copies of each other), the same one whatever the thread count.
    pub regions: usize,
}

impl Default for Elisa3Params {
    fn default() -> Self {
        Elisa3Params {
            body_radius: 0.027,
            mass: 0.039,
            wheel_track: 0.0408,
            wheel_radius: 0.0045,
            max_wheel_speed: 0.6,
            physics_dt: 0.0625,
            sensor_radius: 0.024,
            ir_table: SPEC_IR_TABLE.to_vec(),
            sensor_noise: true,
            trigger_threshold: 50.0,
            formation_spacing: 0.06,
            friction: 0.3,
            restitution: 0.0,
            solver_iterations: 4,
            inertia_factor: 100.0,
            regions: 1,
        }
    }
}

fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

fn non_negative(x: f64) -> bool {
    x.is_finite() && x >= 0.0
}

impl Elisa3Params {
    /// Every rule broken as `(key, rule)`, in a fixed order (empty when valid), with τ the
    /// control period the physics tick must divide.
    pub fn validate(&self, tau: f64) -> Vec<(&'static str, String)> {
        let mut e = self.validate_physics();
        if !positive(tau) {
            e.push(("tau", format!("must be > 0 and finite (got {tau})")));
        } else if positive(self.physics_dt) {
            let q = tau / self.physics_dt;
            if (q - q.round()).abs() >= 1e-9 || q.round() < 1.0 {
                e.push((
                    "physics_dt",
                    format!(
                        "must divide the control period τ = {tau} s (τ/dt = {q}, not an integer)"
                    ),
                ));
            }
        }
        e
    }

    /// The rules that do not involve τ.
    pub fn validate_physics(&self) -> Vec<(&'static str, String)> {
        let mut e: Vec<(&'static str, String)> = Vec::new();
        let mut pos = |key: &'static str, x: f64| {
            if !positive(x) {
                e.push((key, format!("must be > 0 and finite (got {x})")));
            }
        };
        pos("body_radius", self.body_radius);
        pos("mass", self.mass);
        pos("wheel_track", self.wheel_track);
        pos("wheel_radius", self.wheel_radius);
        pos("max_wheel_speed", self.max_wheel_speed);
        pos("physics_dt", self.physics_dt);
        pos("sensor_radius", self.sensor_radius);
        pos("trigger_threshold", self.trigger_threshold);
        pos("formation_spacing", self.formation_spacing);
        pos("inertia_factor", self.inertia_factor);
        if !non_negative(self.friction) {
            e.push((
                "friction",
                format!("must be >= 0 and finite (got {})", self.friction),
            ));
        }
        if !(self.restitution.is_finite() && (0.0..=1.0).contains(&self.restitution)) {
            e.push((
                "restitution",
                format!("must be in [0, 1] (got {})", self.restitution),
            ));
        }
        if self.solver_iterations == 0 {
            e.push(("solver_iterations", "must be >= 1".to_string()));
        }
        if !(1..=MAX_REGIONS).contains(&self.regions) {
            e.push((
                "regions",
                format!("must be in 1..={MAX_REGIONS} (got {})", self.regions),
            ));
        }
        if positive(self.body_radius)
            && positive(self.sensor_radius)
            && self.sensor_radius > self.body_radius
        {
            e.push((
                "sensor_radius",
                format!(
                    "must not exceed body_radius = {} (the sensors sit on the body)",
                    self.body_radius
                ),
            ));
        }
        if positive(self.body_radius)
            && positive(self.formation_spacing)
            && self.formation_spacing < 2.0 * self.body_radius
        {
            e.push((
                "formation_spacing",
                format!(
                    "must be >= the body diameter {} (robots of the formation would overlap)",
                    2.0 * self.body_radius
                ),
            ));
        }
        if let Some(rule) = ir_table_rule(&self.ir_table) {
            e.push(("ir_table", rule));
        }
        e
    }
}

fn ir_table_rule(t: &[IrPoint]) -> Option<String> {
    if t.len() < 2 {
        return Some(format!("needs at least 2 points (got {})", t.len()));
    }
    if t[0].distance != 0.0 {
        return Some(format!("must start at distance 0 (got {})", t[0].distance));
    }
    for (k, p) in t.iter().enumerate() {
        if !non_negative(p.distance) {
            return Some(format!("point {k}: distance must be >= 0 and finite"));
        }
        if !(p.value.is_finite() && (0.0..=IR_MAX).contains(&p.value)) {
            return Some(format!("point {k}: value must be in [0, {IR_MAX}]"));
        }
        if !non_negative(p.noise) {
            return Some(format!("point {k}: noise must be >= 0 and finite"));
        }
        if k > 0 && p.distance <= t[k - 1].distance {
            return Some(format!("point {k}: distances must increase strictly"));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_spec_values_and_valid_for_tau_1() {
        let p = Elisa3Params::default();
        assert_eq!(
            (p.body_radius, p.mass, p.wheel_track, p.wheel_radius),
            (0.027, 0.039, 0.0408, 0.0045)
        );
        assert_eq!(
            (p.max_wheel_speed, p.physics_dt, p.sensor_radius),
            (0.6, 0.0625, 0.024)
        );
        // the specification's 64 ms does not divide τ = 1 s
        let spec_dt = Elisa3Params {
            physics_dt: 0.064,
            ..Default::default()
        };
        assert_eq!(spec_dt.validate(1.0)[0].0, "physics_dt");
        assert!(spec_dt.validate(1.024).is_empty());
        assert_eq!(p.ir_table.len(), 8);
        assert_eq!(p.trigger_threshold, 50.0);
        assert!(p.validate(1.0).is_empty(), "{:?}", p.validate(1.0));
    }

    #[test]
    fn physics_step_must_divide_tau() {
        let p = Elisa3Params::default();
        let keys =
            |tau: f64| -> Vec<&str> { p.validate(tau).into_iter().map(|(k, _)| k).collect() };
        assert_eq!(keys(1.0), Vec::<&str>::new());
        assert_eq!(keys(0.125), Vec::<&str>::new());
        assert_eq!(keys(3.0), Vec::<&str>::new());
        assert_eq!(keys(0.1), vec!["physics_dt"]);
        assert_eq!(keys(1.01), vec!["physics_dt"]);
        assert_eq!(keys(0.03125), vec!["physics_dt"]);
        assert_eq!(keys(f64::NAN), vec!["tau"]);
        assert_eq!(keys(0.0), vec!["tau"]);
    }

    #[test]
    fn non_positive_and_nan_values_are_named() {
        let p = Elisa3Params {
            body_radius: 0.0,
            mass: -1.0,
            physics_dt: f64::NAN,
            friction: f64::INFINITY,
            restitution: 1.5,
            solver_iterations: 0,
            regions: 0,
            ..Default::default()
        };
        let keys: Vec<_> = p.validate(1.0).into_iter().map(|(k, _)| k).collect();
        assert_eq!(
            keys,
            vec![
                "body_radius",
                "mass",
                "physics_dt",
                "friction",
                "restitution",
                "solver_iterations",
                "regions"
            ]
        );
    }

    #[test]
    fn geometry_rules_and_bad_tables_are_named() {
        let mut t = SPEC_IR_TABLE.to_vec();
        t[3].distance = 0.001;
        let p = Elisa3Params {
            sensor_radius: 0.03,
            formation_spacing: 0.05,
            ir_table: t,
            ..Default::default()
        };
        let keys: Vec<_> = p.validate(1.0).into_iter().map(|(k, _)| k).collect();
        assert_eq!(keys, vec!["sensor_radius", "formation_spacing", "ir_table"]);
        let p = Elisa3Params {
            ir_table: vec![],
            ..Default::default()
        };
        assert_eq!(p.validate(1.0)[0].0, "ir_table");
    }

    #[test]
    fn toml_round_trip_and_unknown_keys_rejected() {
        let p: Elisa3Params = toml::from_str("physics_dt = 0.032\nsensor_noise = false\n").unwrap();
        assert_eq!(p.physics_dt, 0.032);
        assert!(!p.sensor_noise);
        assert_eq!(p.body_radius, 0.027);
        assert!(toml::from_str::<Elisa3Params>("bogus = 1\n").is_err());
        let s = toml::to_string(&Elisa3Params::default()).unwrap();
        assert_eq!(
            toml::from_str::<Elisa3Params>(&s).unwrap(),
            Elisa3Params::default()
        );
    }
}
