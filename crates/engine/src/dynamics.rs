//! Dynamic worlds (thesis 6.2 "shifting target regions", 6.3 item 2): the `[[events]]` of
//! a configuration (their schema and checks: [`crate::config::events`]) applied to the world
//! at control steps.
//!
//! At the start of the step k = round(at / τ) (after releases and failures, before phase A)
//! an event moves the food or the nest, adds or removes an obstacle, or starts a continuous
//! motion of a region or an obstacle along a path of waypoints at a given speed. A robot
//! whose place an obstacle takes (added or moving) is pushed to the nearest free point and
//! counted; with `world.pushed_beacon = "forager"` a pushed beacon is told so in phase C and
//! returns to foraging (thesis 6.3: "beacons … touched by moving obstacles switch to
//! foragers"). The schedule lives in the run state ([`crate::run_state::RunState`]), so the
//! in-process engine and the process fleet apply the same changes at the same steps.

use crate::config::events::{EventConfig, EventKind, PathEnd, PushedBeacon};
use crate::config::Config;
use crate::geometry::{closest_point_on_segment, Disc, Geometry, Polygon};
use crate::world::World;
use serde::{Deserialize, Serialize};
use swarm_controller::Vec2;

fn v(p: [f64; 2]) -> Vec2 {
    Vec2::new(p[0], p[1])
}

/// What an event moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Target {
    Food,
    Nest,
    Obstacle(usize),
}

/// A motion along a polyline at constant speed.
#[derive(Clone, Debug)]
struct Path {
    /// The event that started it.
    event: usize,
    target: Target,
    /// Waypoints, the first one where the target was when the motion started.
    pts: Vec<Vec2>,
    /// Cumulative length at each waypoint.
    cum: Vec<f64>,
    speed: f64,
    end: PathEnd,
    start_s: f64,
    /// Obstacle paths: the corners when the motion started.
    corners: Vec<Vec2>,
}

impl Path {
    fn new(
        event: usize,
        target: Target,
        mut pts: Vec<Vec2>,
        speed: f64,
        end: PathEnd,
        start_s: f64,
    ) -> Path {
        if end == PathEnd::Loop {
            pts.push(pts[0]);
        }
        let mut cum = vec![0.0];
        for w in pts.windows(2) {
            let l = cum[cum.len() - 1] + (w[1] - w[0]).norm();
            cum.push(l);
        }
        Path {
            event,
            target,
            pts,
            cum,
            speed,
            end,
            start_s,
            corners: Vec::new(),
        }
    }

    /// Where the target is at time `t` (s), and whether the motion is over.
    fn at(&self, t: f64) -> (Vec2, bool) {
        let total = self.cum[self.cum.len() - 1];
        let s = (t - self.start_s).max(0.0) * self.speed;
        if total <= 0.0 {
            return (self.pts[0], true);
        }
        let (s, done) = match self.end {
            PathEnd::Stop => (s.min(total), s >= total),
            PathEnd::Loop => (s % total, false),
            PathEnd::Reverse => {
                let r = s % (2.0 * total);
                (if r > total { 2.0 * total - r } else { r }, false)
            }
        };
        let j = self
            .cum
            .partition_point(|&c| c <= s)
            .clamp(1, self.pts.len() - 1);
        let (a, b) = (self.pts[j - 1], self.pts[j]);
        let seg = self.cum[j] - self.cum[j - 1];
        let f = if seg > 0.0 {
            ((s - self.cum[j - 1]) / seg).clamp(0.0, 1.0)
        } else {
            1.0
        };
        (a + (b - a) * f, done)
    }
}

/// One applied event, as `summary.json` reports it (with its metrics, [`EventSummary`]).
#[derive(Clone, Debug, PartialEq)]
pub struct EventRecord {
    /// The entry's index in `[[events]]`.
    pub index: usize,
    /// What it did.
    pub kind: EventKind,
    /// Simulated time it was applied (s).
    pub time_s: f64,
    /// Robots pushed out of an obstacle (added, or moving: counted at every step it moves).
    pub pushed_agents: u64,
    /// Of those, alive beacons (they switch to foraging with `world.pushed_beacon =
    /// "forager"`).
    pub pushed_beacons: u64,
}

