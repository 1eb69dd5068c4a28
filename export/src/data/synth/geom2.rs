//! Planar geometry for the town plan: 2D vectors, arc-length polylines and curves (f64, metres).

use std::ops::{Add, Mul, Neg, Sub};

use crate::data::geometry::{point_in_ring, ring_signed_area2, Point2};

/// A 2D vector or point in the world's xy plane, metres.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct V2 {
    /// x, metres.
    pub x: f64,
    /// y, metres.
    pub y: f64,
}

impl V2 {
    /// A vector from its coordinates.
    pub const fn new(x: f64, y: f64) -> Self {
        V2 { x, y }
    }

    /// The unit vector at `angle_rad` counter-clockwise from the x axis.
    pub fn from_angle(angle_rad: f64) -> Self {
        let (s, c) = angle_rad.sin_cos();
        V2::new(c, s)
    }

    /// Dot product.
    pub fn dot(self, o: V2) -> f64 {
        self.x * o.x + self.y * o.y
    }

    /// z component of the 3D cross product.
    pub fn cross(self, o: V2) -> f64 {
        self.x * o.y - self.y * o.x
    }

    /// Euclidean length.
    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }

    /// This vector scaled to unit length (the x axis for a zero vector).
    pub fn normalized(self) -> V2 {
        let n = self.norm();
        if n > 1e-12 {
            V2::new(self.x / n, self.y / n)
        } else {
            V2::new(1.0, 0.0)
        }
    }

    /// The vector rotated by +90 degrees (its left-hand normal).
    pub fn left(self) -> V2 {
        V2::new(-self.y, self.x)
    }

    /// The angle counter-clockwise from the x axis, radians.
    pub fn angle(self) -> f64 {
        self.y.atan2(self.x)
    }

    /// Distance to another point.
    pub fn dist(self, o: V2) -> f64 {
        (self - o).norm()
    }
}

impl Add for V2 {
    type Output = V2;
    fn add(self, o: V2) -> V2 {
        V2::new(self.x + o.x, self.y + o.y)
    }
}

impl Sub for V2 {
    type Output = V2;
    fn sub(self, o: V2) -> V2 {
        V2::new(self.x - o.x, self.y - o.y)
    }
}

impl Mul<f64> for V2 {
    type Output = V2;
    fn mul(self, k: f64) -> V2 {
        V2::new(self.x * k, self.y * k)
    }
}

impl Neg for V2 {
    type Output = V2;
    fn neg(self) -> V2 {
        V2::new(-self.x, -self.y)
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let mut r = a % t;
    if r > std::f64::consts::PI {
        r -= t;
    } else if r <= -std::f64::consts::PI {
        r += t;
    }
    r
}

/// A polyline parameterised by arc length, with smooth (vertex-averaged) tangents.
#[derive(Clone, Debug, Default)]
pub struct Polyline2 {
    pts: Vec<V2>,
    s: Vec<f64>,
    tangents: Vec<V2>,
}

impl Polyline2 {
    /// A polyline through `pts`; consecutive points closer than 1 mm are merged.
    pub fn new(pts: Vec<V2>) -> Self {
        let mut clean: Vec<V2> = Vec::with_capacity(pts.len());
        for p in pts {
            if clean.last().is_none_or(|q| q.dist(p) > 1e-3) {
                clean.push(p);
            }
        }
        let mut s = Vec::with_capacity(clean.len());
        let mut acc = 0.0;
        for (i, p) in clean.iter().enumerate() {
            if i > 0 {
                acc += p.dist(clean[i - 1]);
            }
            s.push(acc);
        }
        let n = clean.len();
        let tangents = (0..n)
            .map(|i| {
                let a = clean[i.saturating_sub(1)];
                let b = clean[(i + 1).min(n - 1)];
                (b - a).normalized()
            })
            .collect();
        Polyline2 { pts: clean, s, tangents }
    }

    /// The vertices.
    pub fn points(&self) -> &[V2] {
        &self.pts
    }

    /// Total length, metres.
    pub fn length(&self) -> f64 {
        self.s.last().copied().unwrap_or(0.0)
    }

    /// Point and unit tangent at arc length `s_m` (clamped to the polyline).
    pub fn sample(&self, s_m: f64) -> (V2, V2) {
        let n = self.pts.len();
        if n == 0 {
            return (V2::default(), V2::new(1.0, 0.0));
        }
        if n == 1 {
            return (self.pts[0], self.tangents[0]);
        }
        let s_m = s_m.clamp(0.0, self.length());
        let i = match self.s.binary_search_by(|v| v.total_cmp(&s_m)) {
            Ok(i) => i.min(n - 2),
            Err(i) => i.saturating_sub(1).min(n - 2),
        };
        let ds = self.s[i + 1] - self.s[i];
        let t = if ds > 0.0 { (s_m - self.s[i]) / ds } else { 0.0 };
        let p = self.pts[i] + (self.pts[i + 1] - self.pts[i]) * t;
        let tan = (self.tangents[i] * (1.0 - t) + self.tangents[i + 1] * t).normalized();
        (p, tan)
    }

