//! The live view's frame (`orchestrator sim|run --view`, `orchestrator view DIR`): a compact
//! binary snapshot of a running swarm, sized to what the page shows. Built from what the
//! lockstep driver already holds (its snapshots, the world's positions, its counters); the
//! page decodes it with typed arrays, no parsing.
//!
//! The page asks for a [`ViewRequest`]: the part of the arena it shows, a raster size, a
//! level-of-detail threshold, a robot to inspect. A frame then carries either every robot in
//! that part (padded by the radio range, so that a beacon just outside still shows its
//! field) — when there are at most `lod` of them — or a density raster of it (robots per
//! cell by role, and the strongest ω^F1, ω^F2 of a cell's beacons): its size depends on the
//! page, never on N. With the default request (the whole arena, no threshold) every robot is
//! listed in id order.
//!
//! Layout (little endian): a [`HEADER`]-byte header, then the listed robots (`m` of them)
//! as arrays: `u32` ids, ten `f32` arrays (x, y, heading, ω^F1, ω^F2, Σω, v^F1 x, v^F1 y,
//! v^F2 x, v^F2 y), `u8` states, `u8` liveness, zero padding to 4 bytes; then the raster
//! (`w × h` cells, row 0 at the top): [`RASTER_LAYERS`] `u8` arrays of counts (beacons,
//! F1, F2, F3/F4, not alive; 255 means 255 or more), padding to 4 bytes, and when the page
//! shows the pheromone layer ([`FLAG_HEAT`]) two `f32` arrays (strongest ω^F1, ω^F2);
//! then `k` `f32` trip times; then the inspected robot as UTF-8 JSON.
//!
//! | offset | type | field |
//! |---|---|---|
//! | 0 | u32 | magic [`MAGIC`] |
//! | 4 | u32 | n, robots in the run |
//! | 8 | f64 | simulated time (s) |
//! | 16 | f64 | wall time since the run started (s) |
//! | 24..52 | u32 × 7 | trips, beacons, foragers, dead, respawned, rejected, downlink overflow |
//! | 52 | u32 | flags ([`FLAG_PAUSED`], …) |
//! | 56 | f64 | the pace in simulated s per wall s (0: not paced on the wall clock) |
//! | 64 | u32 | m, robots listed |
//! | 68 | u16 × 2 | raster width, height (0: no raster) |
//! | 72 | f32 × 4 | the part of the arena covered: x0, y0, x1, y1 (m) |
//! | 88 | u32 | k, trip times that follow the raster (the fleet's link; the page reads `/api/trips`) |
//! | 92 | u32 | bytes of the inspected robot's JSON (0: none) |
//!
//! A raster cell costs 5 bytes (13 with the weights); a listed robot 46.

use crate::lockstep::{HeardLast, Lockstep};
use crate::run_state::{Counters, Liveness, Roles};
use crate::world::World;
use swarm_controller::{State, MAX_LEGS};

/// "SWV2".
pub const MAGIC: u32 = 0x3256_5753;
/// Header size in bytes (keeps the arrays aligned).
pub const HEADER: usize = 96;
/// Bytes per listed robot.
pub const PER_ROBOT: usize = 4 + 10 * 4 + 2;
/// Byte offset of the header's flags.
pub const FLAGS_OFFSET: usize = 52;
/// Byte offset of the header's speed (`f64`).
pub const SPEED_OFFSET: usize = 56;
/// Byte offset of the header's dead counter (`u32`).
pub const DEAD_OFFSET: usize = 36;
/// Header flag: the whole run is paused.
pub const FLAG_PAUSED: u32 = 1;
/// Header flag: the run has ended; this is its last frame.
pub const FLAG_FINISHED: u32 = 2;
/// Header flag: paced by the page (`--view-speed page`).
pub const FLAG_PACE_PAGE: u32 = 4;
/// Header flag: not paced (`--view-speed max`, or a lockstep fleet).
pub const FLAG_PACE_MAX: u32 = 8;
/// Header flag: a paused run can go one step at a time (`sim`, a lockstep fleet).
pub const FLAG_STEPPABLE: u32 = 16;
/// Header flag: the raster carries its cells' strongest beacon weights.
pub const FLAG_HEAT: u32 = 32;
/// Raster layers: beacons, F1, F2, F3 and F4 (tours), robots not alive (paused or dead).
pub const RASTER_LAYERS: usize = 5;
/// The largest raster side a request may ask for.
pub const MAX_RASTER: u16 = 1024;

/// Robot state codes.
pub const STATE_BEACON: u8 = 0;
/// A forager in F1.
pub const STATE_F1: u8 = 1;
/// A forager in F2.
pub const STATE_F2: u8 = 2;
/// Not released yet (not drawn).
pub const STATE_UNRELEASED: u8 = 3;
/// Tours: foragers of legs 3 and 4.
pub const STATE_F3: u8 = 4;
/// A forager in F4.
pub const STATE_F4: u8 = 5;