/// The event schedule of a run and the state of the changing world.
#[derive(Clone, Debug)]
pub struct Dynamics {
    events: Vec<(u64, EventConfig)>,
    next: usize,
    /// Every obstacle by id; `None` once removed.
    obstacles: Vec<Option<Polygon>>,
    paths: Vec<Path>,
    pushed_beacon: PushedBeacon,
    /// The events applied so far, in order.
    pub records: Vec<EventRecord>,
}

impl Dynamics {
    /// The schedule of `cfg` (validated); `None` without events.
    pub fn new(cfg: &Config) -> Option<Dynamics> {
        if cfg.events.is_empty() {
            return None;
        }
        let tau = cfg.run.tau;
        Some(Dynamics {
            events: cfg
                .events
                .iter()
                .map(|e| ((e.at / tau).round() as u64, e.clone()))
                .collect(),
            next: 0,
            obstacles: cfg.geometry().obstacles.into_iter().map(Some).collect(),
            paths: Vec::new(),
            pushed_beacon: cfg.world.pushed_beacon,
            records: Vec::new(),
        })
    }

    /// Apply what is due at `step` (time `t` s) to `world`: events scheduled now, then every
    /// running motion. Robots an obstacle now covers are pushed out; the beacons among them
    /// (`is_beacon`) that are to switch are appended to `pushed` (ascending ids).
    pub fn apply(
        &mut self,
        step: u64,
        t: f64,
        world: &mut dyn World,
        is_beacon: impl Fn(usize) -> bool,
        pushed: &mut Vec<u32>,
    ) {
        pushed.clear();
        let mut reshaped: Vec<usize> = Vec::new();
        let mut regions_moved = false;
        if world.geometry_mut().is_none() {
            return;
        }
        let (mut food, mut nest) = {
            let g = world.geometry();
            (g.food.centre, g.nest.centre)
        };
        regions_moved |= self.start_due(step, t, (&mut food, &mut nest), &mut reshaped);
        regions_moved |= self.advance_paths(t, (&mut food, &mut nest), &mut reshaped);
        let Some(geo) = world.geometry_mut() else {
            return;
        };
        if regions_moved {
            geo.food.centre = food;
            geo.nest.centre = nest;
        }
        if reshaped.is_empty() {
            return;
        }
        let rebuilt = Geometry::new(
            geo.size(),
            self.obstacles.iter().flatten().cloned().collect(),
            Disc {
                centre: nest,
                radius: geo.nest.radius,
            },
            Disc {
                centre: food,
                radius: geo.food.radius,
            },
        )
        .with_law(geo.law);
        *geo = rebuilt;
        let (mut agents, mut beacons) = (0u64, 0u64);
        for i in 0..world.len() {
            let p = world.position(i);
            if world.geometry().is_free(p) {
                continue;
            }
            let q = nearest_free(world.geometry(), p);
            world.place(i, q);
            agents += 1;
            if is_beacon(i) {
                beacons += 1;
                if self.pushed_beacon == PushedBeacon::Forager {
                    pushed.push(i as u32);
                }
            }
        }
        // the pushes are counted for the last event that changed the obstacles this step
        let last = reshaped.iter().copied().max().unwrap_or(0);
        if let Some(r) = self.records.iter_mut().rev().find(|r| r.index == last) {
            r.pushed_agents += agents;
            r.pushed_beacons += beacons;
        }
    }

