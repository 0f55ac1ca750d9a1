//! `orchestrator view RUN_DIR`: replay a finished run's `trace.csv` (+ `config.toml`, and
//! `trips.csv` for the trip counter) in the browser, with a time slider, play/pause and
//! speed.

use super::{Hub, Mode, Pacing};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use swarm_engine::config::Config;
use swarm_engine::view_frame::{
    live_label, state_code_of_label, state_label, FrameEncoder, FrameHead, FrameParts, FrameRobot,
    ViewRequest, LIVE_ALIVE, LIVE_DEAD, STATE_BEACON, STATE_F1, STATE_F2, STATE_F3, STATE_F4,
    STATE_UNRELEASED,
};

/// The arguments of `orchestrator view`.
#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// A run directory holding trace.csv and config.toml (`sim --out DIR --trace-every K`).
    pub run: PathBuf,
    /// Serve the page on this address (port 0: any free port); the URL is printed on stderr.
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:8080")]
    pub view: String,
    /// Allow a non-loopback --view address.
    #[arg(long)]
    pub view_public: bool,
}

#[derive(serde::Deserialize)]
struct TripRow {
    time_s: f64,
}

/// A replay's snapshots: each one's figures and robots (in id order), and the encoder of
/// the frames the page asks for.
pub struct Snapshots {
    /// Snapshot times (s).
    pub times: Vec<f64>,
    heads: Vec<FrameHead>,
    robots: Vec<Vec<FrameRobot>>,
    /// Robot `i`'s ω of every leg in each snapshot (the inspector).
    weights: Vec<Vec<[f32; 4]>>,
    half: [f32; 2],
    pad: f32,
    legs: usize,
    enc: Mutex<FrameEncoder>,
}

impl Snapshots {
    /// Snapshot `i` for `req` (`None`: no such snapshot).
    pub fn frame(&self, i: usize, req: &ViewRequest) -> Option<Vec<u8>> {
        let (head, robots, weights) = (self.heads.get(i)?, &self.robots[i], &self.weights[i]);
        let parts = FrameParts {
            head: *head,
            req,
            half: self.half,
            pad: self.pad,
            trips: &[],
        };
        let mut buf = Vec::new();
        let inspect = |k: usize| {
            let r = robots[k];
            serde_json::json!({
                "id": k,
                "state": state_label(r.state),
                "live": live_label(r.live),
                "x": r.x, "y": r.y, "heading": r.heading,
                "w": weights[k][..self.legs].to_vec(),
                "v": r.v.to_vec(),
                // the trace keeps no radio record
                "heard": serde_json::Value::Null,
                "heard_note": "not recorded (the trace keeps no radio record)",
                "source": "trace",
            })
            .to_string()
        };
        self.enc.lock().unwrap_or_else(|e| e.into_inner()).encode(
            &parts,
            |k| robots[k],
            inspect,
            &mut buf,
        );
        Some(buf)
    }
}

