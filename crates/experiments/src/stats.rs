//! Order statistics for the report. A run without trips has an infinite navigation delay:
//! such values are kept as `f64::INFINITY`, so a cell where more than half the runs made no
//! trip has an infinite median, as it should.

/// The p-quantile (linear interpolation between order statistics) of sorted `xs`.
pub fn quantile_sorted(xs: &[f64], p: f64) -> f64 {
    debug_assert!(!xs.is_empty());
    let h = p * (xs.len() - 1) as f64;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    let frac = h - lo as f64;
    if lo == hi || frac == 0.0 {
        return xs[lo];
    }
    if xs[hi].is_infinite() {
        return xs[hi];
    }
    xs[lo] + (xs[hi] - xs[lo]) * frac
}

/// Tukey box-plot statistics.
#[derive(Clone, Debug, PartialEq)]
pub struct BoxStats {
    /// Number of values (NaN dropped, infinite ones included).
    pub n: usize,
    /// First quartile.
    pub q1: f64,
    /// Median.
    pub median: f64,
    /// Third quartile.
    pub q3: f64,
    /// Lowest and highest values within 1.5 IQR of the box (finite).
    pub whisker_lo: f64,
    /// Highest value within 1.5 IQR above the box (finite).
    pub whisker_hi: f64,
    /// Finite values beyond the whiskers.
    pub outliers: Vec<f64>,
    /// How many values are infinite (runs without trips).
    pub infinite: usize,
}

/// Statistics of `values` (NaN dropped); `None` when nothing is left.
pub fn box_stats(values: &[f64]) -> Option<BoxStats> {
    let mut xs: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    if xs.is_empty() {
        return None;
    }
    xs.sort_by(f64::total_cmp);
    let q1 = quantile_sorted(&xs, 0.25);
    let median = quantile_sorted(&xs, 0.5);
    let q3 = quantile_sorted(&xs, 0.75);
    let finite: Vec<f64> = xs.iter().copied().filter(|x| x.is_finite()).collect();
    let infinite = xs.len() - finite.len();
    let (lo_fence, hi_fence) = if q3.is_finite() {
        let iqr = q3 - q1;
        (q1 - 1.5 * iqr, q3 + 1.5 * iqr)
    } else {
        (f64::NEG_INFINITY, f64::INFINITY)
    };
    let inside: Vec<f64> = finite
        .iter()
        .copied()
        .filter(|&x| x >= lo_fence && x <= hi_fence)
        .collect();
    let whisker_lo = inside.first().copied().unwrap_or(f64::NAN);
    let whisker_hi = inside.last().copied().unwrap_or(f64::NAN);
    let outliers = finite
        .iter()
        .copied()
        .filter(|&x| x < lo_fence || x > hi_fence)
        .collect();
    Some(BoxStats {
        n: xs.len(),
        q1,
        median,
        q3,
        whisker_lo,
        whisker_hi,
        outliers,
        infinite,
    })
}

/// Median, first and third quartile.
pub fn quartiles(values: &[f64]) -> Option<[f64; 3]> {
    box_stats(values).map(|b| [b.q1, b.median, b.q3])
}

/// Median and quartiles of the finite values only (a run summary's metrics: infinite and
/// undefined values are left out); `None` when none is finite.
pub fn finite_quartiles(mut xs: Vec<f64>) -> Option<[f64; 3]> {
    xs.retain(|x| x.is_finite());
    if xs.is_empty() {
        return None;
    }
    xs.sort_by(f64::total_cmp);
    Some([0.25, 0.5, 0.75].map(|p| quantile_sorted(&xs, p)))
}

/// A number for tables: 3 significant digits, "∞" for infinity.
pub fn fmt_num(x: f64) -> String {
    if x.is_infinite() {
        return "∞".into();
    }
    if x.is_nan() {
        return "–".into();
    }
    let a = x.abs();
    if a >= 100.0 || (a >= 10.0 && x.fract() == 0.0) {
        format!("{x:.0}")
    } else if a >= 10.0 {
        format!("{x:.1}")
    } else if a >= 1.0 {
        format!("{x:.2}")
    } else if a == 0.0 {
        "0".into()
    } else {
        format!("{x:.3}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quartiles_interpolate_and_keep_infinity() {
        assert_eq!(quartiles(&[1.0, 2.0, 3.0, 4.0, 5.0]), Some([2.0, 3.0, 4.0]));
        assert_eq!(quartiles(&[1.0, 2.0, 3.0, 4.0]), Some([1.75, 2.5, 3.25]));
        let q = quartiles(&[1.0, f64::INFINITY, f64::INFINITY]).unwrap();
        assert_eq!(q[1], f64::INFINITY);
        let b = box_stats(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 100.0, f64::INFINITY]).unwrap();
        assert_eq!(b.infinite, 1);
        assert_eq!(b.outliers, vec![100.0]);
        assert_eq!(b.whisker_hi, 7.0);
        assert!(box_stats(&[]).is_none());
    }
}