    /// Start the events due at `step` (time `t`): jumps move `food` / `nest` at once, paths
    /// start from where their target is; obstacles added or removed are listed in
    /// `reshaped`. Whether a region was a target.
    fn start_due(
        &mut self,
        step: u64,
        t: f64,
        (food, nest): (&mut Vec2, &mut Vec2),
        reshaped: &mut Vec<usize>,
    ) -> bool {
        let mut moved = false;
        while self.next < self.events.len() && self.events[self.next].0 <= step {
            let idx = self.next;
            self.next += 1;
            let e = self.events[idx].1.clone();
            self.records.push(EventRecord {
                index: idx,
                kind: e.kind,
                time_s: t,
                pushed_agents: 0,
                pushed_beacons: 0,
            });
            let target = match e.kind {
                EventKind::MoveFood | EventKind::FoodPath => Target::Food,
                EventKind::MoveNest | EventKind::NestPath => Target::Nest,
                _ => Target::Obstacle(e.obstacle.unwrap_or(u32::MAX) as usize),
            };
            // a new event on a target ends its running motion
            self.paths.retain(|p| p.target != target);
            match e.kind {
                EventKind::MoveFood => *food = v(e.to.unwrap_or([food.x, food.y])),
                EventKind::MoveNest => *nest = v(e.to.unwrap_or([nest.x, nest.y])),
                EventKind::AddObstacle => {
                    let pts = e.polygon.iter().flatten().map(|&p| v(p)).collect();
                    self.obstacles.push(Polygon::new(pts).ok());
                    reshaped.push(idx);
                }
                EventKind::RemoveObstacle => {
                    if let Some(o) = self.obstacles.get_mut(e.obstacle.unwrap_or(0) as usize) {
                        *o = None;
                    }
                    reshaped.push(idx);
                }
                EventKind::FoodPath | EventKind::NestPath | EventKind::ObstaclePath => {
                    let from = match target {
                        Target::Food => *food,
                        Target::Nest => *nest,
                        Target::Obstacle(_) => Vec2::zeros(),
                    };
                    let pts: Vec<Vec2> = std::iter::once(from)
                        .chain(e.path.iter().flatten().map(|&p| v(p)))
                        .collect();
                    let speed = e.speed.unwrap_or(1.0);
                    let mut path = Path::new(idx, target, pts, speed, e.end.unwrap_or_default(), t);
                    if let Target::Obstacle(o) = target {
                        path.corners = self.obstacles[o]
                            .as_ref()
                            .map(|p| p.pts.clone())
                            .unwrap_or_default();
                    }
                    self.paths.push(path);
                }
            }
            moved |= matches!(target, Target::Food | Target::Nest);
        }
        moved
    }

    /// Move every running path's target to where it is at `t` (finished paths end); moved
    /// obstacles are listed in `reshaped`. Whether a region moved.
    fn advance_paths(
        &mut self,
        t: f64,
        (food, nest): (&mut Vec2, &mut Vec2),
        reshaped: &mut Vec<usize>,
    ) -> bool {
        let mut moved = false;
        let mut finished = Vec::new();
        for (k, p) in self.paths.iter().enumerate() {
            let (at, done) = p.at(t);
            match p.target {
                Target::Food => *food = at,
                Target::Nest => *nest = at,
                Target::Obstacle(o) => {
                    let moved: Vec<Vec2> = p.corners.iter().map(|&c| c + at).collect();
                    if let Some(poly) = self.obstacles[o].as_mut() {
                        if poly.pts != moved {
                            poly.pts = moved;
                            reshaped.push(p.event);
                        }
                    }
                }
            }
            moved |= matches!(p.target, Target::Food | Target::Nest);
            if done {
                finished.push(k);
            }
        }
        for k in finished.into_iter().rev() {
            self.paths.remove(k);
        }
        moved
    }
}

/// The world's geometry over time without its robots — what `render` and the live view
/// draw at a snapshot's time: the run's own [`Dynamics`], replayed step by step on an empty
/// particle world (events refuse other world models, so the geometry is the same).
#[derive(Clone, Debug)]
pub struct GeometryReplay {
    start: (Option<Dynamics>, crate::world::ParticleWorld),
    dynamics: Option<Dynamics>,
    world: crate::world::ParticleWorld,
    /// The next step to apply.
    next: u64,
    tau: f64,
}

impl GeometryReplay {
    /// The replay of `cfg` (validated).
    pub fn new(cfg: &Config) -> GeometryReplay {
        let world = crate::world::ParticleWorld::new(cfg.geometry(), Vec::new(), Vec::new());
        let dynamics = Dynamics::new(cfg);
        GeometryReplay {
            start: (dynamics.clone(), world.clone()),
            dynamics,
            world,
            next: 0,
            tau: cfg.run.tau,
        }
    }

