//! `foraging_swarm._native`: the Python bindings' native module. Every function wraps the
//! workspace's libraries — configurations and their validation (`swarm_engine::config`),
//! the engine's runs (`swarm_engine::sim`), the output files (`swarm_engine::output`),
//! studies (`swarm_experiments::sweep`) and the robot process loop (`swarm_fleet::robot`) —
//! and holds no rule of its own. The Python package (`python/foraging_swarm/`) gives them
//! their user-facing shape; docs/guide/python.md is the guide.

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyBytes;
use rayon::prelude::*;
use std::path::PathBuf;
use swarm_engine::config::{shorthand_sets, Config, ConfigError};
use swarm_engine::output;
use swarm_engine::sim::{self as engine, RunOutput};

mod robot;
mod tables;

/// A configuration error as the Python `foraging_swarm.ConfigError` (a `ValueError` with
/// `file`, `key` and `rule`).
fn config_error(py: Python<'_>, e: &ConfigError) -> PyErr {
    let made = py
        .import("foraging_swarm._errors")
        .and_then(|m| m.getattr("ConfigError"))
        .and_then(|c| c.call1((e.file.clone(), e.key.clone(), e.rule.clone())));
    match made {
        Ok(obj) => PyErr::from_value(obj),
        Err(err) => err,
    }
}

/// An error of the libraries as a Python exception: a configuration error as `ConfigError`,
/// anything else as `RuntimeError` with the whole chain of causes.
fn lib_error(py: Python<'_>, e: anyhow::Error) -> PyErr {
    match e.chain().find_map(|c| c.downcast_ref::<ConfigError>()) {
        Some(c) => config_error(py, c),
        None => PyRuntimeError::new_err(format!("{e:#}")),
    }
}

/// A validated run configuration (`foraging_swarm.Config` wraps it).
#[pyclass(name = "Config", module = "foraging_swarm._native", frozen)]
pub struct PyConfig {
    cfg: Config,
    /// The name errors give as the file.
    name: String,
}

#[pymethods]
impl PyConfig {
    /// Load a TOML file, apply `sets` (`dotted.key=value`, as `--set`) and the shorthand
    /// overrides (as `--controller`, `--seed`, `--agents`, `--duration`), and validate.
    #[staticmethod]
    #[pyo3(signature = (path, sets, controller=None, seed=None, agents=None, duration=None))]
    fn load(
        py: Python<'_>,
        path: PathBuf,
        sets: Vec<String>,
        controller: Option<String>,
        seed: Option<u64>,
        agents: Option<u32>,
        duration: Option<f64>,
    ) -> PyResult<PyConfig> {
        let sets = shorthand_sets(controller.as_deref(), seed, agents, duration, &sets);
        let cfg = Config::load(&path, &sets).map_err(|e| config_error(py, &e))?;
        Ok(PyConfig {
            cfg,
            name: path.display().to_string(),
        })
    }

    /// Parse TOML `text` (named `name` in errors), then as [`PyConfig::load`].
    #[staticmethod]
    #[pyo3(signature = (text, name, sets, controller=None, seed=None, agents=None, duration=None))]
    #[allow(clippy::too_many_arguments)]
    fn parse(
        py: Python<'_>,
        text: &str,
        name: String,
        sets: Vec<String>,
        controller: Option<String>,
        seed: Option<u64>,
        agents: Option<u32>,
        duration: Option<f64>,
    ) -> PyResult<PyConfig> {
        let sets = shorthand_sets(controller.as_deref(), seed, agents, duration, &sets);
        let cfg = Config::from_toml_str(text, &name, &sets).map_err(|e| config_error(py, &e))?;
        Ok(PyConfig { cfg, name })
    }

