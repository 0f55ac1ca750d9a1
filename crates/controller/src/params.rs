//! Controller parameters (Table 5.1 defaults) and their validation.

use serde::{Deserialize, Serialize};

/// The distribution of the random turn α_u of (3.11).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RandomTurn {
    /// Uniform on (−π, π) (the thesis default).
    Uniform,
    /// Normal N(0, σ_p²).
    Normal,
}

/// The double-updating extension (3.17, 3.18; ruling R8).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DoubleUpdate {
    /// Off: beacons update only the field of the forager's own state.
    Off,
    /// Literally (3.18): every forager contributes −v_f to both guiding velocities.
    Thesis,
    /// A forager in the opposite state contributes +v_f.
    Mirrored,
}

/// Which velocity a forager broadcasts as "the velocity it arrived with" (v_f(k)).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VelocitySource {
    /// The velocity it commanded for the move that brought it here (v_f(k) of (3.11)); a
    /// reflection off a wall does not change it. The particle world's default.
    Commanded,
    /// Its compass heading × v0 after the move (what a real robot measures; Elisa-3).
    Compass,
}

/// When a beacon's weights evaporate (3.8).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Evaporation {
    /// Only in a step in which the beacon heard a forager of that field (R5; docs/spec.md).
    #[default]
    OnUpdate,
    /// Every step: a field no forager updated decays as ω ← (1 − ρ_w)·ω (the thesis author's
    /// code evaporates every beacon's weights every step; thesis 6.3 "evaporate … even if no
    /// update is received"). Guiding velocities still change only when updated.
    EveryStep,
}

/// What the reversal on reaching the goal (3.12) acts on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reversal {
    /// The heading and the broadcast velocity; the next move follows the field as usual.
    #[default]
    Heading,
    /// As `heading`, and the next move is the reversed velocity itself (no field, no random
    /// draw): the agent leaves the goal the way it came (the author's Webots supervisor).
    NextMove,
}

/// Parameters of the swarm controller. Velocities in m/s, rates dimensionless.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerParams {
    /// ρ_w, weight evaporation rate (3.8).
    pub rho_w: f64,
    /// ρ_v, guiding-velocity evaporation rate (3.9).
    pub rho_v: f64,
    /// λ, diffusion (discount) rate (3.6).
    pub lambda: f64,
    /// r, reward inside the goal region (3.7).
    pub reward: f64,
    /// η_w, weight threshold (3.11, 3.14).
    pub eta_w: f64,
    /// ε, exploration rate (3.11).
    pub epsilon: f64,
    /// v0, forager speed.
    pub v0: f64,
    /// v_b0, beacon speed (3.15).
    pub vb0: f64,
    /// Distribution of the random turn α_u.
    pub random_turn: RandomTurn,
    /// σ_p, standard deviation of the normal random turn (rad).
    pub sigma_p: f64,
    /// Beacon→forager switching extension (3.13, 3.14).
    pub switching: bool,
    /// Moving beacons extension (3.15, 3.16); requires `switching`.
    pub moving_beacons: bool,
    /// Double updating extension (3.17, 3.18).
    pub double_update: DoubleUpdate,
    /// With switching: the least number of steps as a forager before becoming a beacon.
    pub min_forager_steps: u32,
    /// |g| below this counts as zero in (3.11).
    pub g_zero: f64,
    /// What a forager broadcasts as its velocity.
    pub velocity_source: VelocitySource,
    /// `false` gives the random-swarm baseline of 5.2.1: no agent is or becomes a beacon.
    pub beacons: bool,
    /// When weights evaporate (`"on_update"`, the specification's, or `"every_step"`).
    pub evaporation: Evaporation,
    /// What 3.12's reversal changes (`"heading"`, the specification's, or `"next_move"`).
    pub reversal: Reversal,
    /// Extension "stall escape" (0 = off, the thesis): a forager whose strongest
    /// heard weight of the field it follows has not grown for this many steps moves at
    /// random (3.11's random move) until it hears a stronger one. The weights grow towards the
    /// goal (λ per hop), so a forager held by a field that points into a wall or in a circle
    /// stops seeing them grow.
    pub stall_steps: u32,
    /// Extension "beacon lottery" (1 = off, the thesis): a forager that hears no
    /// beacon becomes one only with this probability, else it moves on at random. Of a crowd
    /// that all hear no beacon in the same step (R9) only a few become beacons, and the others
    /// hear them next step — the effect of the author's code, which turns foragers into
    /// beacons one at a time.
    pub beacon_probability: f64,
    /// Extension "event-triggered updates" (thesis 6.3, 0 = off, the thesis): a
    /// forager outside S and T broadcasts only when what it would report differs enough from
    /// what the beacons it heard this step store: when their mean novelty (in [0, 1], see
    /// `equations::novelty`: relative weight difference, or half the distance between the
    /// unit directions of its velocity contribution and the stored guiding velocity) exceeds
    /// this threshold. Inside S or T it always broadcasts (its in-region flag is news no
    /// beacon stores). Values ≥ 1 silence every forager outside S and T.
    pub event_threshold: f64,
    /// Tours between waypoints (thesis 6.2): K, the number of regions visited in
    /// order R_0 = S → R_1 = T → R_2 … → S, one leg (foraging state F_j) and one field per
    /// leg. Set by the world configuration (`world.waypoints`); 2 = the thesis.
    pub legs: usize,
}

