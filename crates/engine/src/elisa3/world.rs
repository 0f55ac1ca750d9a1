//! The Elisa-3 rigid-body world on rapier2d.

use rand_distr::{Distribution, StandardNormal};
use rapier2d::prelude::*;
use rayon::prelude::*;
use std::f64::consts::FRAC_PI_4;
use swarm_controller::seeding::{rng_for, Stream};
use swarm_controller::wrap_angle;
use swarm_controller::{Region, Vec2};

use super::ir_grid::{IrGrid, RobotCells};
use super::params::{Elisa3Params, IR_MAX};
use super::triangulate::convex_pieces;
use super::Elisa3Error;
use crate::geometry::{point_segment_distance, Geometry};

/// Worlds with at least this many robots read their IR sensors on the rayon pool.
const PARALLEL_IR_MIN: usize = 256;

/// Natural frequency of the contact constraints (Hz); see `Elisa3World::new`.
const CONTACT_HZ: Real = 120.0;

/// See `IrModel::range`.
const RANGE_SLACK: f64 = 1e-6;

/// Half-thickness of the four arena walls (cuboids just outside the arena).
const WALL_HALF_THICKNESS: f64 = 0.25;

/// With several physics regions, the cuts between them move to the robots' x quantiles
/// every this many ticks (1 s at the default tick).
const RECUT_TICKS: u64 = 16;

/// The `user_data` of a ghost's collider (a robot of another region, see
/// [`Elisa3World::sync_ghosts`]).
const GHOST: u128 = 1;

/// One robot: its region, its rapier body and collider there, its wheel command, whether
/// it moves.
#[derive(Clone, Copy, Debug)]
struct Robot {
    region: usize,
    body: RigidBodyHandle,
    collider: ColliderHandle,
    /// [left, right] wheel speeds (m/s), already clamped.
    wheels: [f64; 2],
    enabled: bool,
}

/// The IR table as parallel arrays.
#[derive(Clone, Debug)]
struct IrModel {
    d: Vec<f64>,
    v: Vec<f64>,
    s: Vec<f64>,
    noise: bool,
}

impl IrModel {
    fn new(p: &Elisa3Params) -> IrModel {
        IrModel {
            d: p.ir_table.iter().map(|q| q.distance).collect(),
            v: p.ir_table.iter().map(|q| q.value).collect(),
            s: p.ir_table.iter().map(|q| q.noise).collect(),
            noise: p.sensor_noise,
        }
    }

    /// The last table distance, plus 1 µm so that a surface exactly at the end of the table
    /// is not lost to single-precision rounding of the ray cast.
    fn range(&self) -> f64 {
        self.d[self.d.len() - 1] + RANGE_SLACK
    }

    /// (value, relative noise) at `dist`, by linear interpolation; `None` beyond the table.
    #[inline]
    fn lookup(&self, dist: f64) -> Option<(f64, f64)> {
        if dist.is_nan() || dist > self.range() {
            return None;
        }
        let dist = dist.min(self.d[self.d.len() - 1]);
        if dist <= self.d[0] {
            return Some((self.v[0], self.s[0]));
        }
        let k = self
            .d
            .iter()
            .position(|&d| d >= dist)
            .unwrap_or(self.d.len() - 1);
        let (d0, d1) = (self.d[k - 1], self.d[k]);
        let t = (dist - d0) / (d1 - d0);
        Some((
            self.v[k - 1] + t * (self.v[k] - self.v[k - 1]),
            self.s[k - 1] + t * (self.s[k] - self.s[k - 1]),
        ))
    }
}

#[inline]
fn to_rapier(p: Vec2) -> Vector {
    Vector::new(p.x as Real, p.y as Real)
}

/// The Elisa-3 world: disc robots with differential drive in a rapier2d rigid-body world,
/// colliding with the arena walls, the obstacles and each other; eight IR rays per robot.
///
/// Robots are indexed `0..len()`. Methods taking an index panic if it is out of range, like
/// slice indexing; every other bad input (non-finite wheel speeds, positions) is handled.
///
/// With `regions` > 1 ([`Elisa3Params::regions`]) the arena is cut into vertical strips,
/// each its own rapier world, stepped in parallel: a robot is a body of the strip its centre
/// is in, and the strips next to it hold a copy of it (a ghost, whose own motion is thrown
/// away) while it is within reach of their robots' contacts. The cuts follow the robots' x
/// quantiles, so the strips hold about as many robots each.
pub struct Elisa3World {
    params: Elisa3Params,
    geometry: Geometry,
    seed: u64,
    ticks: u64,
    /// One rapier world per region (one: the whole arena), each with every static collider
    /// (the same handles in each).
    phys: Vec<PhysicsWorld>,
    /// The x of the cuts between the regions (ascending; one fewer than the regions).
    cuts: Vec<f64>,
    /// `ghosts[g][i]`: robot `i`'s ghost body in region `g`, if it has one there.
    ghosts: Vec<Vec<Option<RigidBodyHandle>>>,
    robots: Vec<Robot>,
    ir: IrModel,
    /// Sensor directions in the body frame: ps_k at −k·45°.
    sensor_dirs: [Vector; 8],
    /// Which colliders the IR rays of a robot can reach (see [`IrGrid`]).
    ir_grid: IrGrid,
}