    /// A table given as JSON text (a Python dict through `json.dumps`) as TOML text, for
    /// [`PyConfig::parse`]. A key whose value is null (None) is left out (its default); a null
    /// in a list is a `ConfigError` naming the key.
    #[staticmethod]
    fn json_to_toml(py: Python<'_>, json: &str, name: &str) -> PyResult<String> {
        let value: serde_json::Value = serde_json::from_str(json)
            .map_err(|e| PyValueError::new_err(format!("{name}: not a table: {e}")))?;
        let table: toml::Table = serde_path_to_toml(&value, "").map_err(|(key, rule)| {
            config_error(
                py,
                &ConfigError {
                    file: name.to_string(),
                    key,
                    rule,
                },
            )
        })?;
        toml::to_string(&table).map_err(|e| PyValueError::new_err(format!("{name}: {e}")))
    }

    /// The same configuration with `sets` applied on top (and validated again).
    fn with_sets(&self, py: Python<'_>, sets: Vec<String>) -> PyResult<PyConfig> {
        let text = self.toml()?;
        let cfg =
            Config::from_toml_str(&text, &self.name, &sets).map_err(|e| config_error(py, &e))?;
        Ok(PyConfig {
            cfg,
            name: self.name.clone(),
        })
    }

    /// The configuration as TOML text (every key, as `orchestrator run` hands it on).
    fn toml(&self) -> PyResult<String> {
        toml::to_string(&self.cfg).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// The configuration as JSON text (`Config.to_dict` parses it).
    fn json(&self) -> PyResult<String> {
        serde_json::to_string(&self.cfg).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// The random-swarm baseline of this configuration (5.2.1: ε = 1, no beacons).
    fn random_baseline(&self) -> PyConfig {
        PyConfig {
            cfg: engine::random_baseline(&self.cfg),
            name: self.name.clone(),
        }
    }

    /// The name errors give as the file.
    #[getter]
    fn name(&self) -> String {
        self.name.clone()
    }

    /// Control steps of a run.
    #[getter]
    fn steps(&self) -> u64 {
        self.cfg.steps()
    }
}

/// A JSON value as a TOML table (the root) or value; an error names the dotted key.
fn serde_path_to_toml(v: &serde_json::Value, key: &str) -> Result<toml::Table, (String, String)> {
    match json_to_toml_value(v, key)? {
        toml::Value::Table(t) => Ok(t),
        _ => Err((
            "-".into(),
            "a configuration must be a table (a dict)".into(),
        )),
    }
}

fn json_to_toml_value(v: &serde_json::Value, key: &str) -> Result<toml::Value, (String, String)> {
    use serde_json::Value as J;
    let sub = |k: &str| {
        if key.is_empty() {
            k.to_string()
        } else {
            format!("{key}.{k}")
        }
    };
    Ok(match v {
        J::Null => {
            return Err((
                if key.is_empty() {
                    "-".into()
                } else {
                    key.into()
                },
                "None has no TOML form inside a list".into(),
            ))
        }
        J::Bool(b) => toml::Value::Boolean(*b),
        J::Number(n) => match n.as_i64() {
            Some(i) => toml::Value::Integer(i),
            None => toml::Value::Float(n.as_f64().unwrap_or(f64::NAN)),
        },
        J::String(s) => toml::Value::String(s.clone()),
        J::Array(a) => toml::Value::Array(
            a.iter()
                .map(|x| json_to_toml_value(x, key))
                .collect::<Result<_, _>>()?,
        ),
        // a key set to None is left out: its default (as `Config.to_dict` writes an absent
        // optional key)
        J::Object(o) => toml::Value::Table(
            o.iter()
                .filter(|(_, x)| !x.is_null())
                .map(|(k, x)| {
                    Ok::<_, (String, String)>((k.clone(), json_to_toml_value(x, &sub(k))?))
                })
                .collect::<Result<_, _>>()?,
        ),
    })
}

/// One finished engine run.
#[pyclass(name = "Run", module = "foraging_swarm._native", frozen)]
pub struct PyRun {
    out: RunOutput,
    legs: usize,
}

#[pymethods]
impl PyRun {
    /// The run's summary as JSON text (one object of `summary.json`).
    fn summary_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.out.summary).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// `trips.csv` as columns.
    fn trips<'py>(&self, py: Python<'py>) -> PyResult<Vec<tables::Column<'py>>> {
        tables::trips(py, &self.out.trips)
    }

    /// `trace.csv` as columns (empty without `trace_every`).
    fn trace<'py>(&self, py: Python<'py>) -> PyResult<Vec<tables::Column<'py>>> {
        tables::trace(py, &self.out.trace, self.legs)
    }

    /// The run seed.
    #[getter]
    fn seed(&self) -> u64 {
        self.out.summary.seed
    }
}