impl Default for ControllerParams {
    fn default() -> Self {
        ControllerParams {
            rho_w: 0.01,
            rho_v: 0.01,
            lambda: 0.8,
            reward: 1.0,
            eta_w: 1e-5,
            epsilon: 0.01,
            v0: 0.25,
            vb0: 0.02,
            random_turn: RandomTurn::Uniform,
            sigma_p: 0.25,
            switching: false,
            moving_beacons: false,
            double_update: DoubleUpdate::Off,
            min_forager_steps: 2,
            g_zero: 1e-12,
            beacons: true,
            velocity_source: VelocitySource::Commanded,
            evaporation: Evaporation::OnUpdate,
            reversal: Reversal::Heading,
            stall_steps: 0,
            beacon_probability: 1.0,
            event_threshold: 0.0,
            legs: 2,
        }
    }
}

/// A parameter that breaks a rule; `key` is the parameter's name.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("`{key}`: {rule}")]
pub struct ParamError {
    /// The parameter's name.
    pub key: &'static str,
    /// The rule it breaks.
    pub rule: String,
}

fn check(errs: &mut Vec<ParamError>, key: &'static str, ok: bool, rule: impl Into<String>) {
    if !ok {
        errs.push(ParamError {
            key,
            rule: rule.into(),
        });
    }
}

impl ControllerParams {
    /// Every rule broken, in a fixed order (empty when the parameters are valid).
    pub fn validate(&self) -> Vec<ParamError> {
        let mut e = Vec::new();
        let unit = |x: f64| x.is_finite() && (0.0..=1.0).contains(&x);
        let pos = |x: f64| x.is_finite() && x > 0.0;
        let nonneg = |x: f64| x.is_finite() && x >= 0.0;
        check(&mut e, "rho_w", unit(self.rho_w), "must be in [0, 1]");
        check(&mut e, "rho_v", unit(self.rho_v), "must be in [0, 1]");
        check(&mut e, "lambda", unit(self.lambda), "must be in [0, 1]");
        check(&mut e, "epsilon", unit(self.epsilon), "must be in [0, 1]");
        check(
            &mut e,
            "beacon_probability",
            unit(self.beacon_probability) && self.beacon_probability > 0.0,
            "must be in (0, 1]",
        );
        check(&mut e, "reward", pos(self.reward), "must be > 0 and finite");
        check(
            &mut e,
            "eta_w",
            nonneg(self.eta_w),
            "must be >= 0 and finite",
        );
        check(&mut e, "v0", pos(self.v0), "must be > 0 and finite");
        check(&mut e, "vb0", nonneg(self.vb0), "must be >= 0 and finite");
        check(
            &mut e,
            "sigma_p",
            nonneg(self.sigma_p),
            "must be >= 0 and finite",
        );
        check(
            &mut e,
            "g_zero",
            nonneg(self.g_zero),
            "must be >= 0 and finite",
        );
        check(
            &mut e,
            "event_threshold",
            nonneg(self.event_threshold),
            "must be >= 0 and finite (0 = every forager always broadcasts)",
        );
        check(
            &mut e,
            "legs",
            (2..=crate::MAX_LEGS).contains(&self.legs),
            format!("a tour has 2 to {} regions", crate::MAX_LEGS),
        );
        check(
            &mut e,
            "moving_beacons",
            !self.moving_beacons || self.switching,
            "moving beacons need `switching = true` (thesis 3.2.2)",
        );
        e
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_table_5_1_and_valid() {
        let p = ControllerParams::default();
        assert_eq!(
            (p.rho_w, p.rho_v, p.lambda, p.reward),
            (0.01, 0.01, 0.8, 1.0)
        );
        assert_eq!((p.eta_w, p.epsilon, p.v0, p.vb0), (1e-5, 0.01, 0.25, 0.02));
        assert!(p.validate().is_empty());
    }

    #[test]
    fn out_of_range_rates_are_named() {
        let p = ControllerParams {
            rho_w: 1.5,
            epsilon: f64::NAN,
            v0: 0.0,
            moving_beacons: true,
            ..Default::default()
        };
        let keys: Vec<_> = p.validate().iter().map(|e| e.key).collect();
        assert_eq!(keys, vec!["rho_w", "epsilon", "v0", "moving_beacons"]);
    }
}