/// Liveness codes.
pub const LIVE_ALIVE: u8 = 0;
/// Paused by a temporary failure, or from the view.
pub const LIVE_PAUSED: u8 = 1;
/// Crashed or stalled.
pub const LIVE_DEAD: u8 = 2;

/// The header's figures.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameHead {
    /// Number of robots in the run.
    pub n: u32,
    /// Simulated time (s).
    pub time_s: f64,
    /// Wall time since the run started (s).
    pub wall_s: f64,
    /// Trips completed so far.
    pub trips: u32,
    /// Alive beacons.
    pub beacons: u32,
    /// Alive foragers.
    pub foragers: u32,
    /// Agents that left the run (crashed or stalled).
    pub dead: u32,
    /// Agents respawned as fresh agents.
    pub respawned: u32,
    /// Uplinks rejected.
    pub rejected: u32,
    /// Downlink frames a full agent queue did not take.
    pub overflow: u32,
    /// Flags ([`FLAG_PAUSED`], …).
    pub flags: u32,
    /// The pace (simulated s per wall s; 0: not paced on the wall clock).
    pub speed: f64,
}

/// One robot of a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameRobot {
    /// Its agent id.
    pub id: u32,
    /// x coordinate (m).
    pub x: f32,
    /// y coordinate (m).
    pub y: f32,
    /// Compass heading α (rad).
    pub heading: f32,
    /// A beacon's weights ω^{F1}, ω^{F2}.
    pub w: [f32; 2],
    /// A beacon's summed weights Σ_j ω^{F_j} (every leg of a tour).
    pub w_sum: f32,
    /// A beacon's guiding velocities v^{F1}, v^{F2} as [x, y] (m/s).
    pub v: [[f32; 2]; 2],
    /// State code (`STATE_*`).
    pub state: u8,
    /// Liveness code (`LIVE_*`).
    pub live: u8,
}

/// What the page shows, so that a frame carries no more than that.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewRequest {
    /// The part of the arena shown, `[x0, y0, x1, y1]` (m); `None`: all of it.
    pub rect: Option<[f32; 4]>,
    /// Raster cells `[w, h]` for a crowded view (`[0, 0]`: never a raster).
    pub raster: [u16; 2],
    /// List the robots one by one when at most this many are in view; else the raster.
    pub lod: u32,
    /// The robot whose details the frame carries.
    pub inspect: Option<u32>,
    /// Inspect the robot nearest to `[x, y]` within `r` (m) instead.
    pub pick: Option<[f32; 3]>,
    /// A raster also carries its cells' strongest ω^F1, ω^F2 (the pheromone layer).
    pub heat: bool,
}

impl Default for ViewRequest {
    /// Every robot, listed; nothing inspected.
    fn default() -> Self {
        ViewRequest {
            rect: None,
            raster: [0, 0],
            lod: u32::MAX,
            inspect: None,
            pick: None,
            heat: false,
        }
    }
}

/// Bytes of a [`ViewRequest`] on the fleet's view link.
pub const REQUEST_BYTES: usize = 44;

impl ViewRequest {
    /// The request with every value checked: a rect of finite, ordered corners, raster
    /// sides at most [`MAX_RASTER`], a finite pick with a positive radius; `Err` names the
    /// first rule broken.
    pub fn checked(self) -> Result<ViewRequest, String> {
        if let Some([x0, y0, x1, y1]) = self.rect {
            if ![x0, y0, x1, y1].iter().all(|v| v.is_finite()) || x1 <= x0 || y1 <= y0 {
                return Err("rect: expected finite x0 < x1, y0 < y1 (m)".into());
            }
        }
        if self.raster.iter().any(|&s| s > MAX_RASTER) {
            return Err(format!("raster: at most {MAX_RASTER} cells a side"));
        }
        if let Some([x, y, r]) = self.pick {
            if !(x.is_finite() && y.is_finite() && r.is_finite() && r > 0.0) {
                return Err("pick: expected a finite point and a radius > 0 (m)".into());
            }
        }
        Ok(self)
    }

    /// The request as [`REQUEST_BYTES`] bytes (the fleet's view link).
    pub fn to_bytes(&self) -> [u8; REQUEST_BYTES] {
        let mut b = [0u8; REQUEST_BYTES];
        let rect = self.rect.unwrap_or([f32::NAN; 4]);
        for (k, v) in rect.iter().enumerate() {
            b[4 * k..4 * k + 4].copy_from_slice(&v.to_le_bytes());
        }
        b[16..18].copy_from_slice(&self.raster[0].to_le_bytes());
        b[18..20].copy_from_slice(&self.raster[1].to_le_bytes());
        b[20..24].copy_from_slice(&self.lod.to_le_bytes());
        b[24..28].copy_from_slice(&self.inspect.unwrap_or(u32::MAX).to_le_bytes());
        let pick = self.pick.unwrap_or([f32::NAN; 3]);
        for (k, v) in pick.iter().enumerate() {
            b[28 + 4 * k..32 + 4 * k].copy_from_slice(&v.to_le_bytes());
        }
        b[40..44].copy_from_slice(&u32::from(self.heat).to_le_bytes());
        b
    }