/// Read every snapshot of `trace` (robots `0..n`; absent ones unreleased); `trip_times`
/// sorted.
fn frames_of(trace: &Path, cfg: &Config, trip_times: &[f64]) -> Result<Snapshots> {
    let n = cfg.swarm.agents as usize;
    let half = cfg.geometry().half;
    let mut out = Snapshots {
        times: Vec::new(),
        heads: Vec::new(),
        robots: Vec::new(),
        weights: Vec::new(),
        half: [half.x as f32, half.y as f32],
        pad: cfg.radio.range as f32,
        legs: cfg.controller.legs.clamp(1, 4),
        enc: Mutex::new(FrameEncoder::default()),
    };
    let mut cur: Vec<FrameRobot> = Vec::new();
    let mut w: Vec<[f32; 4]> = Vec::new();
    let mut t_cur: Option<f64> = None;
    let flush = |t: f64, cur: &mut Vec<FrameRobot>, w: &mut Vec<[f32; 4]>, out: &mut Snapshots| {
        let count = |s: u8| {
            cur.iter()
                .filter(|r| r.state == s && r.live == LIVE_ALIVE)
                .count() as u32
        };
        out.heads.push(FrameHead {
            n: n as u32,
            time_s: t,
            trips: trip_times.partition_point(|&x| x <= t) as u32,
            beacons: count(STATE_BEACON),
            foragers: count(STATE_F1) + count(STATE_F2) + count(STATE_F3) + count(STATE_F4),
            dead: cur.iter().filter(|r| r.live == LIVE_DEAD).count() as u32,
            ..FrameHead::default()
        });
        out.times.push(t);
        out.robots.push(std::mem::take(cur));
        out.weights.push(std::mem::take(w));
    };
    let blank = |i: usize| FrameRobot {
        id: i as u32,
        state: STATE_UNRELEASED,
        ..FrameRobot::default()
    };
    // each row is checked against the configuration (agent ids below n among others)
    swarm_engine::trace::for_each_record(trace, cfg, |r| {
        if t_cur.is_none_or(|t| (t - r.time_s).abs() > 1e-9) {
            if let Some(t) = t_cur {
                flush(t, &mut cur, &mut w, &mut out);
            }
            t_cur = Some(r.time_s);
            cur = (0..n).map(blank).collect();
            w = vec![[0.0; 4]; n];
        }
        let i = r.agent as usize;
        cur[i] = FrameRobot {
            id: r.agent,
            x: r.x as f32,
            y: r.y as f32,
            heading: r.heading as f32,
            w: [r.w_f1 as f32, r.w_f2 as f32],
            w_sum: r.weight_sum() as f32,
            v: [
                [r.v_f1x as f32, r.v_f1y as f32],
                [r.v_f2x as f32, r.v_f2y as f32],
            ],
            state: state_code_of_label(&r.state),
            live: if r.is_dead() { LIVE_DEAD } else { LIVE_ALIVE },
        };
        w[i] = [r.w_f1, r.w_f2, r.w_f3, r.w_f4].map(|x| x as f32);
    })?;
    if let Some(t) = t_cur {
        flush(t, &mut cur, &mut w, &mut out);
    }
    Ok(out)
}

/// Serve the replay of the run folder `args.run` until interrupted.
pub fn run(args: ReplayArgs) -> Result<()> {
    let dir = &args.run;
    let trace = dir.join("trace.csv");
    if !trace.exists() {
        bail!(
            "{}: no trace; run `orchestrator sim CONFIG --out DIR --trace-every K` first",
            trace.display()
        );
    }
    let cfg_path = dir.join("config.toml");
    let cfg = Config::load(&cfg_path, &[]).context("the run's configuration")?;
    let mut trip_times: Vec<f64> = Vec::new();
    let trips = dir.join("trips.csv");
    if trips.exists() {
        let mut rd = csv::Reader::from_path(&trips)
            .with_context(|| format!("cannot read {}", trips.display()))?;
        for (k, rec) in rd.deserialize::<TripRow>().enumerate() {
            trip_times.push(
                rec.with_context(|| format!("{}: row {}", trips.display(), k + 2))?
                    .time_s,
            );
        }
        trip_times.sort_by(f64::total_cmp);
    }
    let snaps = frames_of(&trace, &cfg, &trip_times)?;
    if snaps.times.is_empty() {
        bail!("{}: the trace has no snapshot", trace.display());
    }
    let times = snaps.times.clone();
    let mut hub = Hub::new(&cfg, Mode::Replay, Pacing::Max, 30.0, None)?;
    let mut world: serde_json::Value =
        serde_json::from_str(hub.world_json()).context("the world description")?;
    world["snapshots"] = serde_json::json!(times);
    hub.world_json = world.to_string();
    hub.replay = Some(snaps);
    hub.add_trips(&trip_times.iter().map(|&t| t as f32).collect::<Vec<_>>());
    let addr = super::parse_addr(&super::ViewArgs {
        view: Some(args.view.clone()),
        view_public: args.view_public,
        ..super::ViewArgs::default()
    })?
    .context("--view address")?;
    let hub = Arc::new(hub);
    super::serve(&hub, addr)?;
    eprintln!(
        "replaying {} snapshots ({} s to {} s); Ctrl-C to stop",
        times.len(),
        times[0],
        times[times.len() - 1]
    );
    loop {
        std::thread::park();
    }
}
