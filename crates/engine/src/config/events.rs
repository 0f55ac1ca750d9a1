//! The `[[events]]` of a configuration (dynamic worlds): their schema and their checks. The
//! runtime that applies them to a world is [`crate::dynamics`].

use super::{limits, Config, ConfigError, WorldModel};
use crate::geometry::Polygon;
use serde::{Deserialize, Serialize};
use swarm_controller::Vec2;

/// What an event does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// The food centre jumps to `to`.
    MoveFood,
    /// The nest centre jumps to `to`.
    MoveNest,
    /// The food centre moves from where it is through `path` at `speed` (m/s).
    FoodPath,
    /// The nest centre moves from where it is through `path` at `speed` (m/s).
    NestPath,
    /// A new obstacle `polygon`; it gets the next obstacle id.
    AddObstacle,
    /// Obstacle `obstacle` is removed.
    RemoveObstacle,
    /// Obstacle `obstacle` is translated through the displacements `path` (relative to where
    /// it is at `at`) at `speed` (m/s).
    ObstaclePath,
}

impl EventKind {
    /// Its name in the configuration (`kind = "move_food"`, …).
    pub fn name(self) -> &'static str {
        match self {
            EventKind::MoveFood => "move_food",
            EventKind::MoveNest => "move_nest",
            EventKind::FoodPath => "food_path",
            EventKind::NestPath => "nest_path",
            EventKind::AddObstacle => "add_obstacle",
            EventKind::RemoveObstacle => "remove_obstacle",
            EventKind::ObstaclePath => "obstacle_path",
        }
    }
}

/// What a path does at its last waypoint.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PathEnd {
    /// It stays there.
    #[default]
    Stop,
    /// It goes back along the path, and forth again, for ever.
    Reverse,
    /// It goes straight back to where it started and round again, for ever.
    Loop,
}

/// What a beacon pushed by an obstacle does (`world.pushed_beacon`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PushedBeacon {
    /// It stays a beacon where it was pushed to, memory kept.
    #[default]
    Stays,
    /// It returns to its last foraging state, memory reset (thesis 6.3).
    Forager,
}

/// One `[[events]]` entry. Which keys a kind takes: see `configs/symmetric.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EventConfig {
    /// Simulated time (s), rounded to a control step.
    pub at: f64,
    /// What the event does.
    pub kind: EventKind,
    /// move_food, move_nest: the new centre.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub to: Option<[f64; 2]>,
    /// *_path: waypoints (regions: centres; obstacle: displacements).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<Vec<[f64; 2]>>,
    /// *_path: speed along the path (m/s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed: Option<f64>,
    /// *_path: what happens at the last waypoint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end: Option<PathEnd>,
    /// add_obstacle: the polygon's corners.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub polygon: Option<Vec<[f64; 2]>>,
    /// remove_obstacle, obstacle_path: the obstacle id (`world.obstacles` are 0, 1, …;
    /// each add_obstacle takes the next id, in list order).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obstacle: Option<u32>,
}

fn cerr(file: &str, key: impl Into<String>, rule: impl Into<String>) -> ConfigError {
    ConfigError {
        file: file.to_string(),
        key: key.into(),
        rule: rule.into(),
    }
}

fn v(p: [f64; 2]) -> Vec2 {
    Vec2::new(p[0], p[1])
}

/// Check `cfg.events` (called by [`Config::validate`] after the world).
pub fn validate(cfg: &Config, file: &str) -> Result<(), ConfigError> {
    if cfg.events.is_empty() {
        return Ok(());
    }
    if cfg.world.model != WorldModel::Particle {
        return Err(cerr(
            file,
            "events",
            "events are supported in the particle world only (world.model = \"particle\")",
        ));
    }
    let mut obstacles = Obstacles {
        alive: vec![true; cfg.world.obstacles.len()],
        vertices: cfg.world.obstacles.iter().map(Vec::len).sum(),
    };
    let half = v(cfg.world.size) * 0.5;
    let mut last_at = 0.0;
    for (i, e) in cfg.events.iter().enumerate() {
        let key = |k: &str| format!("events[{i}].{k}");
        if !(e.at.is_finite() && e.at >= 0.0 && e.at <= cfg.run.duration) {
            return Err(cerr(
                file,
                key("at"),
                format!("must be in [0, run.duration = {}] s", cfg.run.duration),
            ));
        }
        if e.at < last_at {
            return Err(cerr(file, key("at"), "events must be listed in time order"));
        }
        last_at = e.at;
        check_keys(file, i, e)?;
        check_places(file, i, e, half)?;
        obstacles.check(file, i, e, half)?;
    }
    Ok(())
}

/// Whether `p` lies inside the arena of half-size `half`.
fn inside(p: [f64; 2], half: Vec2) -> bool {
    p[0].is_finite() && p[1].is_finite() && p[0].abs() < half.x && p[1].abs() < half.y
}

