//! Convex pieces of a simple polygon, for solid static colliders: a convex polygon is kept
//! whole; any other is cut into triangles by ear clipping (O(n²), obstacles are small).

use swarm_controller::Vec2;

#[inline]
fn cross(o: Vec2, a: Vec2, b: Vec2) -> f64 {
    (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
}

fn signed_area(p: &[Vec2]) -> f64 {
    let n = p.len();
    (0..n)
        .map(|i| {
            let (a, b) = (p[i], p[(i + 1) % n]);
            a.x * b.y - a.y * b.x
        })
        .sum::<f64>()
        * 0.5
}

/// The vertices counter-clockwise, with repeated and collinear vertices dropped.
fn clean_ccw(pts: &[Vec2]) -> Vec<Vec2> {
    let mut p: Vec<Vec2> = pts.to_vec();
    if signed_area(&p) < 0.0 {
        p.reverse();
    }
    let scale = p
        .iter()
        .fold(0.0f64, |m, q| m.max(q.x.abs()).max(q.y.abs()))
        .max(1.0);
    let eps = 1e-12 * scale * scale;
    loop {
        let n = p.len();
        if n < 3 {
            return p;
        }
        let drop = (0..n).find(|&i| {
            let (a, b, c) = (p[(i + n - 1) % n], p[i], p[(i + 1) % n]);
            (b - a).norm_squared() <= eps || cross(a, b, c).abs() <= eps
        });
        match drop {
            Some(i) => {
                p.remove(i);
            }
            None => return p,
        }
    }
}

/// Is the counter-clockwise polygon convex?
fn is_convex_ccw(p: &[Vec2]) -> bool {
    let n = p.len();
    (0..n).all(|i| cross(p[i], p[(i + 1) % n], p[(i + 2) % n]) > 0.0)
}

/// Is `q` inside or on the counter-clockwise triangle abc?
fn in_triangle(q: Vec2, a: Vec2, b: Vec2, c: Vec2) -> bool {
    cross(a, b, q) >= 0.0 && cross(b, c, q) >= 0.0 && cross(c, a, q) >= 0.0
}

/// Convex pieces (each counter-clockwise) whose union is the polygon, or `None` if the
/// polygon is degenerate or not simple (no ear found).
pub fn convex_pieces(pts: &[Vec2]) -> Option<Vec<Vec<Vec2>>> {
    if pts.iter().any(|q| !(q.x.is_finite() && q.y.is_finite())) {
        return None;
    }
    let p = clean_ccw(pts);
    if p.len() < 3 || signed_area(&p) <= 0.0 {
        return None;
    }
    if is_convex_ccw(&p) {
        return Some(vec![p]);
    }
    let mut idx: Vec<usize> = (0..p.len()).collect();
    let mut out = Vec::with_capacity(p.len() - 2);
    while idx.len() > 3 {
        let m = idx.len();
        let ear = (0..m).find(|&k| {
            let (ia, ib, ic) = (idx[(k + m - 1) % m], idx[k], idx[(k + 1) % m]);
            let (a, b, c) = (p[ia], p[ib], p[ic]);
            if cross(a, b, c) <= 0.0 {
                return false; // reflex or flat corner
            }
            // no other remaining vertex inside the ear
            idx.iter()
                .all(|&j| j == ia || j == ib || j == ic || !in_triangle(p[j], a, b, c))
        })?;
        let (ia, ib, ic) = (idx[(ear + m - 1) % m], idx[ear], idx[(ear + 1) % m]);
        out.push(vec![p[ia], p[ib], p[ic]]);
        idx.remove(ear);
    }
    let (a, b, c) = (p[idx[0]], p[idx[1]], p[idx[2]]);
    if cross(a, b, c) > 0.0 {
        out.push(vec![a, b, c]);
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, y: f64) -> Vec2 {
        Vec2::new(x, y)
    }

    fn area(pieces: &[Vec<Vec2>]) -> f64 {
        pieces.iter().map(|p| signed_area(p)).sum()
    }

    #[test]
    fn convex_polygon_stays_whole_in_either_orientation() {
        let sq = [v(-0.3, -0.45), v(-0.3, 0.45), v(0.3, 0.45), v(0.3, -0.45)];
        let p = convex_pieces(&sq).unwrap();
        assert_eq!(p.len(), 1);
        assert!((area(&p) - 0.54).abs() < 1e-12);
    }

    #[test]
    fn u_shape_is_cut_into_triangles_covering_its_area() {
        let u = [
            v(-0.6, -0.6),
            v(0.6, -0.6),
            v(0.6, 0.6),
            v(-0.6, 0.6),
            v(-0.6, 0.4),
            v(0.4, 0.4),
            v(0.4, -0.4),
            v(-0.6, -0.4),
        ];
        let p = convex_pieces(&u).unwrap();
        assert_eq!(p.len(), u.len() - 2);
        let expect = 1.44 - 1.0 * 0.8;
        assert!((area(&p) - expect).abs() < 1e-12, "{}", area(&p));
        assert!(p.iter().all(|t| signed_area(t) > 0.0));
    }

    #[test]
    fn collinear_points_are_dropped_and_degenerate_rejected() {
        let sq = [
            v(0.0, 0.0),
            v(0.5, 0.0),
            v(1.0, 0.0),
            v(1.0, 1.0),
            v(0.0, 1.0),
        ];
        assert_eq!(convex_pieces(&sq).unwrap()[0].len(), 4);
        assert!(convex_pieces(&[v(0.0, 0.0), v(1.0, 0.0), v(2.0, 0.0)]).is_none());
        assert!(convex_pieces(&[v(0.0, 0.0), v(f64::NAN, 0.0), v(2.0, 1.0)]).is_none());
    }
}