impl Elisa3World {
    /// Build the world: static walls and obstacles, `n_robots` dynamic discs in a square
    /// formation centred on the nest centre, all facing +x (heading 0), all enabled, wheels
    /// stopped.
    pub fn new(
        geometry: &Geometry,
        n_robots: usize,
        params: &Elisa3Params,
        seed: u64,
    ) -> Result<Elisa3World, Elisa3Error> {
        if let Some((key, rule)) = params.validate_physics().into_iter().next() {
            return Err(Elisa3Error::InvalidParam { key, rule });
        }
        let slots = formation(geometry, n_robots, params)?;
        let r = params.body_radius;

        let regions = params.regions.max(1);
        let mut phys = Vec::with_capacity(regions);
        let mut statics = Vec::new();
        for _ in 0..regions {
            let (world, handles) = region_world(geometry, params)?;
            phys.push(world);
            statics = handles;
        }
        // the first cuts split the start positions (later ones follow the robots)
        let mut xs: Vec<f64> = slots.iter().map(|p| p.x).collect();
        let cuts = quantile_cuts(&mut xs, regions, geometry);
        let mut robots = Vec::with_capacity(n_robots);
        for &p in &slots {
            let region = region_of(&cuts, p.x);
            let builder = RigidBodyBuilder::dynamic()
                .translation(to_rapier(p))
                .rotation(0.0);
            let (body, collider) = insert_robot(&mut phys[region], params, builder, 0);
            robots.push(Robot {
                region,
                body,
                collider,
                wheels: [0.0, 0.0],
                enabled: true,
            });
        }
        let sensor_dirs = std::array::from_fn(|k| {
            let a = -(k as f64) * FRAC_PI_4;
            Vector::new(a.cos() as Real, a.sin() as Real)
        });
        let ir = IrModel::new(params);
        let mut w = Elisa3World {
            params: params.clone(),
            geometry: geometry.clone(),
            seed,
            ticks: 0,
            ghosts: vec![vec![None; n_robots]; regions],
            phys,
            cuts,
            robots,
            ir_grid: IrGrid::new(geometry.half, 0.0, r, &[]),
            ir,
            sensor_dirs,
        };
        w.refresh();
        let boxes: Vec<(ColliderHandle, Vec2, Vec2)> = statics
            .iter()
            .map(|&h| {
                let b = w.phys[0].colliders[h].compute_aabb();
                let v = |p: Vector| Vec2::new(p.x as f64, p.y as f64);
                (h, v(b.mins), v(b.maxs))
            })
            .collect();
        w.ir_grid = IrGrid::new(geometry.half, w.ir_reach(), r, &boxes);
        Ok(w)
    }

    /// Apply pending changes (poses set by hand, new bodies) to the collision structures
    /// without advancing time, so scene queries see the current poses. (A zero-dt physics
    /// step is not used: in rapier 0.36 it neither moves the colliders of a teleported body
    /// nor leaves the island manager ready for a later body-type change.)
    fn refresh(&mut self) {
        for phys in &mut self.phys {
            phys.detect_collisions(&(), &());
        }
    }

    /// Robot `i`'s body (in its region's world).
    #[inline]
    fn body(&self, i: usize) -> &RigidBody {
        let r = &self.robots[i];
        &self.phys[r.region].bodies[r.body]
    }

    /// Robot `i`'s collider (in its region's world).
    #[inline]
    fn collider(&self, i: usize) -> &Collider {
        let r = &self.robots[i];
        &self.phys[r.region].colliders[r.collider]
    }

    /// The number of physics regions ([`Elisa3Params::regions`]).
    pub fn regions(&self) -> usize {
        self.phys.len()
    }

    /// The physics region robot `i`'s body is in now (0 with one region).
    pub fn physics_region(&self, i: usize) -> usize {
        self.robots[i].region
    }

    /// The number of robots.
    pub fn len(&self) -> usize {
        self.robots.len()
    }

    /// Whether the world has no robots.
    pub fn is_empty(&self) -> bool {
        self.robots.is_empty()
    }

