//! The files a run writes (documented in docs/guide/engine.md and docs/guide/fleet.md):
//! `summary.json`, `trips.csv`, `trace.csv`, and `runs.csv` for several runs.

use crate::run_state::TraceSink;
use crate::run_state::{TraceRow, TripRecord};
use crate::sim::Summary;
use std::fmt::Write as _;
use std::io;
use std::path::Path;
use swarm_controller::MAX_LEGS;

/// `agent,time_s,from,to`, one row per completed trip.
pub fn trips_csv(trips: &[TripRecord]) -> String {
    let mut s = String::from("agent,time_s,from,to\n");
    for t in trips {
        let _ = writeln!(
            s,
            "{},{},{},{}",
            t.agent,
            t.time_s,
            t.from.name(),
            t.to.name()
        );
    }
    s
}

/// The header line of `trace.csv` with the thesis's two regions.
pub const TRACE_HEADER: &str = "time_s,agent,state,x,y,heading,w_f1,w_f2,v_f1x,v_f1y,v_f2x,v_f2y\n";

/// The header line of `trace.csv` for a run of `legs` legs: [`TRACE_HEADER`], and on a tour
/// (legs > 2) the further legs' memories after it (`w_f3,v_f3x,v_f3y`, …), so the first twelve
/// columns mean the same in every trace.
pub fn trace_header(legs: usize) -> String {
    let mut h = TRACE_HEADER.trim_end().to_string();
    for j in 3..=legs.min(MAX_LEGS) {
        let _ = write!(h, ",w_f{j},v_f{j}x,v_f{j}y");
    }
    h.push('\n');
    h
}

/// `time_s,agent,state,x,y,heading,w_f1,w_f2,v_f1x,v_f1y,v_f2x,v_f2y` (and on a tour of
/// `legs` > 2 legs the further legs' `w_fj,v_fjx,v_fjy`).
pub fn trace_csv(rows: &[TraceRow], legs: usize) -> String {
    let mut s = trace_header(legs);
    trace_rows(&mut s, rows, legs);
    s
}

/// Streams trace rows into a `trace.csv` as they are recorded (a [`TraceSink`] for
/// [`crate::sim::run_with`] and the world-server): memory stays bounded whatever the
/// duration. The file is the same as [`trace_csv`] of all rows. The first write error is
/// kept and returned by [`TraceSink::finish`] (later rows are not written).
pub struct TraceWriter {
    out: io::BufWriter<std::fs::File>,
    buf: String,
    legs: usize,
    error: Option<io::Error>,
}

impl TraceWriter {
    /// Create (truncate) `path` and write the header line for a run of `legs` legs.
    pub fn create(path: &Path, legs: usize) -> io::Result<TraceWriter> {
        let mut out = io::BufWriter::new(std::fs::File::create(path)?);
        io::Write::write_all(&mut out, trace_header(legs).as_bytes())?;
        Ok(TraceWriter {
            out,
            buf: String::new(),
            legs,
            error: None,
        })
    }
}

impl TraceSink for TraceWriter {
    fn rows(&mut self, rows: &[TraceRow]) {
        if self.error.is_some() {
            return;
        }
        self.buf.clear();
        trace_rows(&mut self.buf, rows, self.legs);
        if let Err(e) = io::Write::write_all(&mut self.out, self.buf.as_bytes()) {
            tracing::error!(error = %e, "writing trace rows failed");
            self.error = Some(e);
        }
    }

    fn finish(&mut self) -> io::Result<()> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        io::Write::flush(&mut self.out)
    }
}

impl Drop for TraceWriter {
    fn drop(&mut self) {
        let _ = io::Write::flush(&mut self.out);
    }
}

fn trace_rows(s: &mut String, rows: &[TraceRow], legs: usize) {
    for r in rows {
        let n = &r.snap;
        let _ = write!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            r.time_s,
            r.agent,
            if r.dead { "dead" } else { n.state.name() },
            r.pos.x,
            r.pos.y,
            n.heading,
            n.w[0],
            n.w[1],
            n.v[0].x,
            n.v[0].y,
            n.v[1].x,
            n.v[1].y
        );
        // on a tour, the further legs' memories after the twelve columns
        for j in 2..legs.min(MAX_LEGS) {
            let _ = write!(s, ",{},{},{}", n.w[j], n.v[j].x, n.v[j].y);
        }
        s.push('\n');
    }
}

fn opt(x: Option<f64>) -> String {
    x.map(|v| v.to_string()).unwrap_or_default()
}

