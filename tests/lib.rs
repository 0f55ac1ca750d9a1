//! Shared helpers for the workspace-level behaviour tests.

use std::path::PathBuf;
use swarm_world::config::Config;

/// The workspace root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Load `configs/<name>.toml` with `sets` applied.
pub fn config(name: &str, sets: &[&str]) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::load(&root().join("configs").join(format!("{name}.toml")), &sets)
        .unwrap_or_else(|e| panic!("config {name}: {e}"))
}

/// `summary.json` text with the wall-clock `timing` fields removed.
pub fn strip_timing(json: &str) -> String {
    let mut v: serde_json::Value = serde_json::from_str(json).expect("summary.json is JSON");
    if let Some(arr) = v.as_array_mut() {
        for o in arr {
            if let Some(m) = o.as_object_mut() {
                m.remove("timing");
            }
        }
    }
    v.to_string()
}

/// Median of the finite values (None when there are none).
pub fn median(mut xs: Vec<f64>) -> Option<f64> {
    xs.retain(|x| x.is_finite());
    if xs.is_empty() {
        return None;
    }
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    Some(if n % 2 == 1 {
        xs[n / 2]
    } else {
        0.5 * (xs[n / 2 - 1] + xs[n / 2])
    })
}