    /// Its physical parameters.
    pub fn params(&self) -> &Elisa3Params {
        &self.params
    }

    /// The arena: walls, obstacles and regions.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// Physics ticks done so far.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Simulated time (s).
    pub fn time(&self) -> f64 {
        self.ticks as f64 * self.params.physics_dt
    }

    /// Penetration depth the contact solver leaves uncorrected (m): the engine's overlap
    /// tolerance between two bodies at rest in contact.
    pub fn contact_slop(&self) -> f64 {
        self.phys[0].integration_parameters.allowed_linear_error() as f64
    }

    /// Command the wheels of robot `i` (m/s, positive forward), each clamped to
    /// ±`max_wheel_speed`; a non-finite speed counts as 0. Kept until changed.
    pub fn set_wheels(&mut self, i: usize, left_mps: f64, right_mps: f64) {
        let m = self.params.max_wheel_speed;
        let c = |x: f64| if x.is_finite() { x.clamp(-m, m) } else { 0.0 };
        self.robots[i].wheels = [c(left_mps), c(right_mps)];
    }

    /// The current wheel command of robot `i`.
    pub fn wheels(&self, i: usize) -> [f64; 2] {
        self.robots[i].wheels
    }

    /// One physics tick of `physics_dt`.
    ///
    /// Drive: the wheels have ideal traction. At the start of the tick every enabled robot's
    /// body velocity is set to the one its wheels command, forward speed v = (l + r)/2 along
    /// its heading (no sideways slip) and yaw rate ω = (r − l)/track; rapier then solves the
    /// contacts of the tick (a pushed robot may move, but keeps no momentum into the next
    /// tick) and integrates. Collisions are rapier's: speculative contacts for every pair
    /// within 2.2 × max wheel speed × dt, so neither walls nor other robots are tunnelled
    /// through at full speed.
    ///
    /// With several regions, each tick first moves every robot whose centre left its strip
    /// into the strip's world it is in now (and every 16 ticks the cuts to the robots' x
    /// quantiles), then places the ghosts (see [`Elisa3World::sync_ghosts`]), and steps the
    /// regions' worlds in parallel. Each region's world steps the same way whatever the
    /// thread count.
    pub fn step(&mut self) {
        let several = self.phys.len() > 1;
        if several {
            if self.ticks.is_multiple_of(RECUT_TICKS) {
                self.recut();
            }
            self.migrate();
            self.sync_ghosts();
        }
        for i in 0..self.robots.len() {
            let r = self.robots[i];
            if !r.enabled {
                continue;
            }
            let (lin, w, moving) = self.drive(i);
            let rb = &mut self.phys[r.region].bodies[r.body];
            rb.set_linvel(lin, moving);
            rb.set_angvel(w, moving);
        }
        if several {
            self.phys.par_iter_mut().for_each(|phys| phys.step());
        } else {
            self.phys[0].step();
        }
        self.ticks += 1;
    }

    /// The body velocity robot `i`'s wheels command (linear, angular for rapier) and
    /// whether it moves.
    #[inline]
    fn drive(&self, i: usize) -> (Vector, Real, bool) {
        let [l, rr] = self.robots[i].wheels;
        let v = 0.5 * (l + rr);
        let w = (rr - l) / self.params.wheel_track;
        let w_rapier = self.yaw_rate_for(w) as Real;
        let rot = self.body(i).rotation();
        let lin = Vector::new(
            (v * rot.cos() as f64) as Real,
            (v * rot.sin() as f64) as Real,
        );
        (lin, w_rapier, v != 0.0 || w != 0.0)
    }

    /// The strip of region `g`: [lower, upper) in x.
    fn strip(&self, g: usize) -> (f64, f64) {
        let lo = if g == 0 {
            f64::NEG_INFINITY
        } else {
            self.cuts[g - 1]
        };
        (lo, self.cuts.get(g).copied().unwrap_or(f64::INFINITY))
    }

    /// Move the cuts to the robots' x quantiles.
    fn recut(&mut self) {
        let mut xs: Vec<f64> = (0..self.robots.len())
            .map(|i| self.body(i).translation().x as f64)
            .collect();
        self.cuts = quantile_cuts(&mut xs, self.phys.len(), &self.geometry);
    }

