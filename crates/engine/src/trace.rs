//! Reading a run's `trace.csv` (written by `swarm_engine::output`): the one reader of `render`
//! and `view`. A row the engine cannot have written is refused with its row number: a
//! non-finite number, an agent the configuration does not have, a state outside the run's
//! legs, a position outside the arena, or a time before the previous row's.

/// Why a trace could not be read.
#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    /// The file could not be opened or a row could not be parsed.
    #[error("{what}: {source}")]
    Csv {
        /// The file (and row) concerned.
        what: String,
        /// The parser's error.
        source: csv::Error,
    },
    /// A row parsed but contradicts the run's configuration, or the trace is empty.
    #[error("{0}")]
    Invalid(String),
}

use crate::config::Config;
use std::path::Path;
use swarm_controller::Foraging;

/// One trace row (the columns `render` and `view` need; others are ignored).
#[derive(Clone, Debug, serde::Deserialize)]
pub struct Record {
    /// Simulated time of the snapshot (s).
    pub time_s: f64,
    /// The agent's id.
    pub agent: u32,
    /// `B`, or `F1` … `FK` for a run of K legs.
    pub state: String,
    /// x coordinate (m).
    pub x: f64,
    /// y coordinate (m).
    pub y: f64,
    /// Compass heading α (rad).
    pub heading: f64,
    /// A beacon's weight ω^{F1}.
    pub w_f1: f64,
    /// A beacon's weight ω^{F2}.
    pub w_f2: f64,
    /// x component of a beacon's guiding velocity v^{F1} (m/s).
    pub v_f1x: f64,
    /// y component of a beacon's guiding velocity v^{F1} (m/s).
    pub v_f1y: f64,
    /// x component of a beacon's guiding velocity v^{F2} (m/s).
    pub v_f2x: f64,
    /// y component of a beacon's guiding velocity v^{F2} (m/s).
    pub v_f2y: f64,
    /// Tours: the further legs' weights (absent with two regions).
    #[serde(default)]
    pub w_f3: f64,
    /// A beacon's weight ω^{F4} (tours of four legs; 0 otherwise).
    #[serde(default)]
    pub w_f4: f64,
}

impl Record {
    /// The beacon's summed weights over every leg (its dot size in `render`).
    pub fn weight_sum(&self) -> f64 {
        self.w_f1 + self.w_f2 + self.w_f3 + self.w_f4
    }

    /// Whether the row is a beacon's.
    pub fn is_beacon(&self) -> bool {
        self.state == "B"
    }

    /// Whether the agent had left the run (`dead`: crashed, or counted dead when it stopped
    /// answering); the other columns are its last known snapshot.
    pub fn is_dead(&self) -> bool {
        self.state == "dead"
    }

    /// Why this row cannot come from a run of `cfg`, if it cannot.
    fn fault(&self, cfg: &Config, previous_time: Option<f64>) -> Option<String> {
        let numbers = [
            ("time_s", self.time_s),
            ("x", self.x),
            ("y", self.y),
            ("heading", self.heading),
            ("w_f1", self.w_f1),
            ("w_f2", self.w_f2),
            ("w_f3", self.w_f3),
            ("w_f4", self.w_f4),
            ("v_f1x", self.v_f1x),
            ("v_f1y", self.v_f1y),
            ("v_f2x", self.v_f2x),
            ("v_f2y", self.v_f2y),
        ];
        if let Some((name, v)) = numbers.iter().find(|(_, v)| !v.is_finite()) {
            return Some(format!("`{name}` is {v}, not a finite number"));
        }
        if self.time_s < 0.0 {
            return Some(format!("`time_s` is {} (before the start)", self.time_s));
        }
        if let Some(t) = previous_time.filter(|&t| self.time_s < t) {
            return Some(format!(
                "`time_s` {} is before the previous row's {t} (rows are in time order)",
                self.time_s
            ));
        }
        if self.agent >= cfg.swarm.agents {
            return Some(format!(
                "agent {} but the configuration has {} agents",
                self.agent, cfg.swarm.agents
            ));
        }
        let legs = cfg.legs();
        let known = self.is_beacon()
            || self.is_dead()
            || Foraging::try_from(self.state.clone()).is_ok_and(|f| f.idx() < legs);
        if !known {
            return Some(format!(
                "state `{}` is neither B, dead nor a foraging state F1 … F{legs} of this run",
                self.state
            ));
        }
        // the world keeps every body inside the arena; a little slack for the last digit
        let [w, h] = cfg.world.size;
        let slack = 1e-6 * w.max(h);
        if self.x.abs() > 0.5 * w + slack || self.y.abs() > 0.5 * h + slack {
            return Some(format!(
                "position ({}, {}) is outside the {w} × {h} m arena",
                self.x, self.y
            ));
        }
        None
    }
}