    /// Whether the geometry changes at all (the configuration has events).
    pub fn is_dynamic(&self) -> bool {
        self.start.0.is_some()
    }

    /// The geometry at time `t` (s): after every step k ≤ round(t / τ). Cheapest when the
    /// times of successive calls do not decrease (an earlier time replays from the start).
    pub fn at(&mut self, t: f64) -> &Geometry {
        if self.dynamics.is_some() {
            let step = if t.is_finite() && t > 0.0 {
                (t / self.tau).round().min(u64::MAX as f64 / 2.0) as u64
            } else {
                0
            };
            if step + 1 < self.next {
                (self.dynamics, self.world) = self.start.clone();
                self.next = 0;
            }
            let mut pushed = Vec::new();
            while self.next <= step {
                let k = self.next;
                let Some(d) = self.dynamics.as_mut() else {
                    break;
                };
                if d.paths.is_empty() {
                    // nothing moves: the geometry stays until the next scheduled event
                    let due = d.events.get(d.next).map_or(u64::MAX, |e| e.0);
                    if due > k {
                        self.next = due.min(step + 1);
                        continue;
                    }
                }
                d.apply(
                    k,
                    k as f64 * self.tau,
                    &mut self.world,
                    |_| false,
                    &mut pushed,
                );
                self.next += 1;
            }
        }
        self.world.geometry()
    }
}

/// Gap kept between a pushed robot and the obstacle edge (m).
const PUSH_GAP: f64 = 1e-6;

/// The free point nearest to `p` (which lies inside an obstacle or outside the arena): just
/// outside the nearest obstacle edge if that is free, else the nearest free point of a ring
/// search (2° steps, radii growing by 1 cm); `p` itself if nothing is free.
pub fn nearest_free(geo: &Geometry, p: Vec2) -> Vec2 {
    let mut cands: Vec<(f64, Vec2)> = Vec::new();
    for o in &geo.obstacles {
        let ccw = o.signed_area() > 0.0;
        for s in o.edges() {
            let c = closest_point_on_segment(p, &s);
            let d = (c - p).norm();
            let e = s.b - s.a;
            let l2 = e.norm_squared();
            // outward normal of the edge (counter-clockwise polygon: to the right of a→b)
            let n = if l2 > 0.0 {
                let n = Vec2::new(e.y, -e.x) / l2.sqrt();
                if ccw {
                    n
                } else {
                    -n
                }
            } else {
                Vec2::zeros()
            };
            cands.push((d, c + n * PUSH_GAP));
        }
    }
    cands.sort_by(|a, b| a.0.total_cmp(&b.0));
    if let Some(&(_, q)) = cands.iter().find(|(_, q)| geo.is_free(*q)) {
        return q;
    }
    let diag = geo.size().norm();
    let mut r = 0.01;
    while r < diag {
        for k in 0..180 {
            let a = (k as f64) * std::f64::consts::PI / 90.0;
            let q = p + Vec2::new(a.cos(), a.sin()) * r;
            if geo.is_free(q) {
                return q;
            }
        }
        r += 0.01;
    }
    p
}