    /// Every robot whose centre is outside its region's strip becomes a body of the region
    /// it is in (its ghost there, if any, goes), with the same pose, type and collider.
    fn migrate(&mut self) {
        for i in 0..self.robots.len() {
            let r = self.robots[i];
            let to = region_of(&self.cuts, self.body(i).translation().x as f64);
            if to == r.region {
                continue;
            }
            if let Some(h) = self.ghosts[to][i].take() {
                self.phys[to].remove_body_with_colliders(h, true);
            }
            let Some(old) = self.phys[r.region].remove_body_with_colliders(r.body, true) else {
                continue;
            };
            let builder = RigidBodyBuilder::new(body_type(r.enabled)).pose(*old.position());
            let (body, collider) = insert_robot(&mut self.phys[to], &self.params, builder, 0);
            self.robots[i] = Robot {
                region: to,
                body,
                collider,
                ..r
            };
        }
    }

    /// How far beyond a region's strip a robot of another region gets a ghost in it (m): a
    /// robot can touch one of the strip's within a tick when its centre is within two
    /// diameters and two full-speed ticks of the strip.
    fn ghost_margin(&self) -> f64 {
        let p = &self.params;
        4.0 * p.body_radius + 2.2 * p.max_wheel_speed * p.physics_dt + 1e-3
    }

    /// The ghosts of this tick: every robot within the margin of another region's strip has a
    /// copy there, a body of the same shape, mass and type, at its pose and with the velocity
    /// its wheels command, so that the region's robots meet it during the tick as they would
    /// meet the robot (the copy's own motion is thrown away: the robot's region moves the
    /// robot). What the copy does not feel is the robots of its own region farther than the
    /// margin from the cut, so a push through a line of robots across a cut is shared a little
    /// differently than in one world.
    fn sync_ghosts(&mut self) {
        let regions = self.phys.len();
        let strips: Vec<(f64, f64)> = (0..regions).map(|g| self.strip(g)).collect();
        let m = self.ghost_margin();
        for i in 0..self.robots.len() {
            let r = self.robots[i];
            let x = self.body(i).translation().x as f64;
            let near = |g: usize| {
                let (lo, hi) = strips[g];
                g != r.region && x >= lo - m && x < hi + m
            };
            if (0..regions).all(|g| !near(g) && self.ghosts[g][i].is_none()) {
                continue;
            }
            let pose = *self.body(i).position();
            let ty = body_type(r.enabled);
            let (lin, w, moving) = if r.enabled {
                self.drive(i)
            } else {
                (Vector::ZERO, 0.0, false)
            };
            for g in 0..regions {
                if g == r.region {
                    continue;
                }
                let phys = &mut self.phys[g];
                match (near(g), self.ghosts[g][i]) {
                    (true, existing) => {
                        let h = existing.unwrap_or_else(|| {
                            let b = RigidBodyBuilder::new(ty).pose(pose);
                            insert_robot(phys, &self.params, b, GHOST).0
                        });
                        self.ghosts[g][i] = Some(h);
                        let b = &mut phys.bodies[h];
                        if b.body_type() != ty {
                            b.set_body_type(ty, true);
                        }
                        b.set_position(pose, true);
                        if ty == RigidBodyType::Dynamic {
                            b.set_linvel(lin, moving);
                            b.set_angvel(w, moving);
                        }
                    }
                    (false, Some(h)) => {
                        phys.remove_body_with_colliders(h, true);
                        self.ghosts[g][i] = None;
                    }
                    (false, None) => {}
                }
            }
        }
    }

    /// The angular velocity to give rapier so that a free body turns by `w·dt` in one tick.
    /// Rapier integrates rotation linearised in each of its substeps (of length h): a body
    /// with angular velocity ω' turns by atan(ω'·h) per substep, so ω' = tan(w·h)/h. The
    /// substep angle is capped at 1.4 rad (far beyond what the wheels can do at 62.5 ms).
    #[inline]
    fn yaw_rate_for(&self, w: f64) -> f64 {
        if w == 0.0 {
            return 0.0;
        }
        let ip = &self.phys[0].integration_parameters;
        let h = ip.dt as f64 / ip.num_solver_iterations.max(1) as f64;
        (w * h).clamp(-1.4, 1.4).tan() / h
    }

    /// Position (m) and heading (rad, counter-clockwise from +x, in (−π, π]) of robot `i`.
    pub fn pose(&self, i: usize) -> (Vec2, f64) {
        let rb = self.body(i);
        let t = rb.translation();
        (
            Vec2::new(t.x as f64, t.y as f64),
            wrap_angle(rb.rotation().angle() as f64),
        )
    }

    /// The position of robot `i`'s centre (m).
    pub fn position(&self, i: usize) -> Vec2 {
        self.pose(i).0
    }

    /// The compass of robot `i`: its heading (rad, noise-free).
    pub fn compass(&self, i: usize) -> f64 {
        self.pose(i).1
    }

    /// Whether robot `i` is in the nest / the food.
    pub fn region(&self, i: usize) -> Region {
        self.geometry.region(self.position(i))
    }