/// Calls `f` with every row of the trace at `path`, in file order, after checking it against
/// the run's configuration `cfg`. An empty trace is refused.
pub fn for_each_record(
    path: &Path,
    cfg: &Config,
    mut f: impl FnMut(Record),
) -> Result<(), TraceError> {
    let mut rd = csv::Reader::from_path(path).map_err(|source| TraceError::Csv {
        what: format!("cannot read the trace {}", path.display()),
        source,
    })?;
    let mut previous_time = None;
    for (i, rec) in rd.deserialize::<Record>().enumerate() {
        let row = i + 2;
        let r: Record = rec.map_err(|source| TraceError::Csv {
            what: format!("{}: row {row}", path.display()),
            source,
        })?;
        if let Some(why) = r.fault(cfg, previous_time) {
            return Err(TraceError::Invalid(format!(
                "{}: row {row}: {why}",
                path.display()
            )));
        }
        previous_time = Some(r.time_s);
        f(r);
    }
    if previous_time.is_none() {
        return Err(TraceError::Invalid(format!(
            "{}: the trace has no rows",
            path.display()
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> Config {
        let p = crate::config::workspace_configs_dir().join("symmetric.toml");
        Config::load(&p, &[]).unwrap()
    }

    const HEADER: &str = "time_s,agent,state,x,y,heading,w_f1,w_f2,v_f1x,v_f1y,v_f2x,v_f2y\n";
    const GOOD: &str = "0.5,3,F2,-1,0.25,1.5,0.1,0.2,0,1,1,0\n";

    /// Reads `HEADER` + `rows` from a scratch file: Ok(rows read) or the error text.
    fn read(name: &str, rows: &str) -> Result<usize, String> {
        // a folder per call: the tests run in parallel and each removes its folder
        let dir = std::env::temp_dir().join(format!("trace-test-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(format!("{name}.csv"));
        std::fs::write(&p, format!("{HEADER}{rows}")).unwrap();
        let mut n = 0;
        let r = for_each_record(&p, &cfg(), |_| n += 1);
        let _ = std::fs::remove_file(&p);
        let _ = std::fs::remove_dir(&dir);
        r.map(|()| n).map_err(|e| format!("{e:#}"))
    }

    #[test]
    fn a_trace_the_engine_could_write_is_read_row_by_row() {
        assert_eq!(read("good", &format!("{GOOD}{GOOD}")), Ok(2));
        assert_eq!(read("beacon", "0,0,B,1.5,-1.25,0,0,0,0,0,0,0\n"), Ok(1));
    }

    #[test]
    fn rows_the_engine_cannot_write_are_refused_with_their_row_number() {
        let cases = [
            (
                "nan",
                "0.5,3,F2,NaN,0.25,1.5,0.1,0.2,0,1,1,0\n",
                "`x` is NaN",
            ),
            (
                "inf",
                "inf,3,F2,-1,0.25,1.5,0.1,0.2,0,1,1,0\n",
                "`time_s` is inf",
            ),
            (
                "negative",
                "-5,3,F2,-1,0.25,1.5,0.1,0.2,0,1,1,0\n",
                "before the start",
            ),
            (
                "agent",
                "0.5,101,F2,-1,0.25,1.5,0.1,0.2,0,1,1,0\n",
                "agent 101",
            ),
            (
                "state",
                "0.5,3,Q,-1,0.25,1.5,0.1,0.2,0,1,1,0\n",
                "state `Q`",
            ),
            (
                "leg",
                "0.5,3,F3,-1,0.25,1.5,0.1,0.2,0,1,1,0\n",
                "state `F3`",
            ),
            (
                "far",
                "0.5,3,F2,1e300,0.25,1.5,0.1,0.2,0,1,1,0\n",
                "outside the 3",
            ),
        ];
        for (name, row, needle) in cases {
            let e = read(name, &format!("{GOOD}{row}")).unwrap_err();
            assert!(e.contains("row 3") && e.contains(needle), "{name}: {e}");
        }
        let back = read(
            "order",
            &format!("{GOOD}0.25,3,F2,-1,0.25,1.5,0.1,0.2,0,1,1,0\n"),
        );
        assert!(back.unwrap_err().contains("time order"));
        assert!(read("empty", "").unwrap_err().contains("no rows"));
    }
}