    /// The request of [`ViewRequest::to_bytes`]'s bytes (`Err`: a rule it breaks).
    pub fn from_bytes(b: &[u8; REQUEST_BYTES]) -> Result<ViewRequest, String> {
        let f = |o: usize| f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
        let u = |o: usize| u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
        let rect = [f(0), f(4), f(8), f(12)];
        let pick = [f(28), f(32), f(36)];
        ViewRequest {
            rect: (!rect[0].is_nan()).then_some(rect),
            raster: [
                u16::from_le_bytes([b[16], b[17]]),
                u16::from_le_bytes([b[18], b[19]]),
            ],
            lod: u(20),
            inspect: Some(u(24)).filter(|&i| i != u32::MAX),
            pick: (!pick[0].is_nan()).then_some(pick),
            heat: u(40) & 1 != 0,
        }
        .checked()
    }
}

/// The state code of a controller state.
pub fn state_code(s: State) -> u8 {
    match s {
        State::Beacon => STATE_BEACON,
        State::Forager(f) => [STATE_F1, STATE_F2, STATE_F3, STATE_F4][f.idx().min(3)],
    }
}

/// The state code of a trace's state column (`B`, `F1`, `F2`).
pub fn state_code_of_label(s: &str) -> u8 {
    match s {
        "B" => STATE_BEACON,
        "F2" => STATE_F2,
        "F3" => STATE_F3,
        "F4" => STATE_F4,
        _ => STATE_F1,
    }
}

/// The name of a state code (`B`, `F1`, …, `unreleased`).
pub fn state_label(code: u8) -> &'static str {
    match code {
        STATE_BEACON => "B",
        STATE_F1 => "F1",
        STATE_F2 => "F2",
        STATE_F3 => "F3",
        STATE_F4 => "F4",
        _ => "unreleased",
    }
}

/// The name of a liveness code.
pub fn live_label(code: u8) -> &'static str {
    match code {
        LIVE_ALIVE => "alive",
        LIVE_PAUSED => "paused",
        _ => "dead",
    }
}

/// Byte offsets of a frame's sections.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    /// Robots listed.
    pub m: usize,
    /// Raster cells.
    pub cells: usize,
    /// Start of the listed robots' ids.
    pub robots: usize,
    /// Start of the raster's counts.
    pub counts: usize,
    /// Start of the raster's strongest weights.
    pub heat: usize,
    /// Start of the trip times.
    pub trips: usize,
    /// Start of the inspected robot's JSON.
    pub inspect: usize,
    /// The frame's length.
    pub len: usize,
}

const fn pad4(x: usize) -> usize {
    x.div_ceil(4) * 4
}

impl Layout {
    /// The layout of `m` robots, `cells` raster cells (with their weights: `heat`), `k` trip
    /// times and `json` bytes.
    pub fn new(m: usize, cells: usize, heat: bool, k: usize, json: usize) -> Layout {
        let robots = HEADER;
        let counts = robots + pad4(PER_ROBOT * m);
        let heat_at = counts + pad4(RASTER_LAYERS * cells);
        let trips = heat_at + if heat { 8 * cells } else { 0 };
        let heat = heat_at;
        let inspect = trips + 4 * k;
        Layout {
            m,
            cells,
            robots,
            counts,
            heat,
            trips,
            inspect,
            len: inspect + json,
        }
    }
    /// Offset of listed robot `j`'s liveness.
    pub fn live(&self, j: usize) -> usize {
        self.robots + 4 * self.m + 40 * self.m + self.m + j
    }
    /// Offset of listed robot `j`'s id.
    pub fn id(&self, j: usize) -> usize {
        self.robots + 4 * j
    }
}

/// The per-frame scratch of the encoder (kept between frames: no allocation per frame).
#[derive(Default)]
pub struct FrameEncoder {
    /// One scan part per core (one for small swarms).
    parts: Vec<Scan>,
}

/// What one part of the robots adds to a frame: the robots in the padded rect, the raster's
/// counts and weights, the robot nearest to the pick.
#[derive(Default)]
struct Scan {
    sel: Vec<u32>,
    /// Robots in the padded rect (`sel` holds the first `lod + 1` of them).
    in_rect: usize,
    counts: Vec<u8>,
    heat: Vec<f32>,
    picked: Option<(f32, usize)>,
}

/// Where the robots of a frame go: the rect, its padding, the raster.
#[derive(Clone, Copy)]
struct Grid {
    rect: [f32; 4],
    pad: f32,
    everything: bool,
    rw: usize,
    rh: usize,
    heat: bool,
    pick: Option<[f32; 3]>,
    /// Robots listed one by one at most (more: the raster).
    lod: usize,
}

/// Robots from which on the scan runs on every core (the engine's threads wait between
/// steps, when the view encodes).
const PARALLEL_SCAN: usize = 20_000;

impl Scan {
    fn reset(&mut self, cells: usize, heat: bool) {
        self.sel.clear();
        self.in_rect = 0;
        self.counts.clear();
        self.counts.resize(RASTER_LAYERS * cells, 0);
        self.heat.clear();
        if heat {
            self.heat.resize(2 * cells, 0.0);
        }
        self.picked = None;
    }

