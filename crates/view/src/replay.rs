//! `orchestrator view RUN_DIR`: replay a finished run's `trace.csv` (+ `config.toml`, and
//! `trips.csv` for the trip counter) in the browser, with a time slider, play/pause and
//! speed.

use super::{Hub, Mode, Pacing};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use swarm_engine::config::Config;
use swarm_engine::view_frame::{
    encode, state_code_of_label, FrameHead, FrameRobot, LIVE_ALIVE, LIVE_DEAD, STATE_BEACON,
    STATE_F1, STATE_F2, STATE_F3, STATE_F4, STATE_UNRELEASED,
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

/// Encode every snapshot of `trace` (robots `0..n`; absent ones unreleased); `trip_times`
/// sorted. Returns the snapshot times and frames.
/// Snapshot times and their encoded frames.
type Snapshots = (Vec<f64>, Vec<axum::body::Bytes>);

fn frames_of(trace: &Path, cfg: &Config, trip_times: &[f64]) -> Result<Snapshots> {
    let n = cfg.swarm.agents as usize;
    let mut times = Vec::new();
    let mut frames = Vec::new();
    let mut cur: Vec<FrameRobot> = Vec::new();
    let mut t_cur: Option<f64> = None;
    let flush = |t: f64, cur: &[FrameRobot], times: &mut Vec<f64>, frames: &mut Vec<_>| {
        let count = |s: u8| {
            cur.iter()
                .filter(|r| r.state == s && r.live == LIVE_ALIVE)
                .count() as u32
        };
        let head = FrameHead {
            n: n as u32,
            time_s: t,
            trips: trip_times.partition_point(|&x| x <= t) as u32,
            beacons: count(STATE_BEACON),
            foragers: count(STATE_F1) + count(STATE_F2) + count(STATE_F3) + count(STATE_F4),
            ..FrameHead::default()
        };
        let mut buf = Vec::new();
        encode(&head, |i| cur[i], &mut buf);
        times.push(t);
        frames.push(axum::body::Bytes::from(buf));
    };
    let blank = FrameRobot {
        state: STATE_UNRELEASED,
        ..FrameRobot::default()
    };
    // each row is checked against the configuration (agent ids below n among others)
    swarm_engine::trace::for_each_record(trace, cfg, |r| {
        if t_cur.is_none_or(|t| (t - r.time_s).abs() > 1e-9) {
            if let Some(t) = t_cur {
                flush(t, &cur, &mut times, &mut frames);
            }
            t_cur = Some(r.time_s);
            cur = vec![blank; n];
        }
        cur[r.agent as usize] = FrameRobot {
            x: r.x as f32,
            y: r.y as f32,
            heading: r.heading as f32,
            w: r.weight_sum() as f32,
            v: [
                [r.v_f1x as f32, r.v_f1y as f32],
                [r.v_f2x as f32, r.v_f2y as f32],
            ],
            state: state_code_of_label(&r.state),
            live: if r.is_dead() { LIVE_DEAD } else { LIVE_ALIVE },
        };
    })?;
    if let Some(t) = t_cur {
        flush(t, &cur, &mut times, &mut frames);
    }
    Ok((times, frames))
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
    let (times, frames) = frames_of(&trace, &cfg, &trip_times)?;
    let mut hub = Hub::new(&cfg, Mode::Replay, Pacing::Max, 30.0, None)?;
    let mut world: serde_json::Value =
        serde_json::from_str(hub.world_json()).context("the world description")?;
    world["snapshots"] = serde_json::json!(times);
    hub.world_json = world.to_string();
    hub.replay = frames;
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