/// Event `i` gives exactly the keys its kind takes (`end` is optional).
fn check_keys(file: &str, i: usize, e: &EventConfig) -> Result<(), ConfigError> {
    let key = |k: &str| format!("events[{i}].{k}");
    let takes: &[&str] = match e.kind {
        EventKind::MoveFood | EventKind::MoveNest => &["to"],
        EventKind::FoodPath | EventKind::NestPath => &["path", "speed", "end"],
        EventKind::AddObstacle => &["polygon"],
        EventKind::RemoveObstacle => &["obstacle"],
        EventKind::ObstaclePath => &["obstacle", "path", "speed", "end"],
    };
    let given = [
        ("to", e.to.is_some()),
        ("path", e.path.is_some()),
        ("speed", e.speed.is_some()),
        ("end", e.end.is_some()),
        ("polygon", e.polygon.is_some()),
        ("obstacle", e.obstacle.is_some()),
    ];
    for (k, is) in given {
        if is && !takes.contains(&k) {
            return Err(cerr(
                file,
                key(k),
                format!("does not apply to kind = \"{}\"", e.kind.name()),
            ));
        }
        if !is && takes.contains(&k) && k != "end" {
            return Err(cerr(
                file,
                key(k),
                format!("is required with kind = \"{}\"", e.kind.name()),
            ));
        }
    }
    Ok(())
}

/// Event `i`'s target point, speed and path are in range.
fn check_places(file: &str, i: usize, e: &EventConfig, half: Vec2) -> Result<(), ConfigError> {
    let key = |k: &str| format!("events[{i}].{k}");
    if let Some(to) = e.to {
        if !inside(to, half) {
            return Err(cerr(file, key("to"), "must lie inside the arena"));
        }
    }
    if let Some(s) = e.speed {
        if !(s.is_finite() && s > 0.0) {
            return Err(cerr(file, key("speed"), "must be > 0 and finite (m/s)"));
        }
    }
    if let Some(path) = &e.path {
        if path.is_empty() {
            return Err(cerr(file, key("path"), "needs at least one waypoint"));
        }
        let region = matches!(e.kind, EventKind::FoodPath | EventKind::NestPath);
        for (j, p) in path.iter().enumerate() {
            let ok = if region {
                inside(*p, half)
            } else {
                p[0].is_finite() && p[1].is_finite()
            };
            if !ok {
                return Err(cerr(
                    file,
                    format!("events[{i}].path[{j}]"),
                    if region {
                        "a region waypoint must lie inside the arena"
                    } else {
                        "a displacement must be finite"
                    },
                ));
            }
        }
    }
    Ok(())
}

/// The obstacles as the events listed so far leave them: which ids exist, and the vertices in
/// all.
struct Obstacles {
    alive: Vec<bool>,
    vertices: usize,
}

impl Obstacles {
    /// Event `i`'s added polygon and the obstacle it names; then apply it.
    fn check(
        &mut self,
        file: &str,
        i: usize,
        e: &EventConfig,
        half: Vec2,
    ) -> Result<(), ConfigError> {
        let key = |k: &str| format!("events[{i}].{k}");
        if let Some(poly) = &e.polygon {
            let p = Polygon::new(poly.iter().map(|&p| v(p)).collect())
                .map_err(|er| cerr(file, key("polygon"), er.to_string()))?;
            let (lo, hi) = p.bbox();
            if lo.x >= half.x || lo.y >= half.y || hi.x <= -half.x || hi.y <= -half.y {
                return Err(cerr(
                    file,
                    key("polygon"),
                    "the obstacle lies entirely outside the arena",
                ));
            }
            self.vertices += poly.len();
            if self.vertices > limits::MAX_OBSTACLE_VERTICES {
                return Err(cerr(
                    file,
                    key("polygon"),
                    format!(
                        "{} obstacle vertices in all; at most {}",
                        self.vertices,
                        limits::MAX_OBSTACLE_VERTICES
                    ),
                ));
            }
            self.alive.push(true);
        }
        if let Some(o) = e.obstacle {
            match self.alive.get(o as usize) {
                None => {
                    return Err(cerr(
                        file,
                        key("obstacle"),
                        format!(
                            "no obstacle {o}: ids 0..{} exist here (world.obstacles, then the \
                             add_obstacle events listed before)",
                            self.alive.len()
                        ),
                    ))
                }
                Some(false) => {
                    return Err(cerr(
                        file,
                        key("obstacle"),
                        format!("obstacle {o} was removed by an earlier event"),
                    ))
                }
                Some(true) => {}
            }
            if e.kind == EventKind::RemoveObstacle {
                self.alive[o as usize] = false;
            }
        }
        Ok(())
    }
}
