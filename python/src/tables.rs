//! The run's tables as columns for numpy: `(name, kind, data)` with kind `"f8"` (float64)
//! or `"i8"` (int64) and data the column's little-endian bytes, or kind `"str"` and data a
//! list of str. The Python package wraps them as numpy arrays (`foraging_swarm.Table`).
//! Columns are named as the CSV files' headers (`swarm_engine::output`).

use crate::le_bytes;
use pyo3::prelude::*;
use pyo3::types::PyList;
use swarm_controller::MAX_LEGS;
use swarm_engine::output::trace_header;
use swarm_engine::{TraceRow, TripRecord};

/// One column: name, kind, data.
pub type Column<'py> = (String, &'static str, Bound<'py, PyAny>);

fn floats<'py>(py: Python<'py>, name: &str, xs: impl Iterator<Item = f64>) -> Column<'py> {
    (
        name.into(),
        "f8",
        le_bytes(py, xs, f64::to_le_bytes).into_any(),
    )
}

fn ints<'py>(py: Python<'py>, name: &str, xs: impl Iterator<Item = i64>) -> Column<'py> {
    (
        name.into(),
        "i8",
        le_bytes(py, xs, i64::to_le_bytes).into_any(),
    )
}

fn texts<'py>(
    py: Python<'py>,
    name: &str,
    xs: impl Iterator<Item = &'static str>,
) -> PyResult<Column<'py>> {
    Ok((name.into(), "str", PyList::new(py, xs)?.into_any()))
}

/// `trips.csv`'s columns: agent, time_s, from, to.
pub fn trips<'py>(py: Python<'py>, trips: &[TripRecord]) -> PyResult<Vec<Column<'py>>> {
    Ok(vec![
        ints(py, "agent", trips.iter().map(|t| t.agent as i64)),
        floats(py, "time_s", trips.iter().map(|t| t.time_s)),
        texts(py, "from", trips.iter().map(|t| t.from.name()))?,
        texts(py, "to", trips.iter().map(|t| t.to.name()))?,
    ])
}

/// `trace.csv`'s columns (a tour's further legs after the first twelve).
pub fn trace<'py>(py: Python<'py>, rows: &[TraceRow], legs: usize) -> PyResult<Vec<Column<'py>>> {
    let header = trace_header(legs);
    let names: Vec<&str> = header.trim_end().split(',').collect();
    let mut cols = vec![
        floats(py, names[0], rows.iter().map(|r| r.time_s)),
        ints(py, names[1], rows.iter().map(|r| r.agent as i64)),
        texts(
            py,
            names[2],
            rows.iter()
                .map(|r| if r.dead { "dead" } else { r.snap.state.name() }),
        )?,
        floats(py, names[3], rows.iter().map(|r| r.pos.x)),
        floats(py, names[4], rows.iter().map(|r| r.pos.y)),
        floats(py, names[5], rows.iter().map(|r| r.snap.heading)),
        floats(py, names[6], rows.iter().map(|r| r.snap.w[0])),
        floats(py, names[7], rows.iter().map(|r| r.snap.w[1])),
        floats(py, names[8], rows.iter().map(|r| r.snap.v[0].x)),
        floats(py, names[9], rows.iter().map(|r| r.snap.v[0].y)),
        floats(py, names[10], rows.iter().map(|r| r.snap.v[1].x)),
        floats(py, names[11], rows.iter().map(|r| r.snap.v[1].y)),
    ];
    for j in 2..legs.min(MAX_LEGS) {
        let at = 12 + 3 * (j - 2);
        cols.push(floats(py, names[at], rows.iter().map(|r| r.snap.w[j])));
        cols.push(floats(
            py,
            names[at + 1],
            rows.iter().map(|r| r.snap.v[j].x),
        ));
        cols.push(floats(
            py,
            names[at + 2],
            rows.iter().map(|r| r.snap.v[j].y),
        ));
    }
    Ok(cols)
}

/// What a CSV column holds.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Int,
    Float,
    Text,
}

/// CSV text (a header line, then rows) as columns: a column whose every cell is an integer
/// is int64; one whose cells are numbers or empty is float64 (empty: NaN); any other is
/// text.
pub fn csv_columns<'py>(py: Python<'py>, text: &str) -> Result<Vec<Column<'py>>, String> {
    let mut rd = csv::ReaderBuilder::new().from_reader(text.as_bytes());
    let header: Vec<String> = rd
        .headers()
        .map_err(|e| format!("not CSV: {e}"))?
        .iter()
        .map(str::to_string)
        .collect();
    let mut cells: Vec<Vec<String>> = vec![Vec::new(); header.len()];
    for (i, rec) in rd.records().enumerate() {
        let rec = rec.map_err(|e| format!("row {}: {e}", i + 2))?;
        for (j, col) in cells.iter_mut().enumerate() {
            col.push(rec.get(j).unwrap_or("").to_string());
        }
    }
    let kind = |col: &[String]| {
        if !col.is_empty() && col.iter().all(|c| c.parse::<i64>().is_ok()) {
            Kind::Int
        } else if col.iter().all(|c| c.is_empty() || c.parse::<f64>().is_ok()) {
            Kind::Float
        } else {
            Kind::Text
        }
    };
    let mut out = Vec::with_capacity(header.len());
    for (name, col) in header.iter().zip(&cells) {
        out.push(match kind(col) {
            Kind::Int => ints(py, name, col.iter().map(|c| c.parse::<i64>().unwrap_or(0))),
            Kind::Float => floats(
                py,
                name,
                col.iter().map(|c| c.parse::<f64>().unwrap_or(f64::NAN)),
            ),
            Kind::Text => (
                name.clone(),
                "str",
                PyList::new(py, col.iter().map(String::as_str))
                    .map_err(|e| e.to_string())?
                    .into_any(),
            ),
        });
    }
    Ok(out)
}