/// The metrics of one applied event (`summary.json`, `events`). With W =
/// `metrics.event_window` (clipped to the time before the event, W_b = min(W, t_e), and to
/// the run's end after it) and t_e the event's time:
/// * `trips_before`: trips completed in (t_e − W_b, t_e]; `trips_after`: in (t_e, t_e + W];
/// * `delay_before_s`, `delay_after_s`: the forager navigation delay (docs/spec.md §7,
///   Σ_k |F(k)|·τ / trips) over [t_e − W_b, t_e) and [t_e, t_e + W);
/// * `recovery_time_s`: the least r ≥ 0 (a multiple of τ) such that the window
///   (t_e + r, t_e + r + W_b] holds at least `trips_before` trips — the time until trips
///   resume at the pre-event rate; null if no such window ends within the run, or if there
///   were no trips before the event (nothing to recover).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EventSummary {
    /// The entry's index in `[[events]]`.
    pub index: u32,
    /// What it did.
    pub kind: EventKind,
    /// t_e, the simulated time it was applied (s).
    pub time_s: f64,
    /// Robots pushed out of an obstacle.
    pub pushed_agents: u64,
    /// Of those, alive beacons.
    pub pushed_beacons: u64,
    /// W, `metrics.event_window` (s).
    pub window_s: f64,
    /// Trips completed in (t_e − W_b, t_e].
    pub trips_before: u64,
    /// Trips completed in (t_e, t_e + W].
    pub trips_after: u64,
    /// Forager navigation delay over [t_e − W_b, t_e) (s).
    pub delay_before_s: Option<f64>,
    /// Forager navigation delay over [t_e, t_e + W) (s).
    pub delay_after_s: Option<f64>,
    /// Time until trips resume at the pre-event rate (s); `None`: never, or nothing to recover.
    pub recovery_time_s: Option<f64>,
}