    /// Robots `range` into this part.
    #[inline(always)]
    fn scan(
        &mut self,
        g: &Grid,
        range: std::ops::Range<usize>,
        robot: &impl Fn(usize) -> FrameRobot,
    ) {
        let [x0, y0, x1, y1] = g.rect;
        let (rw, rh, pad) = (g.rw, g.rh, g.pad);
        let cells = rw * rh;
        let (sx, sy) = (rw as f32 / (x1 - x0), rh as f32 / (y1 - y0));
        for i in range {
            let r = robot(i);
            if r.state == STATE_UNRELEASED {
                continue;
            }
            if let Some([px, py, pr]) = g.pick {
                let d = (r.x - px).hypot(r.y - py);
                if d <= pr && self.picked.is_none_or(|(b, _)| d < b) {
                    self.picked = Some((d, i));
                }
            }
            if g.everything
                || (r.x >= x0 - pad && r.x <= x1 + pad && r.y >= y0 - pad && r.y <= y1 + pad)
            {
                self.in_rect += 1;
                if self.sel.len() <= g.lod {
                    self.sel.push(i as u32);
                }
            }
            if cells == 0 || !(r.x >= x0 && r.x <= x1 && r.y >= y0 && r.y <= y1) {
                continue;
            }
            let cx = (((r.x - x0) * sx) as usize).min(rw - 1);
            let cy = (((y1 - r.y) * sy) as usize).min(rh - 1);
            let c = cy * rw + cx;
            let layer = match (r.live, r.state) {
                (LIVE_ALIVE, STATE_BEACON) => 0,
                (LIVE_ALIVE, STATE_F1) => 1,
                (LIVE_ALIVE, STATE_F2) => 2,
                (LIVE_ALIVE, _) => 3,
                _ => 4,
            };
            let k = layer * cells + c;
            self.counts[k] = self.counts[k].saturating_add(1);
            if layer == 0 && g.heat {
                self.heat[c] = self.heat[c].max(r.w[0]);
                self.heat[cells + c] = self.heat[cells + c].max(r.w[1]);
            }
        }
    }

    /// Add `other` (the robots after this part's) to this part.
    fn merge(&mut self, other: &Scan, lod: usize) {
        let room = (lod + 1).saturating_sub(self.sel.len());
        self.sel
            .extend_from_slice(&other.sel[..room.min(other.sel.len())]);
        self.in_rect += other.in_rect;
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a = a.saturating_add(*b);
        }
        for (a, b) in self.heat.iter_mut().zip(&other.heat) {
            *a = a.max(*b);
        }
        if let Some((d, i)) = other.picked {
            if self.picked.is_none_or(|(b, _)| d < b) {
                self.picked = Some((d, i));
            }
        }
    }
}

/// What goes into a frame besides the robots.
pub struct FrameParts<'a> {
    /// The header's figures.
    pub head: FrameHead,
    /// The page's request.
    pub req: &'a ViewRequest,
    /// The arena's half extents (m): the whole arena when the request names no rect.
    pub half: [f32; 2],
    /// The padding of the listed robots' rect (the radio range, m).
    pub pad: f32,
    /// Trip times to append.
    pub trips: &'a [f32],
}

impl FrameEncoder {
    /// Scan robots `0..n` into the first part (all cores for a large swarm).
    fn scan(&mut self, g: &Grid, n: usize, robot: &(impl Fn(usize) -> FrameRobot + Sync)) {
        use rayon::prelude::*;
        let cells = g.rw * g.rh;
        let threads = if n >= PARALLEL_SCAN {
            rayon::current_num_threads().max(1)
        } else {
            1
        };
        self.parts.resize_with(threads, Scan::default);
        let chunk = n.div_ceil(threads);
        self.parts.par_iter_mut().enumerate().for_each(|(t, part)| {
            part.reset(cells, g.heat);
            part.scan(g, (t * chunk).min(n)..((t + 1) * chunk).min(n), robot);
        });
        let (first, rest) = self.parts.split_at_mut(1);
        for p in rest.iter() {
            first[0].merge(p, g.lod);
        }
    }