    /// The point `lateral_m` to the left of the polyline at arc length `s_m`.
    pub fn offset_point(&self, s_m: f64, lateral_m: f64) -> V2 {
        let (p, t) = self.sample(s_m);
        p + t.left() * lateral_m
    }

    /// Arc lengths from `s0_m` to `s1_m` (either order) at most `step_m` apart, both ends included.
    pub fn stations(s0_m: f64, s1_m: f64, step_m: f64) -> Vec<f64> {
        let len = (s1_m - s0_m).abs();
        let n = ((len / step_m.max(1e-3)).ceil() as usize).max(1);
        (0..=n).map(|k| s0_m + (s1_m - s0_m) * k as f64 / n as f64).collect()
    }

    /// Points offset by `lateral_m(s)` to the left, at the given stations.
    pub fn offset_points(&self, stations: &[f64], lateral_m: impl Fn(f64) -> f64) -> Vec<V2> {
        stations.iter().map(|&s| self.offset_point(s, lateral_m(s))).collect()
    }

    /// The polyline resampled at (about) `step_m` spacing, ends kept.
    pub fn resampled(&self, step_m: f64) -> Polyline2 {
        let st = Self::stations(0.0, self.length(), step_m);
        Polyline2::new(st.iter().map(|&s| self.sample(s).0).collect())
    }
}

/// `n + 1` points on the cubic Hermite curve from `p0` (tangent `m0`) to `p1` (tangent `m1`).
pub fn hermite(p0: V2, m0: V2, p1: V2, m1: V2, n: usize) -> Vec<V2> {
    (0..=n)
        .map(|k| {
            let t = k as f64 / n as f64;
            let (t2, t3) = (t * t, t * t * t);
            let h00 = 2.0 * t3 - 3.0 * t2 + 1.0;
            let h10 = t3 - 2.0 * t2 + t;
            let h01 = -2.0 * t3 + 3.0 * t2;
            let h11 = t3 - t2;
            p0 * h00 + m0 * h10 + p1 * h01 + m1 * h11
        })
        .collect()
}

/// `n + 1` points on the quadratic Bézier curve from `p0` through control `c` to `p1`.
pub fn quad_bezier(p0: V2, c: V2, p1: V2, n: usize) -> Vec<V2> {
    (0..=n)
        .map(|k| {
            let t = k as f64 / n as f64;
            p0 * ((1.0 - t) * (1.0 - t)) + c * (2.0 * t * (1.0 - t)) + p1 * (t * t)
        })
        .collect()
}

/// Intersection of the lines `p + a d` and `q + b e`; `None` when (nearly) parallel.
pub fn line_intersection(p: V2, d: V2, q: V2, e: V2) -> Option<V2> {
    let den = d.cross(e);
    if den.abs() < 1e-6 * d.norm() * e.norm() {
        return None;
    }
    let a = (q - p).cross(e) / den;
    Some(p + d * a)
}

/// The point as `[x, y]`, the form of [`crate::data::geometry`].
pub fn point2(p: V2) -> Point2 {
    [p.x, p.y]
}

/// A ring as `[x, y]` points.
pub fn ring2(ring: &[V2]) -> Vec<Point2> {
    ring.iter().map(|p| point2(*p)).collect()
}

/// Whether `p` lies inside the closed ring (even-odd rule), by [`point_in_ring`].
pub fn point_in_polygon(p: V2, ring: &[V2]) -> bool {
    point_in_ring(point2(p), &ring2(ring))
}

/// Signed area of a closed ring (positive when counter-clockwise), square metres.
pub fn signed_area(ring: &[V2]) -> f64 {
    ring_signed_area2(&ring2(ring)) * 0.5
}

fn in_triangle(p: V2, a: V2, b: V2, c: V2) -> bool {
    let (d1, d2, d3) = ((b - a).cross(p - a), (c - b).cross(p - b), (a - c).cross(p - c));
    let neg = d1 < 0.0 || d2 < 0.0 || d3 < 0.0;
    let pos = d1 > 0.0 || d2 > 0.0 || d3 > 0.0;
    !(neg && pos)
}

/// Triangulates a simple polygon (either orientation) by ear clipping; indices into `ring`.
pub fn triangulate(ring: &[V2]) -> Vec<[usize; 3]> {
    let mut idx: Vec<usize> = (0..ring.len()).collect();
    // Drop repeated consecutive points.
    idx.dedup_by(|a, b| ring[*a].dist(ring[*b]) < 1e-9);
    if idx.len() > 1 && ring[idx[0]].dist(ring[idx[idx.len() - 1]]) < 1e-9 {
        idx.pop();
    }
    let ccw = signed_area(&idx.iter().map(|&i| ring[i]).collect::<Vec<_>>()) > 0.0;
    let mut out = Vec::new();
    let mut guard = 0;
    while idx.len() > 3 && guard < 10 * ring.len() + 10 {
        guard += 1;
        let n = idx.len();
        let mut clipped = false;
        for k in 0..n {
            let (ia, ib, ic) = (idx[(k + n - 1) % n], idx[k], idx[(k + 1) % n]);
            let (a, b, c) = (ring[ia], ring[ib], ring[ic]);
            let turn = (b - a).cross(c - b);
            if (ccw && turn <= 1e-12) || (!ccw && turn >= -1e-12) {
                continue;
            }
            let blocked = idx.iter().any(|&j| j != ia && j != ib && j != ic && in_triangle(ring[j], a, b, c));
            if !blocked {
                out.push([ia, ib, ic]);
                idx.remove(k);
                clipped = true;
                break;
            }
        }
        if !clipped {
            // Degenerate rest (collinear points): drop the flattest vertex.
            let n = idx.len();
            let k = (0..n)
                .min_by(|&p, &q| {
                    let f = |k: usize| {
                        let (a, b, c) = (ring[idx[(k + n - 1) % n]], ring[idx[k]], ring[idx[(k + 1) % n]]);
                        (b - a).cross(c - b).abs()
                    };
                    f(p).total_cmp(&f(q))
                })
                .unwrap_or(0);
            idx.remove(k);
        }
    }
    if idx.len() == 3 {
        out.push([idx[0], idx[1], idx[2]]);
    }
    out
}

/// Vertex normals of an open polyline pointing to its right (averaged over adjacent segments).
pub fn right_normals(pts: &[V2]) -> Vec<V2> {
    let n = pts.len();
    (0..n)
        .map(|i| {
            let a = pts[i.saturating_sub(1)];
            let b = pts[(i + 1).min(n - 1)];
            -(b - a).normalized().left()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polyline_sampling_and_offsets() {
        let line = Polyline2::new(vec![V2::new(0.0, 0.0), V2::new(10.0, 0.0), V2::new(20.0, 0.0)]);
        let (p, t) = line.sample(5.0);
        assert!((p.x - 5.0).abs() < 1e-12 && p.y.abs() < 1e-12 && (t.x - 1.0).abs() < 1e-12);
        let q = line.offset_point(15.0, 2.0);
        assert!((q.x - 15.0).abs() < 1e-9 && (q.y - 2.0).abs() < 1e-9);
        // At a corner the tangent turns smoothly: halfway between the two segment directions.
        let corner = Polyline2::new(vec![V2::new(0.0, 0.0), V2::new(10.0, 0.0), V2::new(10.0, 10.0)]);
        assert!((corner.length() - 20.0).abs() < 1e-12);
        let (c, tc) = corner.sample(10.0);
        assert!(
            c.dist(V2::new(10.0, 0.0)) < 1e-12 && (tc.angle() - std::f64::consts::FRAC_PI_4).abs() < 1e-12
        );
        assert_eq!(Polyline2::stations(0.0, 3.0, 1.0), vec![0.0, 1.0, 2.0, 3.0]);
        assert!((line.resampled(0.5).length() - 20.0).abs() < 1e-9);
    }

    #[test]
    fn curves_hit_their_ends_and_lines_intersect() {
        let h = hermite(V2::new(0.0, 0.0), V2::new(10.0, 0.0), V2::new(10.0, 10.0), V2::new(0.0, 10.0), 8);
        assert_eq!(h.len(), 9);
        assert!(h[8].dist(V2::new(10.0, 10.0)) < 1e-12);
        let b = quad_bezier(V2::new(1.0, 0.0), V2::new(0.0, 0.0), V2::new(0.0, 1.0), 4);
        assert!(b[4].dist(V2::new(0.0, 1.0)) < 1e-12);
        let x = line_intersection(V2::new(0.0, 1.0), V2::new(1.0, 0.0), V2::new(3.0, 0.0), V2::new(0.0, 1.0));
        assert!(x.is_some_and(|x| x.dist(V2::new(3.0, 1.0)) < 1e-12));
        assert!(line_intersection(V2::default(), V2::new(1.0, 0.0), V2::new(0.0, 1.0), V2::new(2.0, 0.0))
            .is_none());
        let sq = [V2::new(0.0, 0.0), V2::new(2.0, 0.0), V2::new(2.0, 2.0), V2::new(0.0, 2.0)];
        assert!(point_in_polygon(V2::new(1.0, 1.0), &sq) && !point_in_polygon(V2::new(3.0, 1.0), &sq));
        assert!((signed_area(&sq) - 4.0).abs() < 1e-12);
        // An L shape: 6 vertices, 4 triangles covering its area of 3.
        let l = [
            V2::new(0.0, 0.0),
            V2::new(2.0, 0.0),
            V2::new(2.0, 1.0),
            V2::new(1.0, 1.0),
            V2::new(1.0, 2.0),
            V2::new(0.0, 2.0),
        ];
        let tris = triangulate(&l);
        assert_eq!(tris.len(), 4);
        let area: f64 = tris.iter().map(|t| signed_area(&[l[t[0]], l[t[1]], l[t[2]]]).abs()).sum();
        assert!((area - 3.0).abs() < 1e-12);
        assert!((wrap_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
    }
}