    /// Enable or disable robot `i`. A disabled (or not yet released) robot becomes a fixed
    /// body where it stands: others collide with it and its IR shows it, but it does not
    /// move, is not pushed, and ignores its wheels.
    pub fn set_enabled(&mut self, i: usize, enabled: bool) {
        let r = &mut self.robots[i];
        if r.enabled == enabled {
            return;
        }
        r.enabled = enabled;
        self.phys[r.region].bodies[r.body].set_body_type(body_type(enabled), true);
    }

    /// Whether robot `i` is enabled (a dynamic body that follows its wheels).
    pub fn is_enabled(&self, i: usize) -> bool {
        self.robots[i].enabled
    }

    /// Teleport robot `i` (for tests and scripted set-ups), with its velocity zeroed. The
    /// centre must be in the free space at least a body radius from every wall and obstacle;
    /// overlap with other robots is not checked (the solver pushes them apart).
    pub fn set_pose(&mut self, i: usize, position: Vec2, heading: f64) -> Result<(), Elisa3Error> {
        self.set_poses(&[(i, position, heading)])
    }

    /// [`set_pose`](Self::set_pose) for many robots at once (one collision update). Nothing
    /// moves unless every pose is acceptable.
    pub fn set_poses(&mut self, poses: &[(usize, Vec2, f64)]) -> Result<(), Elisa3Error> {
        let r = self.params.body_radius;
        for &(i, position, heading) in poses {
            assert!(i < self.robots.len(), "robot index {i} out of range");
            if !heading.is_finite() || !clear_of_walls(&self.geometry, position, r) {
                return Err(Elisa3Error::NotFree {
                    x: position.x,
                    y: position.y,
                });
            }
        }
        for &(i, position, heading) in poses {
            let r = &self.robots[i];
            let rb = &mut self.phys[r.region].bodies[r.body];
            rb.set_position(Pose::new(to_rapier(position), heading as Real), true);
            rb.set_linvel(Vector::ZERO, false);
            rb.set_angvel(0.0, false);
        }
        self.refresh();
        Ok(())
    }

    /// Distance (m) from each sensor of robot `i` along its ray to the nearest surface (wall,
    /// obstacle or other robot), or `f64::INFINITY` beyond the table's range. Sensor k sits
    /// `sensor_radius` from the centre at heading − k·45° (clockwise numbering: ps2 looks
    /// right) and looks outwards. A sensor inside another body reads 0.
    pub fn ir_ranges(&self, i: usize) -> [f64; 8] {
        let c = self.body(i).translation();
        let reach = self.params.sensor_radius as Real + self.ir.range() as Real;
        let aabb = Aabb::new(c - Vector::splat(reach), c + Vector::splat(reach));
        let me = self.robots[i];
        let qps: Vec<_> = self
            .phys
            .iter()
            .map(|p| {
                p.broad_phase.as_query_pipeline(
                    p.narrow_phase.query_dispatcher(),
                    &p.bodies,
                    &p.colliders,
                    QueryFilter::default(),
                )
            })
            .collect();
        // every region's colliders but the ghosts (the robots are each in one region, the
        // static colliders in all: a ray keeps its nearest hit, so a repeat changes nothing)
        let candidates = qps.iter().enumerate().flat_map(|(g, qp)| {
            qp.intersect_aabb_conservative(aabb)
                .filter(move |&(h, co)| {
                    co.user_data != GHOST && !(g == me.region && h == me.collider)
                })
                .map(|(_, co)| co)
        });
        self.cast_rays(i, candidates)
    }

    /// [`Elisa3World::ir_ranges`] with the candidates of the IR grid (`cells`: this tick's
    /// robots sorted into it, `pos` their centres): the same distances.
    fn ir_ranges_near(&self, i: usize, cells: &RobotCells, pos: &[Vec2]) -> [f64; 8] {
        let p = pos[i];
        let colliders = &self.phys[0].colliders;
        let statics = self.ir_grid.statics_near(p);
        // a robot farther than reach + radius (and a margin for the rays' single-precision
        // arithmetic) is out of every ray's reach
        let far = self.ir_reach() + self.params.body_radius + 1e-4;
        let mut robots = self
            .ir_grid
            .robots_near(cells, p)
            .filter(|&j| j != i && (pos[j] - p).norm_squared() <= far * far)
            .peekable();
        if statics.is_empty() && robots.peek().is_none() {
            return [f64::INFINITY; 8];
        }
        let robots = robots.map(|j| self.collider(j));
        let all = statics.iter().map(|&h| &colliders[h]).chain(robots);
        self.cast_rays(i, all)
    }