    /// Encode a frame of `parts.head.n` robots (robot `i` given by `robot(i)`; unreleased
    /// ones are left out) into `buf`; `inspect(i)` is robot `i`'s JSON for the inspector.
    pub fn encode(
        &mut self,
        parts: &FrameParts<'_>,
        robot: impl Fn(usize) -> FrameRobot + Sync,
        inspect: impl Fn(usize) -> String,
        buf: &mut Vec<u8>,
    ) {
        let n = parts.head.n as usize;
        let req = parts.req;
        let [hx, hy] = parts.half;
        let rect = req.rect.unwrap_or([-hx, -hy, hx, hy]);
        let [rw, rh] = req.raster.map(usize::from);
        let grid = Grid {
            rect,
            pad: if req.rect.is_some() { parts.pad } else { 0.0 },
            everything: req.rect.is_none(),
            rw,
            rh,
            heat: req.heat,
            pick: req.pick,
            // with no raster every robot in the rect is listed
            lod: if rw * rh == 0 {
                usize::MAX - 1
            } else {
                req.lod as usize
            },
        };
        self.scan(&grid, n, &robot);
        let scan = &self.parts[0];
        let cells = rw * rh;
        let listed = cells == 0 || scan.in_rect <= req.lod as usize;
        let (m, cells) = if listed {
            (scan.sel.len(), 0)
        } else {
            (0, cells)
        };
        let (rw, rh) = if listed { (0, 0) } else { (rw, rh) };
        let heat = !listed && req.heat;
        let who = scan.picked.map(|(_, i)| i).or_else(|| {
            req.inspect
                .map(|i| i as usize)
                .filter(|&i| i < n && robot(i).state != STATE_UNRELEASED)
        });
        let json = who.map(&inspect).unwrap_or_default();
        let lay = Layout::new(m, cells, heat, parts.trips.len(), json.len());
        buf.clear();
        buf.resize(lay.len, 0);
        let mut head = parts.head;
        if heat {
            head.flags |= FLAG_HEAT;
        }
        write_head(&head, buf);
        buf[64..68].copy_from_slice(&(m as u32).to_le_bytes());
        buf[68..70].copy_from_slice(&(rw as u16).to_le_bytes());
        buf[70..72].copy_from_slice(&(rh as u16).to_le_bytes());
        for (k, v) in rect.iter().enumerate() {
            buf[72 + 4 * k..76 + 4 * k].copy_from_slice(&v.to_le_bytes());
        }
        buf[88..92].copy_from_slice(&(parts.trips.len() as u32).to_le_bytes());
        buf[92..96].copy_from_slice(&(json.len() as u32).to_le_bytes());
        if listed {
            write_robots(&lay, &scan.sel, &robot, buf);
        } else {
            buf[lay.counts..lay.counts + scan.counts.len()].copy_from_slice(&scan.counts);
            if heat {
                for (k, w) in scan.heat.iter().enumerate() {
                    let o = lay.heat + 4 * k;
                    buf[o..o + 4].copy_from_slice(&w.to_le_bytes());
                }
            }
        }
        for (k, t) in parts.trips.iter().enumerate() {
            let o = lay.trips + 4 * k;
            buf[o..o + 4].copy_from_slice(&t.to_le_bytes());
        }
        buf[lay.inspect..].copy_from_slice(json.as_bytes());
    }
}

/// The listed robots `sel` into their arrays of `buf`.
fn write_robots(lay: &Layout, sel: &[u32], robot: &impl Fn(usize) -> FrameRobot, buf: &mut [u8]) {
    let m = lay.m;
    let f = |arr: usize, j: usize| lay.robots + 4 * m + 4 * (arr * m + j);
    for (j, &i) in sel.iter().enumerate() {
        let r = robot(i as usize);
        buf[lay.id(j)..lay.id(j) + 4].copy_from_slice(&r.id.to_le_bytes());
        let vals = [
            r.x, r.y, r.heading, r.w[0], r.w[1], r.w_sum, r.v[0][0], r.v[0][1], r.v[1][0],
            r.v[1][1],
        ];
        for (arr, v) in vals.iter().enumerate() {
            let o = f(arr, j);
            buf[o..o + 4].copy_from_slice(&v.to_le_bytes());
        }
        buf[lay.live(j) - m] = r.state;
        buf[lay.live(j)] = r.live;
    }
}

fn write_head(head: &FrameHead, buf: &mut [u8]) {
    buf[0..4].copy_from_slice(&MAGIC.to_le_bytes());
    buf[4..8].copy_from_slice(&head.n.to_le_bytes());
    buf[8..16].copy_from_slice(&head.time_s.to_le_bytes());
    buf[16..24].copy_from_slice(&head.wall_s.to_le_bytes());
    let counts = [
        head.trips,
        head.beacons,
        head.foragers,
        head.dead,
        head.respawned,
        head.rejected,
        head.overflow,
        head.flags,
    ];
    for (k, c) in counts.iter().enumerate() {
        buf[24 + 4 * k..28 + 4 * k].copy_from_slice(&c.to_le_bytes());
    }
    buf[SPEED_OFFSET..SPEED_OFFSET + 8].copy_from_slice(&head.speed.to_le_bytes());
}

/// Encode a frame listing every robot `0..head.n` (`robot(i)`; unreleased ones left out),
/// nothing inspected, into `buf`.
pub fn encode(head: &FrameHead, robot: impl Fn(usize) -> FrameRobot + Sync, buf: &mut Vec<u8>) {
    let parts = FrameParts {
        head: *head,
        req: &ViewRequest::default(),
        half: [f32::MAX / 4.0; 2],
        pad: 0.0,
        trips: &[],
    };
    FrameEncoder::default().encode(&parts, robot, |_| String::new(), buf);
}