/// The columns of `runs.csv`: one row per run.
pub const RUNS_HEADER: &str = "seed,agents,duration_s,trips,trips_in_window,first_food_time_s,convergence_time_s,nav_delay_all_s,nav_delay_foragers_s,beacons_final,entropy_final,lower_bound_s,missed_deadlines,buffer_dropped";

/// One `runs.csv` row (empty fields where undefined).
pub fn runs_row(s: &Summary) -> String {
    format!(
        "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
        s.seed,
        s.agents,
        s.duration_s,
        s.trips,
        s.trips_in_window,
        opt(s.first_food_time_s),
        opt(s.convergence_time_s),
        opt(s.nav_delay_all_s),
        opt(s.nav_delay_foragers_s),
        s.beacons_final,
        opt(s.entropy_final),
        opt(s.lower_bound_s),
        s.counters.missed_deadlines,
        s.counters.buffer_dropped
    )
}

/// `summary.json`: a JSON array with one object per run.
pub fn summary_json(runs: &[Summary]) -> String {
    serde_json::to_string_pretty(runs).unwrap_or_else(|_| "[]".into())
}

/// Write the files of a run (or of several runs: trips/trace of the first only are not
/// merged; each run `r` gets `trips-<seed>.csv` when `runs.len() > 1`).
pub fn write_run_files(
    dir: &Path,
    summaries: &[Summary],
    trips: &[&[TripRecord]],
    traces: &[&[TraceRow]],
    legs: usize,
) -> io::Result<()> {
    std::fs::create_dir_all(dir)?;
    std::fs::write(dir.join("summary.json"), summary_json(summaries))?;
    if summaries.len() == 1 {
        std::fs::write(dir.join("trips.csv"), trips_csv(trips[0]))?;
        if !traces[0].is_empty() {
            std::fs::write(dir.join("trace.csv"), trace_csv(traces[0], legs))?;
        }
    } else {
        let mut runs = String::from(RUNS_HEADER);
        runs.push('\n');
        for (i, s) in summaries.iter().enumerate() {
            runs.push_str(&runs_row(s));
            runs.push('\n');
            std::fs::write(
                dir.join(format!("trips-{}.csv", s.seed)),
                trips_csv(trips[i]),
            )?;
            if !traces[i].is_empty() {
                std::fs::write(
                    dir.join(format!("trace-{}.csv", s.seed)),
                    trace_csv(traces[i], legs),
                )?;
            }
        }
        std::fs::write(dir.join("runs.csv"), runs)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_streamed_trace_is_the_same_file_as_one_written_at_the_end() {
        let cfg = crate::config::Config::load(
            &crate::config::workspace_configs_dir().join("symmetric.toml"),
            &["swarm.agents=20".into(), "run.duration=20".into()],
        )
        .unwrap();
        let kept = crate::sim::run(&cfg, 3, |_| {});
        let path = std::env::temp_dir().join(format!("trace-stream-{}.csv", std::process::id()));
        let w = TraceWriter::create(&path, cfg.controller.legs).unwrap();
        let streamed = crate::sim::run_with(&cfg, 3, Some(Box::new(w)), |_| {}).unwrap();
        assert!(streamed.trace.is_empty(), "nothing kept in memory");
        let text = std::fs::read_to_string(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        assert_eq!(text, trace_csv(&kept.trace, cfg.controller.legs));
    }

    #[test]
    fn a_streamed_trace_is_on_disk_while_the_run_goes() {
        // 20 agents, a snapshot every step: ~2 kB per step, far more than the writer's
        // buffer by the middle of the run
        let cfg = crate::config::Config::load(
            &crate::config::workspace_configs_dir().join("symmetric.toml"),
            &["swarm.agents=20".into(), "run.duration=40".into()],
        )
        .unwrap();
        let kept = crate::sim::run(&cfg, 1, |_| {});
        let full = trace_csv(&kept.trace, cfg.controller.legs);
        let path = std::env::temp_dir().join(format!("trace-live-{}.csv", std::process::id()));
        let w = TraceWriter::create(&path, cfg.controller.legs).unwrap();
        let mut mid = 0;
        crate::sim::run_with(&cfg, 1, Some(Box::new(w)), |k| {
            if k == 20 {
                mid = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
            }
        })
        .unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        assert_eq!(text, full);
        assert!(
            mid as usize > full.len() / 4 && (mid as usize) < full.len(),
            "{mid} of {} bytes on disk at half time",
            full.len()
        );
    }
}