/// The most runs one batch may ask for (as `orchestrator sim --runs`).
const MAX_RUNS: u32 = 10_000;

/// Run `config` for `runs` seeds (run.seed, run.seed + 1, …) on the in-process engine, in
/// parallel on `jobs` threads (default: every core), with the GIL released: the batch of
/// `orchestrator sim --runs`.
#[pyfunction]
#[pyo3(signature = (config, runs=1, jobs=None, trace_every=0))]
fn sim(
    py: Python<'_>,
    config: &PyConfig,
    runs: u32,
    jobs: Option<usize>,
    trace_every: u64,
) -> PyResult<Vec<PyRun>> {
    let cfg = &config.cfg;
    if runs == 0 || runs > MAX_RUNS {
        return Err(PyValueError::new_err(format!(
            "runs={runs}: must be in 1..={MAX_RUNS} (use a study for larger batches)"
        )));
    }
    swarm_experiments::sweep::check_jobs_flag(jobs)
        .map_err(|e| PyValueError::new_err(format!("jobs={jobs:?}: {e:#}")))?;
    swarm_engine::config::check_seeds(cfg.run.seed, runs as u64)
        .map_err(|rule| PyValueError::new_err(format!("runs={runs}: {rule}")))?;
    cfg.check_trace(trace_every, runs as u64)
        .map_err(|rule| PyValueError::new_err(format!("trace_every={trace_every}: {rule}")))?;
    let legs = cfg.controller.legs;
    let outs = py.detach(|| -> anyhow::Result<Vec<RunOutput>> {
        let one = |i: u64| {
            let c = engine::seeded(cfg, i);
            engine::run_with(&c, trace_every, None, |_| {})
                .map_err(|e| anyhow::anyhow!("run with seed {}: {e}", c.run.seed))
        };
        if runs == 1 {
            return Ok(vec![one(0)?]);
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(jobs.unwrap_or(0))
            .build()?;
        pool.install(|| (0..runs as u64).into_par_iter().map(one).collect())
    });
    let outs = outs.map_err(|e| lib_error(py, e))?;
    Ok(outs.into_iter().map(|out| PyRun { out, legs }).collect())
}

/// `runs.csv` of these runs, as `orchestrator sim --runs N --out DIR` writes it.
#[pyfunction]
fn runs_csv(runs: Vec<PyRef<'_, PyRun>>) -> String {
    let mut s = String::from(output::RUNS_HEADER);
    s.push('\n');
    for r in &runs {
        s.push_str(&output::runs_row(&r.out.summary));
        s.push('\n');
    }
    s
}

/// `summary.json` of these runs.
#[pyfunction]
fn summary_json(runs: Vec<PyRef<'_, PyRun>>) -> String {
    let summaries: Vec<_> = runs.iter().map(|r| r.out.summary.clone()).collect();
    output::summary_json(&summaries)
}

/// Write the output files of these runs into `dir` as `orchestrator sim --out DIR` does
/// (and `config.toml`, for `orchestrator render DIR`).
#[pyfunction]
fn write_outputs(config: &PyConfig, runs: Vec<PyRef<'_, PyRun>>, dir: PathBuf) -> PyResult<()> {
    let summaries: Vec<_> = runs.iter().map(|r| r.out.summary.clone()).collect();
    let trips: Vec<_> = runs.iter().map(|r| r.out.trips.as_slice()).collect();
    let traces: Vec<_> = runs.iter().map(|r| r.out.trace.as_slice()).collect();
    output::write_run_files(
        &dir,
        &summaries,
        &trips,
        &traces,
        config.cfg.controller.legs,
    )
    .map_err(|e| PyRuntimeError::new_err(format!("writing into {}: {e}", dir.display())))?;
    let text = config.toml()?;
    std::fs::write(dir.join("config.toml"), text)
        .map_err(|e| PyRuntimeError::new_err(format!("writing config.toml: {e}")))
}

/// Run a study file into `out` (resumably, as `orchestrator sweep STUDY --out OUT`; default
/// the command's `results/<study>`), with the GIL released. Returns the results directory,
/// whose `runs.csv` holds the table.
#[pyfunction]
#[pyo3(signature = (study, out=None, runs=None, jobs=None, models=Vec::new(), fresh=false))]
fn sweep(
    py: Python<'_>,
    study: PathBuf,
    out: Option<PathBuf>,
    runs: Option<u32>,
    jobs: Option<usize>,
    models: Vec<String>,
    fresh: bool,
) -> PyResult<PathBuf> {
    let out = match out {
        Some(o) => o,
        None => {
            let s = swarm_experiments::study::Study::load(&study, &models)
                .map_err(|e| lib_error(py, e))?;
            PathBuf::from("results").join(s.name)
        }
    };
    let args = swarm_experiments::sweep::SweepArgs {
        study,
        out: Some(out.clone()),
        jobs,
        runs,
        models,
        fresh,
        dry_run: false,
    };
    py.detach(|| swarm_experiments::sweep::run(args))
        .map_err(|e| lib_error(py, e))?;
    Ok(out)
}

/// A CSV file (`runs.csv`, `trips.csv`, `trace.csv`, a study's `runs.csv`) as columns: a
/// column of integers as int64, of numbers (empty cells: NaN) as float64, else text.
#[pyfunction]
fn read_csv<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Vec<tables::Column<'py>>> {
    let text = std::fs::read_to_string(&path)
        .map_err(|e| PyValueError::new_err(format!("reading {}: {e}", path.display())))?;
    tables::csv_columns(py, &text)
        .map_err(|e| PyValueError::new_err(format!("{}: {e}", path.display())))
}