/// A decoded frame (tests and tools).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Frame {
    /// The header's figures.
    pub head: FrameHead,
    /// The listed robots.
    pub robots: Vec<FrameRobot>,
    /// Raster `[w, h]` (0: none).
    pub raster: [u16; 2],
    /// The raster's counts, layer by layer (at most 255).
    pub counts: Vec<u8>,
    /// The part of the arena covered.
    pub rect: [f32; 4],
    /// Trip times carried.
    pub trips: Vec<f32>,
    /// The inspected robot's JSON ("" when none).
    pub inspect: String,
}

/// Decode a frame; `None` for a malformed buffer.
pub fn decode(buf: &[u8]) -> Option<Frame> {
    let u32_at = |o: usize| Some(u32::from_le_bytes(buf.get(o..o + 4)?.try_into().ok()?));
    let u16_at = |o: usize| Some(u16::from_le_bytes(buf.get(o..o + 2)?.try_into().ok()?));
    let f32_at = |o: usize| Some(f32::from_le_bytes(buf.get(o..o + 4)?.try_into().ok()?));
    let f64_at = |o: usize| Some(f64::from_le_bytes(buf.get(o..o + 8)?.try_into().ok()?));
    if u32_at(0)? != MAGIC {
        return None;
    }
    let c = |k: usize| u32_at(24 + 4 * k);
    let head = FrameHead {
        n: u32_at(4)?,
        time_s: f64_at(8)?,
        wall_s: f64_at(16)?,
        trips: c(0)?,
        beacons: c(1)?,
        foragers: c(2)?,
        dead: c(3)?,
        respawned: c(4)?,
        rejected: c(5)?,
        overflow: c(6)?,
        flags: c(7)?,
        speed: f64_at(SPEED_OFFSET)?,
    };
    let m = u32_at(64)? as usize;
    let raster = [u16_at(68)?, u16_at(70)?];
    let cells = raster[0] as usize * raster[1] as usize;
    let (k, json) = (u32_at(88)? as usize, u32_at(92)? as usize);
    let lay = Layout::new(m, cells, head.flags & FLAG_HEAT != 0, k, json);
    if buf.len() != lay.len {
        return None;
    }
    let f = |arr: usize, j: usize| f32_at(lay.robots + 4 * m + 4 * (arr * m + j));
    let robots = (0..m)
        .map(|j| {
            Some(FrameRobot {
                id: u32_at(lay.id(j))?,
                x: f(0, j)?,
                y: f(1, j)?,
                heading: f(2, j)?,
                w: [f(3, j)?, f(4, j)?],
                w_sum: f(5, j)?,
                v: [[f(6, j)?, f(7, j)?], [f(8, j)?, f(9, j)?]],
                state: buf[lay.live(j) - m],
                live: buf[lay.live(j)],
            })
        })
        .collect::<Option<Vec<_>>>()?;
    Some(Frame {
        head,
        robots,
        raster,
        counts: buf[lay.counts..lay.counts + RASTER_LAYERS * cells].to_vec(),
        rect: [f32_at(72)?, f32_at(76)?, f32_at(80)?, f32_at(84)?],
        trips: (0..k)
            .map(|j| f32_at(lay.trips + 4 * j))
            .collect::<Option<_>>()?,
        inspect: String::from_utf8(buf[lay.inspect..].to_vec()).ok()?,
    })
}

/// The view's figures of the driver's current step (liveness from the run state); `extra`:
/// host counters the run state does not keep (the fleet's rejected uplinks).
pub fn head_of(ls: &Lockstep, extra: &Counters, wall_s: f64) -> FrameHead {
    let rs = &ls.rs;
    let n = rs.len();
    let (mut beacons, mut foragers) = (0u32, 0u32);
    let roles = rs.roles();
    for i in 0..n {
        match roles.alive_role(i) {
            Some(true) => beacons += 1,
            Some(false) => foragers += 1,
            None => {}
        }
    }
    let c = rs.counters;
    FrameHead {
        n: n as u32,
        time_s: ls.time(),
        wall_s,
        trips: rs.trips.len() as u32,
        beacons,
        foragers,
        dead: (c.dead_agents + extra.dead_agents) as u32,
        respawned: (c.respawned_agents + extra.respawned_agents) as u32,
        rejected: (c.rejected_messages + extra.rejected_messages) as u32,
        overflow: (c.downlink_overflow + extra.downlink_overflow) as u32,
        flags: 0,
        speed: 0.0,
    }
}

/// Robot `i` of the driver as the view draws it.
pub fn robot_of(ls: &Lockstep, i: usize) -> FrameRobot {
    robot_in(ls.rs.roles(), &*ls.world, i)
}

/// Robot `i` from the run state's agents and the world (both shareable across cores).
#[inline(always)]
fn robot_in(agents: Roles<'_, MAX_LEGS>, world: &dyn World, i: usize) -> FrameRobot {
    let s = agents.snapshot(i);
    let p = world.position(i);
    let live = agents.liveness(i);
    FrameRobot {
        id: i as u32,
        x: p.x as f32,
        y: p.y as f32,
        heading: s.heading as f32,
        w: [s.w[0] as f32, s.w[1] as f32],
        w_sum: swarm_controller::weight_sum(&s.w) as f32,
        v: [
            [s.v[0].x as f32, s.v[0].y as f32],
            [s.v[1].x as f32, s.v[1].y as f32],
        ],
        state: if live == Liveness::Unreleased {
            STATE_UNRELEASED
        } else {
            state_code(s.state)
        },
        live: live_code(live),
    }
}