/// The metrics of every applied event, from the trip times (non-decreasing), |F(k)| per step,
/// τ, the run's end and W.
pub fn summaries(
    records: &[EventRecord],
    trip_times: &[f64],
    foragers_per_step: &[u32],
    tau: f64,
    end_s: f64,
    window: f64,
) -> Vec<EventSummary> {
    // trips in (a, b]
    let count = |a: f64, b: f64| {
        (trip_times.partition_point(|&t| t <= b) - trip_times.partition_point(|&t| t <= a)) as u64
    };
    // Σ |F(k)|·τ over steps with kτ in [a, b)
    let forager_s = |a: f64, b: f64| -> f64 {
        let k0 = (a / tau).round().max(0.0) as usize;
        let k1 = ((b / tau).round().max(0.0) as usize).min(foragers_per_step.len());
        foragers_per_step
            .get(k0..k1.max(k0))
            .unwrap_or(&[])
            .iter()
            .map(|&f| f as f64 * tau)
            .sum()
    };
    records
        .iter()
        .map(|r| {
            let te = r.time_s;
            let wb = window.min(te);
            let wa_end = (te + window).min(end_s);
            let before = count(te - wb, te);
            let after = count(te, wa_end);
            let recovery = if before == 0 || wb <= 0.0 {
                None
            } else {
                let mut k = 0u64;
                loop {
                    let t = te + k as f64 * tau;
                    if t + wb > end_s + 1e-9 {
                        break None;
                    }
                    if count(t, t + wb) >= before {
                        break Some(k as f64 * tau);
                    }
                    k += 1;
                }
            };
            EventSummary {
                index: r.index as u32,
                kind: r.kind,
                time_s: te,
                pushed_agents: r.pushed_agents,
                pushed_beacons: r.pushed_beacons,
                window_s: window,
                trips_before: before,
                trips_after: after,
                delay_before_s: swarm_metrics::nav_delay_foragers(forager_s(te - wb, te), before),
                delay_after_s: swarm_metrics::nav_delay_foragers(forager_s(te, wa_end), after),
                recovery_time_s: recovery,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn path(end: PathEnd) -> Path {
        // (0,0) → (1,0) → (1,1) at 0.1 m/s from t = 10 s: 2 m long
        let pts = vec![Vec2::zeros(), Vec2::new(1.0, 0.0), Vec2::new(1.0, 1.0)];
        Path::new(0, Target::Food, pts, 0.1, end, 10.0)
    }

    fn close(a: Vec2, b: [f64; 2]) -> bool {
        (a - Vec2::new(b[0], b[1])).norm() < 1e-9
    }

    #[test]
    fn a_path_is_followed_at_its_speed_and_its_end_rule_applies() {
        let p = path(PathEnd::Stop);
        assert!(close(p.at(5.0).0, [0.0, 0.0]), "not started yet");
        assert!(close(p.at(15.0).0, [0.5, 0.0]));
        assert!(close(p.at(25.0).0, [1.0, 0.5]));
        assert_eq!(p.at(40.0), (Vec2::new(1.0, 1.0), true));
        // reverse: 2.5 m travelled is 0.5 m back from the end
        assert!(close(path(PathEnd::Reverse).at(35.0).0, [1.0, 0.5]));
        // loop: back to the start along the closing edge (√2 m), then round again
        let l = path(PathEnd::Loop);
        let half_diag = 2.0 + 2f64.sqrt() / 2.0;
        assert!(close(l.at(10.0 + half_diag * 10.0).0, [0.5, 0.5]));
        assert!(close(
            l.at(10.0 + (2.0 + 2f64.sqrt()) * 10.0 + 5.0).0,
            [0.5, 0.0]
        ));
    }

    #[test]
    fn a_robot_inside_an_obstacle_goes_just_outside_its_nearest_edge() {
        let sq = |x0: f64, y0: f64, x1: f64, y1: f64| {
            Polygon::new(vec![
                Vec2::new(x0, y0),
                Vec2::new(x1, y0),
                Vec2::new(x1, y1),
                Vec2::new(x0, y1),
            ])
            .unwrap()
        };
        let disc = |x| Disc {
            centre: Vec2::new(x, 0.0),
            radius: 0.2,
        };
        for obstacle in [sq(-0.3, -0.45, 0.3, 0.45), {
            let mut p = sq(-0.3, -0.45, 0.3, 0.45);
            p.pts.reverse();
            p
        }] {
            let geo = Geometry::new(Vec2::new(3.0, 2.5), vec![obstacle], disc(-1.0), disc(1.0));
            let q = nearest_free(&geo, Vec2::new(0.25, 0.1));
            assert!(geo.is_free(q), "{q:?}");
            assert!((q - Vec2::new(0.3, 0.1)).norm() < 1e-5, "{q:?}");
        }
        // between two touching obstacles the edge points are not free: the ring search
        let geo = Geometry::new(
            Vec2::new(3.0, 2.5),
            vec![
                sq(-0.3, -0.3, 0.0, 0.3),
                sq(0.0, -0.3, 0.3, 0.3),
                sq(-0.3, 0.3, 0.3, 0.6),
            ],
            disc(-1.0),
            disc(1.0),
        );
        let q = nearest_free(&geo, Vec2::new(-0.01, 0.29));
        assert!(geo.is_free(q), "{q:?}");
    }

    #[test]
    fn recovery_is_the_first_window_after_the_event_with_the_pre_event_trip_count() {
        // 10 trips in (50, 100], none in (100, 130], then one per second
        let mut times: Vec<f64> = (0..10).map(|k| 55.0 + 5.0 * k as f64).collect();
        times.extend((131..=200).map(|t| t as f64));
        let rec = EventRecord {
            index: 0,
            kind: EventKind::MoveFood,
            time_s: 100.0,
            pushed_agents: 0,
            pushed_beacons: 0,
        };
        let f = vec![4u32; 200];
        let s = &summaries(&[rec], &times, &f, 1.0, 200.0, 50.0)[0];
        assert_eq!((s.trips_before, s.trips_after), (10, 20));
        // (100, 150] already holds 20 ≥ 10 trips: recovered at once in the 50 s window sense
        assert_eq!(s.recovery_time_s, Some(0.0));
        assert_eq!(s.delay_before_s, Some(4.0 * 50.0 / 10.0));
        assert_eq!(s.delay_after_s, Some(4.0 * 50.0 / 20.0));
        // with W = 20: 4 trips in (80, 100]; (100 + r, 120 + r] holds ≥ 4 from r = 14
        let s = &summaries(&[rec_at(100.0)], &times, &f, 1.0, 200.0, 20.0)[0];
        assert_eq!(s.trips_before, 4);
        assert_eq!(s.recovery_time_s, Some(14.0));
        // never recovered within the run
        let s = &summaries(&[rec_at(100.0)], &times[..10], &f, 1.0, 200.0, 20.0)[0];
        assert_eq!(s.recovery_time_s, None);
    }

    fn rec_at(t: f64) -> EventRecord {
        EventRecord {
            index: 0,
            kind: EventKind::MoveFood,
            time_s: t,
            pushed_agents: 0,
            pushed_beacons: 0,
        }
    }
}