    /// How far an IR ray reaches from a robot's centre (m): the sensor ring and the table.
    fn ir_reach(&self) -> f64 {
        self.params.sensor_radius + self.ir.range()
    }

    /// The eight rays of robot `i` cast against `candidates` (a superset of the colliders
    /// they can hit, without its own): the nearest hit of each, within range.
    fn cast_rays<'c>(&self, i: usize, candidates: impl Iterator<Item = &'c Collider>) -> [f64; 8] {
        let max = self.ir.range();
        let rb = self.body(i);
        let c = rb.translation();
        let rot = *rb.rotation();
        let sr = self.params.sensor_radius as Real;
        let rays: [Ray; 8] = std::array::from_fn(|k| {
            let d = rot * self.sensor_dirs[k];
            Ray::new(c + d * sr, d)
        });
        // each ray keeps its nearest hit: the order of the candidates does not matter
        let mut best = [max as Real; 8];
        let mut hit = [false; 8];
        for co in candidates {
            let (shape, pos) = (co.shape(), co.position());
            for k in 0..8 {
                if let Some(t) = shape.cast_ray(pos, &rays[k], best[k], true) {
                    best[k] = t;
                    hit[k] = true;
                }
            }
        }
        std::array::from_fn(|k| {
            if hit[k] {
                best[k] as f64
            } else {
                f64::INFINITY
            }
        })
    }

    /// The same distances through rapier's whole-scene ray cast (one query per ray and
    /// region, ghosts left out). Slower; kept as the reference `ir_ranges` is tested against.
    pub fn ir_ranges_reference(&self, i: usize) -> [f64; 8] {
        let max = self.ir.range();
        let me = self.robots[i];
        let rb = self.body(i);
        let c = rb.translation();
        let rot = *rb.rotation();
        let sr = self.params.sensor_radius as Real;
        let real = |_: ColliderHandle, co: &Collider| co.user_data != GHOST;
        let qps: Vec<_> = self
            .phys
            .iter()
            .enumerate()
            .map(|(g, p)| {
                let mut filter = QueryFilter::default().predicate(&real);
                if g == me.region {
                    filter = filter.exclude_collider(me.collider);
                }
                p.broad_phase.as_query_pipeline(
                    p.narrow_phase.query_dispatcher(),
                    &p.bodies,
                    &p.colliders,
                    filter,
                )
            })
            .collect();
        std::array::from_fn(|k| {
            let d = rot * self.sensor_dirs[k];
            let ray = Ray::new(c + d * sr, d);
            qps.iter()
                .filter_map(|qp| qp.cast_ray(&ray, max as Real, true))
                .map(|(_, t)| t as f64)
                .min_by(f64::total_cmp)
                .unwrap_or(f64::INFINITY)
        })
    }

    /// Readings from distances: the table value, times `1 + N(0, σ²)` with σ the table's
    /// relative noise (drawn from the `Sensors` stream at (tick, i), one draw per sensor in
    /// order), clamped to [0, 1023]; 0 beyond the range.
    fn ir_values(&self, i: usize, tick: u64, ranges: &[f64; 8]) -> [f64; 8] {
        let mut out = [0.0; 8];
        let mut any = false;
        let mut sig = [0.0; 8];
        for k in 0..8 {
            if let Some((v, s)) = self.ir.lookup(ranges[k]) {
                out[k] = v;
                sig[k] = s;
                any = true;
            }
        }
        if any && self.ir.noise {
            let mut rng = rng_for(self.seed, Stream::Sensors, tick, i as u64);
            for k in 0..8 {
                let z: f64 = StandardNormal.sample(&mut rng);
                out[k] = (out[k] * (1.0 + sig[k] * z)).clamp(0.0, IR_MAX);
            }
        }
        out
    }

    /// The eight IR readings of robot `i` (index = sensor number). `tick` selects the noise
    /// draw (use the physics tick), so the result does not depend on call order.
    pub fn read_ir(&self, i: usize, tick: u64) -> [f64; 8] {
        let r = self.ir_ranges(i);
        self.ir_values(i, tick, &r)
    }

    /// The readings of every robot into `out` (resized to `len()`), in parallel for large
    /// worlds; identical to calling [`read_ir`](Self::read_ir) for each robot.
    pub fn read_ir_all(&self, tick: u64, out: &mut Vec<[f64; 8]>) {
        out.resize(self.robots.len(), [0.0; 8]);
        let pos: Vec<Vec2> = (0..self.robots.len())
            .map(|i| {
                let t = self.body(i).translation();
                Vec2::new(t.x as f64, t.y as f64)
            })
            .collect();
        let mut cells = RobotCells::default();
        self.ir_grid.sort_robots(&pos, &mut cells);
        let read = |i: usize| {
            let r = self.ir_ranges_near(i, &cells, &pos);
            self.ir_values(i, tick, &r)
        };
        if self.robots.len() >= PARALLEL_IR_MIN {
            out.par_iter_mut()
                .enumerate()
                .with_min_len(64)
                .for_each(|(i, o)| *o = read(i));
        } else {
            for (i, o) in out.iter_mut().enumerate() {
                *o = read(i);
            }
        }
    }
}