/// The liveness code of a run state's liveness.
pub fn live_code(l: Liveness) -> u8 {
    match l {
        Liveness::Dead { .. } | Liveness::Stalled => LIVE_DEAD,
        Liveness::Paused { .. } => LIVE_PAUSED,
        Liveness::Alive | Liveness::Unreleased => LIVE_ALIVE,
    }
}

/// The inspector's JSON of robot `i` of the driver: id, state, liveness, pose, every leg's
/// ω and v, and what it heard in the last step (`null` where the driver keeps no record).
pub fn inspect_json(ls: &Lockstep, i: usize) -> String {
    let rs = &ls.rs;
    let s = rs.snapshot(i);
    let legs = rs.params.legs.clamp(1, s.w.len());
    let r = robot_of(ls, i);
    // the inspected robot: the next steps keep what it hears (the phases' scans keep no
    // one's unless asked)
    ls.watch_hearing(Some(i as u32));
    let heard = match ls.heard_last_step(i as u32) {
        Some(HeardLast::Forager { beacons }) => serde_json::json!({
            "beacons": beacons.len(),
            "from": beacons.iter().take(12).map(|(id, b)| serde_json::json!({
                "id": id,
                "w": b.w[..legs].iter().map(|w| round4(*w)).collect::<Vec<_>>(),
            })).collect::<Vec<_>>(),
        }),
        Some(HeardLast::Beacon { foragers, beacons }) => {
            let mut by_state = [0u32; 4];
            for m in &foragers {
                by_state[m.state.idx().min(3)] += 1;
            }
            serde_json::json!({
                "foragers": foragers.len(),
                "by_state": by_state[..legs].to_vec(),
                "beacons": beacons,
            })
        }
        None => serde_json::Value::Null,
    };
    let note = match (heard.is_null(), r.live) {
        (false, _) => "",
        (true, LIVE_ALIVE) if ls.keeps_hearing_of(i as u32) => "nothing: it was not on air",
        (true, LIVE_ALIVE) if ls.keeps_hearing() => "recorded from the next step on",
        (true, LIVE_ALIVE) => "not recorded (the realtime clock keeps no such record)",
        (true, l) => match l {
            LIVE_PAUSED => "nothing: it is paused",
            _ => "nothing: it is dead",
        },
    };
    serde_json::json!({
        "id": i,
        "state": state_label(r.state),
        "live": live_label(r.live),
        "x": round4(p64(r.x)),
        "y": round4(p64(r.y)),
        "heading": round4(s.heading),
        "w": s.w[..legs].iter().map(|w| round4(*w)).collect::<Vec<_>>(),
        "v": s.v[..legs].iter().map(|v| [round4(v.x), round4(v.y)]).collect::<Vec<_>>(),
        "heard": heard,
        "heard_note": note,
        "step": rs.step,
    })
    .to_string()
}

fn p64(x: f32) -> f64 {
    x as f64
}

/// `x` to 4 significant decimals (the inspector's text).
fn round4(x: f64) -> f64 {
    if x.is_finite() {
        (x * 1e4).round() / 1e4
    } else {
        0.0
    }
}