/// CSV text as columns (see [`read_csv`]).
#[pyfunction]
fn csv_text_columns<'py>(py: Python<'py>, text: &str) -> PyResult<Vec<tables::Column<'py>>> {
    tables::csv_columns(py, text).map_err(PyValueError::new_err)
}

/// Raw little-endian bytes for numpy (`numpy.frombuffer`).
fn le_bytes<'py, T: Copy, const W: usize>(
    py: Python<'py>,
    xs: impl Iterator<Item = T>,
    to: impl Fn(T) -> [u8; W],
) -> Bound<'py, PyBytes> {
    let mut b = Vec::new();
    for x in xs {
        b.extend_from_slice(&to(x));
    }
    PyBytes::new(py, &b)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // where a fleet run finds the orchestrator: the workspace this module was built from
    let workspace = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    m.add(
        "WORKSPACE",
        workspace
            .canonicalize()
            .unwrap_or(workspace)
            .display()
            .to_string(),
    )?;
    m.add("DEBUG_BUILD", cfg!(debug_assertions))?;
    m.add_class::<PyConfig>()?;
    m.add_class::<PyRun>()?;
    m.add_function(wrap_pyfunction!(sim, m)?)?;
    m.add_function(wrap_pyfunction!(runs_csv, m)?)?;
    m.add_function(wrap_pyfunction!(summary_json, m)?)?;
    m.add_function(wrap_pyfunction!(write_outputs, m)?)?;
    m.add_function(wrap_pyfunction!(sweep, m)?)?;
    m.add_function(wrap_pyfunction!(read_csv, m)?)?;
    m.add_function(wrap_pyfunction!(csv_text_columns, m)?)?;
    m.add_function(wrap_pyfunction!(robot::robot_main, m)?)?;
    Ok(())
}