/// A rapier world with the integration parameters of `params` and every static collider of
/// `geometry` (the four walls, then each obstacle's convex pieces), on one fixed body; also
/// the static colliders' handles, in that order.
fn region_world(
    geometry: &Geometry,
    params: &Elisa3Params,
) -> Result<(PhysicsWorld, Vec<ColliderHandle>), Elisa3Error> {
    let r = params.body_radius;
    let dt = params.physics_dt;
    let mut phys = PhysicsWorld::new();
    phys.gravity = Vector::ZERO;
    let ip = &mut phys.integration_parameters;
    ip.dt = dt as Real;
    // Tolerances scale with the robot size: slop 0.005·d = 0.27 mm, recovery ≤ 3·d/s.
    ip.length_unit = (2.0 * r) as Real;
    ip.num_solver_iterations = params.solver_iterations;
    // Speculative contacts for every pair closer than two robots' full-speed travel in
    // one tick (2.2 × 0.6 m/s × 62.5 ms = 8.25 cm): a robot is stopped by a neighbour that
    // is itself stopped during the tick (a queue into a wall), and two robots driving
    // head-on at full speed meet. (Rapier's per-body soft-CCD is not used: it drops pairs
    // without relative velocity, which misses the queue.)
    ip.normalized_prediction_distance = (2.2 * params.max_wheel_speed * dt / (2.0 * r)) as Real;
    // Stiffer contacts than rapier's default 30 Hz: with 62.5 ms ticks and velocity
    // commands renewed every tick, a queue of 10 robots shoving into a wall at full speed
    // settles 2 mm deep at 120 Hz (7 mm at 30 Hz).
    ip.contact_softness.natural_frequency = CONTACT_HZ;
    ip.static_contact_softness.natural_frequency = 2.0 * CONTACT_HZ;
    // No swept CCD: the speculative contacts above already cover a full-speed tick, and
    // every static collider is solid (cuboid walls, convex obstacle pieces).
    ip.max_ccd_substeps = 0;

    // static geometry: one fixed body holding the walls and every obstacle piece
    let ground = phys.insert_body(RigidBodyBuilder::fixed());
    let mut statics = Vec::new();
    let (hx, hy) = (geometry.half.x, geometry.half.y);
    let t = WALL_HALF_THICKNESS.max(4.0 * r);
    let walls = [
        (Vec2::new(hx + t, 0.0), Vec2::new(t, hy + 2.0 * t)),
        (Vec2::new(-hx - t, 0.0), Vec2::new(t, hy + 2.0 * t)),
        (Vec2::new(0.0, hy + t), Vec2::new(hx + 2.0 * t, t)),
        (Vec2::new(0.0, -hy - t), Vec2::new(hx + 2.0 * t, t)),
    ];
    for (c, h) in walls {
        let co = ColliderBuilder::cuboid(h.x as Real, h.y as Real)
            .translation(to_rapier(c))
            .friction(params.friction as Real)
            .restitution(params.restitution as Real);
        statics.push(phys.insert_collider(co, Some(ground)));
    }
    for builder in obstacle_colliders(geometry)? {
        let co = builder
            .friction(params.friction as Real)
            .restitution(params.restitution as Real);
        statics.push(phys.insert_collider(co, Some(ground)));
    }
    Ok((phys, statics))
}

/// The body type of a robot: dynamic when enabled, fixed (others bump into it, it does not
/// move) when disabled or not yet released.
fn body_type(enabled: bool) -> RigidBodyType {
    if enabled {
        RigidBodyType::Dynamic
    } else {
        RigidBodyType::Fixed
    }
}

/// A robot's disc collider (mass, inertia, friction and restitution of `params`).
fn robot_collider(params: &Elisa3Params) -> ColliderBuilder {
    let r = params.body_radius;
    ColliderBuilder::ball(r as Real)
        .mass_properties(MassProperties::new(
            Vector::ZERO,
            params.mass as Real,
            (0.5 * params.mass * r * r * params.inertia_factor) as Real,
        ))
        .friction(params.friction as Real)
        .restitution(params.restitution as Real)
}