/// Encode the driver's current step for `req` into `buf`: the header (`extra` host
/// counters, `wall_s`, `flags`, `speed`), the robots or the raster, `trips` appended, the
/// inspected robot.
pub fn encode_lockstep(
    ls: &Lockstep,
    enc: &mut FrameEncoder,
    head: FrameHead,
    req: &ViewRequest,
    trips: &[f32],
    buf: &mut Vec<u8>,
) {
    let half = ls.world.geometry().half;
    let parts = FrameParts {
        head,
        req,
        half: [half.x as f32, half.y as f32],
        pad: ls.radio.range as f32,
        trips,
    };
    let (agents, world) = (ls.rs.roles(), &*ls.world);
    enc.encode(
        &parts,
        |i| robot_in(agents, world, i),
        |i| inspect_json(ls, i),
        buf,
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarm_controller::Foraging;

    #[test]
    fn every_leg_of_a_tour_has_its_own_state_code_in_frames_and_replays() {
        let codes: Vec<u8> = (0..4)
            .map(|j| state_code(State::Forager(Foraging::leg(j).unwrap())))
            .collect();
        assert_eq!(codes, [STATE_F1, STATE_F2, STATE_F3, STATE_F4]);
        for (label, code) in ["F1", "F2", "F3", "F4"].iter().zip(&codes) {
            assert_eq!(state_code_of_label(label), *code, "{label}");
            assert_eq!(state_label(*code), *label);
        }
        assert_eq!(state_code(State::Beacon), STATE_BEACON);
        assert_eq!(state_code_of_label("B"), STATE_BEACON);
        assert!(!codes.contains(&STATE_UNRELEASED));
    }

    fn head(n: u32) -> FrameHead {
        FrameHead {
            n,
            time_s: 12.5,
            wall_s: 0.25,
            trips: 7,
            beacons: 1,
            foragers: 2,
            dead: 1,
            respawned: 0,
            rejected: 4,
            overflow: 9,
            flags: FLAG_PAUSED,
            speed: 4.0,
        }
    }

    /// Robot `i` at (i, -i), a beacon every third.
    fn robot(i: usize) -> FrameRobot {
        FrameRobot {
            id: i as u32,
            x: i as f32,
            y: -(i as f32),
            heading: 0.5,
            w: [2.0 * i as f32, 1.0],
            w_sum: 2.0 * i as f32 + 1.0,
            v: [[1.0, 2.0], [3.0, i as f32]],
            state: [STATE_BEACON, STATE_F1, STATE_F2][i % 3],
            live: (i % 3) as u8,
        }
    }

    #[test]
    fn a_frame_decodes_to_what_was_encoded() {
        let mut buf = Vec::new();
        encode(&head(3), robot, &mut buf);
        assert_eq!(buf.len(), HEADER + (3 * PER_ROBOT).div_ceil(4) * 4);
        let f = decode(&buf).expect("a well-formed frame");
        assert_eq!(f.head, head(3));
        assert_eq!(f.robots, (0..3).map(robot).collect::<Vec<_>>());
        assert_eq!(f.raster, [0, 0]);
        assert!(decode(&buf[..buf.len() - 1]).is_none());
    }

    #[test]
    fn a_crowded_view_is_a_raster_of_the_shown_part_and_a_sparse_one_lists_its_robots() {
        let n = 1000;
        let req = ViewRequest {
            rect: Some([0.0, -100.0, 100.0, 0.0]),
            raster: [10, 10],
            lod: 50,
            inspect: Some(7),
            pick: None,
            heat: true,
        };
        let parts = FrameParts {
            head: head(n),
            req: &req,
            half: [1000.0, 1000.0],
            pad: 0.5,
            trips: &[1.5, 2.5],
        };
        let mut enc = FrameEncoder::default();
        let mut buf = Vec::new();
        enc.encode(&parts, robot, |i| format!("{{\"id\":{i}}}"), &mut buf);
        let f = decode(&buf).expect("a frame");
        assert_eq!(f.raster, [10, 10], "100 robots in view > lod 50: a raster");
        assert!(f.robots.is_empty());
        let cells = 100;
        let total: u32 = f.counts.iter().map(|&c| c as u32).sum();
        assert_eq!(total, 101, "robots 0..=100 are in the rect");
        // the top-left cell (x < 10) holds robots 0..=9, of which 0, 3, 6, 9 alive beacons
        assert_eq!(f.counts[0], 4, "alive beacons in the top-left cell");
        assert_eq!(f.trips, vec![1.5, 2.5]);
        assert_eq!(f.inspect, "{\"id\":7}");
        assert_eq!(f.counts.len(), RASTER_LAYERS * cells);
        // zoomed in: a few robots, listed with their ids, padded by the radio range
        let near = ViewRequest {
            rect: Some([10.0, -20.0, 20.0, -10.0]),
            ..req
        };
        let parts = FrameParts {
            req: &near,
            ..parts
        };
        enc.encode(&parts, robot, |_| String::new(), &mut buf);
        let f = decode(&buf).expect("a frame");
        assert_eq!(f.raster, [0, 0]);
        let ids: Vec<u32> = f.robots.iter().map(|r| r.id).collect();
        assert_eq!(ids, (10..=20).collect::<Vec<_>>());
        // a pick inspects the nearest robot within its radius
        let pick = ViewRequest {
            pick: Some([33.2, -33.1, 1.0]),
            ..near
        };
        let parts = FrameParts {
            req: &pick,
            ..parts
        };
        enc.encode(&parts, robot, |i| format!("{i}"), &mut buf);
        assert_eq!(decode(&buf).expect("a frame").inspect, "33");
    }

    #[test]
    fn a_request_survives_the_link_and_bad_ones_are_refused() {
        let req = ViewRequest {
            rect: Some([-1.0, -2.0, 3.0, 4.0]),
            raster: [200, 100],
            lod: 5000,
            inspect: Some(12),
            pick: Some([0.5, 0.25, 0.1]),
            heat: true,
        };
        assert_eq!(ViewRequest::from_bytes(&req.to_bytes()), Ok(req));
        let d = ViewRequest::default();
        assert_eq!(ViewRequest::from_bytes(&d.to_bytes()), Ok(d));
        for bad in [
            ViewRequest {
                rect: Some([1.0, 0.0, 0.0, 1.0]),
                ..d
            },
            ViewRequest {
                rect: Some([f32::INFINITY, 0.0, 1.0, 1.0]),
                ..d
            },
            ViewRequest {
                raster: [2000, 1],
                ..d
            },
            ViewRequest {
                pick: Some([0.0, 0.0, -1.0]),
                ..d
            },
        ] {
            assert!(bad.checked().is_err(), "{bad:?}");
        }
    }
}