/// Insert a robot built from `body` (its type and pose set) with its collider, whose
/// `user_data` is `tag` (0: a robot, [`GHOST`]: a copy of another region's), into `phys`.
fn insert_robot(
    phys: &mut PhysicsWorld,
    params: &Elisa3Params,
    body: RigidBodyBuilder,
    tag: u128,
) -> (RigidBodyHandle, ColliderHandle) {
    let body = phys.insert_body(body.allow_fast_rotation(true));
    let collider = phys.insert_collider(robot_collider(params).user_data(tag), Some(body));
    (body, collider)
}

/// The region whose strip holds `x`, between the ascending `cuts`.
#[inline]
fn region_of(cuts: &[f64], x: f64) -> usize {
    cuts.partition_point(|&c| c <= x)
}

/// The x of the cuts that split `xs` (reordered) into `regions` groups of about equal size
/// (ascending; empty for one region). Without enough robots the arena is cut evenly.
fn quantile_cuts(xs: &mut [f64], regions: usize, geometry: &Geometry) -> Vec<f64> {
    let n = xs.len();
    if regions <= 1 {
        return Vec::new();
    }
    if n < regions {
        let (lo, w) = (-geometry.half.x, 2.0 * geometry.half.x);
        return (1..regions)
            .map(|j| lo + w * j as f64 / regions as f64)
            .collect();
    }
    xs.sort_unstable_by(f64::total_cmp);
    (1..regions).map(|j| xs[j * n / regions]).collect()
}

/// Is the disc of radius `r` at `p` inside the free space, touching no wall or obstacle?
fn clear_of_walls(g: &Geometry, p: Vec2, r: f64) -> bool {
    p.x.is_finite()
        && p.y.is_finite()
        && g.is_free(p)
        && g.segments()
            .iter()
            .all(|s| point_segment_distance(p, s) >= r)
}

/// The start slots: a grid of ⌈√n⌉ columns, centred on the nest centre.
/// The solid pieces of every obstacle (convex parts), as colliders to be placed.
fn obstacle_colliders(geometry: &Geometry) -> Result<Vec<ColliderBuilder>, Elisa3Error> {
    let mut out = Vec::new();
    for (index, o) in geometry.obstacles.iter().enumerate() {
        let pieces = convex_pieces(&o.pts).ok_or(Elisa3Error::BadObstacle { index })?;
        for piece in pieces {
            let pts: Vec<Vector> = piece.iter().map(|&p| to_rapier(p)).collect();
            let builder = if pts.len() == 3 {
                Some(ColliderBuilder::triangle(pts[0], pts[1], pts[2]))
            } else {
                ColliderBuilder::convex_polyline(pts)
            };
            out.push(builder.ok_or(Elisa3Error::BadObstacle { index })?);
        }
    }
    Ok(out)
}

/// Whether `n_robots` Elisa-3 bodies with `params` can be built in `geometry`, without
/// building them: the physics parameters are valid, the start formation fits at the nest and
/// every obstacle splits into solid pieces. [`Elisa3World::new`] fails exactly when this does.
pub fn check_layout(
    geometry: &Geometry,
    n_robots: usize,
    params: &Elisa3Params,
) -> Result<(), Elisa3Error> {
    if let Some((key, rule)) = params.validate_physics().into_iter().next() {
        return Err(Elisa3Error::InvalidParam { key, rule });
    }
    formation(geometry, n_robots, params)?;
    obstacle_colliders(geometry)?;
    Ok(())
}

fn formation(g: &Geometry, n: usize, p: &Elisa3Params) -> Result<Vec<Vec2>, Elisa3Error> {
    if n == 0 {
        return Ok(Vec::new());
    }
    let s = p.formation_spacing;
    let r = p.body_radius;
    let cols = ((n as f64).sqrt().ceil() as usize).max(1);
    let rows = n.div_ceil(cols);
    let (w, h) = (
        (cols - 1) as f64 * s + 2.0 * r,
        (rows - 1) as f64 * s + 2.0 * r,
    );
    let size = g.size();
    if w >= size.x || h >= size.y {
        return Err(Elisa3Error::TooManyRobots {
            n,
            cols,
            rows,
            spacing: s,
            width: size.x,
            height: size.y,
        });
    }
    let c = g.nest.centre;
    let mut out = Vec::with_capacity(n);
    for slot in 0..n {
        let (row, col) = (slot / cols, slot % cols);
        let q = c + Vec2::new(
            (col as f64 - (cols - 1) as f64 / 2.0) * s,
            (row as f64 - (rows - 1) as f64 / 2.0) * s,
        );
        if !clear_of_walls(g, q, r) {
            return Err(Elisa3Error::FormationDoesNotFit {
                slot,
                x: q.x,
                y: q.y,
            });
        }
        out.push(q);
    }
    Ok(out)
}
