//! Planar map geometry: polylines and polygons, clipping, resampling and polygon union.
//!
//! Coordinates are metres in whatever planar frame the caller holds them in (world or ego);
//! each function keeps the frame of its input. Rings are stored open (the first vertex is not
//! repeated at the end).

use i_overlay::core::fill_rule::FillRule;
use i_overlay::float::simplify::SimplifyShape;

/// A 2D point `[x, y]`, metres.
pub type Point2 = [f64; 2];

/// A polyline: at least two vertices to be drawable.
pub type Polyline = Vec<Point2>;

/// A polygon with an exterior ring and zero or more holes (rings stored open).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Polygon {
    /// The exterior ring.
    pub exterior: Vec<Point2>,
    /// The interior rings (holes).
    pub holes: Vec<Vec<Point2>>,
}

/// An axis-aligned rectangle, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rect {
    /// Lower x bound.
    pub x_min: f64,
    /// Lower y bound.
    pub y_min: f64,
    /// Upper x bound.
    pub x_max: f64,
    /// Upper y bound.
    pub y_max: f64,
}

impl Rect {
    /// The rectangle shrunk by `margin_m` on every side (grown for a negative margin).
    pub fn shrunk(&self, margin_m: f64) -> Rect {
        Rect {
            x_min: self.x_min + margin_m,
            y_min: self.y_min + margin_m,
            x_max: self.x_max - margin_m,
            y_max: self.y_max - margin_m,
        }
    }

    /// Whether the point lies inside or on the border.
    pub fn contains(&self, p: Point2) -> bool {
        p[0] >= self.x_min && p[0] <= self.x_max && p[1] >= self.y_min && p[1] <= self.y_max
    }

    /// Whether two rectangles overlap (borders touching counts).
    pub fn intersects(&self, other: &Rect) -> bool {
        self.x_min <= other.x_max
            && other.x_min <= self.x_max
            && self.y_min <= other.y_max
            && other.y_min <= self.y_max
    }

    /// The bounding box of a set of points, or `None` for an empty set.
    pub fn bounding(points: &[Point2]) -> Option<Rect> {
        let first = points.first()?;
        let mut r = Rect { x_min: first[0], y_min: first[1], x_max: first[0], y_max: first[1] };
        for p in points {
            r.x_min = r.x_min.min(p[0]);
            r.y_min = r.y_min.min(p[1]);
            r.x_max = r.x_max.max(p[0]);
            r.y_max = r.y_max.max(p[1]);
        }
        Some(r)
    }
}

/// Twice the signed area of a ring (positive for counter-clockwise).
pub fn ring_signed_area2(ring: &[Point2]) -> f64 {
    let n = ring.len();
    (0..n)
        .map(|i| {
            let a = ring[i];
            let b = ring[(i + 1) % n];
            a[0] * b[1] - b[0] * a[1]
        })
        .sum()
}

/// Whether `p` lies inside the ring (even-odd rule; points on the border may go either way).
pub fn point_in_ring(p: Point2, ring: &[Point2]) -> bool {
    let n = ring.len();
    let mut inside = false;
    let mut j = n.wrapping_sub(1);
    for i in 0..n {
        let (a, b) = (ring[i], ring[j]);
        if (a[1] > p[1]) != (b[1] > p[1]) {
            let x = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
            if p[0] < x {
                inside = !inside;
            }
        }
        j = i;
    }
    inside
}

impl Polygon {
    /// Whether `p` lies inside the exterior and outside every hole.
    pub fn contains(&self, p: Point2) -> bool {
        point_in_ring(p, &self.exterior) && !self.holes.iter().any(|h| point_in_ring(p, h))
    }

    /// The polygon with every vertex mapped by `f`.
    pub fn map_points(&self, f: impl Fn(Point2) -> Point2) -> Polygon {
        Polygon {
            exterior: self.exterior.iter().map(|&p| f(p)).collect(),
            holes: self.holes.iter().map(|h| h.iter().map(|&p| f(p)).collect()).collect(),
        }
    }

    /// The bounding box of the exterior, or `None` when it has no vertices.
    pub fn bounding(&self) -> Option<Rect> {
        Rect::bounding(&self.exterior)
    }
}

/// The two longest edges of a ring, as two-vertex lines (HDMapNet's pedestrian-crossing
/// lines). The ring is closed implicitly; with fewer than two edges the result is shorter.
///
/// Like HDMapNet (which sorts the squared lengths and takes the last two), ties keep the edge
/// that comes later in the ring.
pub fn two_longest_edges(ring: &[Point2]) -> Vec<Polyline> {
    let n = ring.len();
    if n < 2 {
        return Vec::new();
    }
    let mut edges: Vec<(f64, usize)> = (0..n)
        .map(|i| {
            let (a, b) = (ring[i], ring[(i + 1) % n]);
            ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2), i)
        })
        .collect();
    // A two-vertex ring has its one edge twice; keep it once.
    if n == 2 {
        edges.truncate(1);
    }
    // Stable sort: among equal lengths the later edge ends up last, as with numpy's argsort.
    edges.sort_by(|a, b| a.0.total_cmp(&b.0));
    edges.iter().rev().take(2).map(|&(_, i)| vec![ring[i], ring[(i + 1) % n]]).collect()
}

/// Clips the segment `a`–`b` to `rect` (Liang–Barsky). Returns the clipped end points, or
/// `None` when the segment misses the rectangle.
fn clip_segment(a: Point2, b: Point2, rect: &Rect) -> Option<(Point2, Point2)> {
    let d = [b[0] - a[0], b[1] - a[1]];
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let checks = [
        (-d[0], a[0] - rect.x_min),
        (d[0], rect.x_max - a[0]),
        (-d[1], a[1] - rect.y_min),
        (d[1], rect.y_max - a[1]),
    ];
    for (p, q) in checks {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
            if t0 > t1 {
                return None;
            }
        }
    }
    let at = |t: f64| [a[0] + t * d[0], a[1] + t * d[1]];
    Some((at(t0), at(t1)))
}

/// Clips a polyline (or, with `closed`, a ring) to `rect`, returning the pieces inside.
///
/// Consecutive inside segments are chained into one piece; for a ring, the pieces that meet
/// at the ring's start vertex are merged (as shapely's `intersection` + `linemerge` gives).
/// Pieces of zero length are dropped.
pub fn clip_polyline(line: &[Point2], rect: &Rect, closed: bool) -> Vec<Polyline> {
    let n = line.len();
    if n < 2 {
        return Vec::new();
    }
    let segments = if closed { n } else { n - 1 };
    let mut pieces: Vec<Polyline> = Vec::new();
    let mut current: Polyline = Vec::new();
    // Whether the first piece starts at the line's first vertex (for merging a ring).
    let mut first_starts_at_origin = false;
    for i in 0..segments {
        let (a, b) = (line[i], line[(i + 1) % n]);
        match clip_segment(a, b, rect) {
            Some((ca, cb)) => {
                let continues = current.last().is_some_and(|last| *last == ca && ca == a);
                if !continues {
                    if current.len() >= 2 {
                        pieces.push(std::mem::take(&mut current));
                    }
                    current.clear();
                    if pieces.is_empty() {
                        first_starts_at_origin = i == 0 && ca == a;
                    }
                    current.push(ca);
                }
                if cb != ca {
                    current.push(cb);
                }
                if cb != b {
                    // Left the rectangle inside this segment.
                    if current.len() >= 2 {
                        pieces.push(std::mem::take(&mut current));
                    }
                    current.clear();
                }
            }
            None => {
                if current.len() >= 2 {
                    pieces.push(std::mem::take(&mut current));
                }
                current.clear();
            }
        }
    }
    if current.len() >= 2 {
        pieces.push(current);
    }
    if closed && pieces.len() >= 2 && first_starts_at_origin {
        let last_ends_at_origin = pieces.last().and_then(|p| p.last()).is_some_and(|p| *p == line[0]);
        if last_ends_at_origin {
            let first = pieces.remove(0);
            if let Some(last) = pieces.last_mut() {
                last.extend(first.into_iter().skip(1));
            }
        }
    }
    pieces.retain(|p| polyline_length(p) > 0.0);
    pieces
}

/// The length of a polyline, metres.
pub fn polyline_length(line: &[Point2]) -> f64 {
    line.windows(2).map(|w| ((w[1][0] - w[0][0]).powi(2) + (w[1][1] - w[0][1]).powi(2)).sqrt()).sum()
}

/// Resamples a polyline at arc lengths `0, step, 2 step, …` strictly below its length, as
/// HDMapNet's `np.arange(0, line.length, sample_dist)` + `line.interpolate`: the last partial
/// step is dropped, so a line shorter than `step` yields a single point.
pub fn resample_polyline(line: &[Point2], step_m: f64) -> Polyline {
    let total = polyline_length(line);
    let mut out = Vec::new();
    if line.is_empty() || step_m.is_nan() || step_m <= 0.0 || !total.is_finite() {
        return out;
    }
    let count = (total / step_m).ceil() as usize;
    let mut seg = 0usize;
    let mut seg_start = 0.0f64;
    for k in 0..count {
        let s = k as f64 * step_m;
        if s >= total {
            break;
        }
        // Advance to the segment holding arc length s.
        while seg + 1 < line.len() {
            let (a, b) = (line[seg], line[seg + 1]);
            let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
            if s <= seg_start + len || seg + 2 == line.len() {
                let t = if len > 0.0 { ((s - seg_start) / len).clamp(0.0, 1.0) } else { 0.0 };
                out.push([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])]);
                break;
            }
            seg_start += len;
            seg += 1;
        }
    }
    out
}

/// The union of polygons (non-zero winding after orienting every exterior counter-clockwise
/// and every hole clockwise). Returns disjoint polygons with counter-clockwise exteriors and
/// clockwise holes. Rings with fewer than three vertices are ignored.
pub fn union_polygons(polygons: &[Polygon]) -> Vec<Polygon> {
    let oriented = |ring: &[Point2], ccw: bool| -> Vec<Point2> {
        let mut r = ring.to_vec();
        if (ring_signed_area2(&r) > 0.0) != ccw {
            r.reverse();
        }
        r
    };
    let shapes: Vec<Vec<Vec<Point2>>> = polygons
        .iter()
        .filter(|p| p.exterior.len() >= 3)
        .map(|p| {
            let mut shape = vec![oriented(&p.exterior, true)];
            shape.extend(p.holes.iter().filter(|h| h.len() >= 3).map(|h| oriented(h, false)));
            shape
        })
        .collect();
    if shapes.is_empty() {
        return Vec::new();
    }
    shapes
        .simplify_shape(FillRule::NonZero)
        .into_iter()
        .filter_map(|mut shape| {
            if shape.is_empty() {
                return None;
            }
            let exterior = shape.remove(0);
            Some(Polygon { exterior, holes: shape })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(x0: f64, y0: f64, s: f64) -> Polygon {
        Polygon { exterior: vec![[x0, y0], [x0 + s, y0], [x0 + s, y0 + s], [x0, y0 + s]], holes: vec![] }
    }

    #[test]
    fn resample_drops_the_last_partial_step() {
        let line = vec![[0.0, 0.0], [2.5, 0.0], [2.5, 1.0]];
        let pts = resample_polyline(&line, 1.0);
        assert_eq!(pts, vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.5, 0.5]]);
        assert_eq!(resample_polyline(&[[0.0, 0.0], [0.5, 0.0]], 1.0).len(), 1);
    }

    #[test]
    fn clip_keeps_inside_pieces_and_merges_ring_start() {
        let rect = Rect { x_min: 0.0, y_min: 0.0, x_max: 10.0, y_max: 10.0 };
        // A line that crosses the rectangle twice.
        let line = vec![[-5.0, 5.0], [5.0, 5.0], [5.0, 15.0], [8.0, 15.0], [8.0, 5.0], [15.0, 5.0]];
        let pieces = clip_polyline(&line, &rect, false);
        assert_eq!(
            pieces,
            vec![vec![[0.0, 5.0], [5.0, 5.0], [5.0, 10.0]], vec![[8.0, 10.0], [8.0, 5.0], [10.0, 5.0]]]
        );
        // A ring starting inside, leaving through the top: one merged piece.
        let ring = vec![[5.0, 5.0], [5.0, 20.0], [6.0, 20.0], [6.0, 5.0]];
        let pieces = clip_polyline(&ring, &rect, true);
        assert_eq!(pieces.len(), 1);
        assert_eq!(pieces[0], vec![[6.0, 10.0], [6.0, 5.0], [5.0, 5.0], [5.0, 10.0]]);
        // A ring fully inside comes back closed.
        let inner = square(1.0, 1.0, 2.0);
        let pieces = clip_polyline(&inner.exterior, &rect, true);
        assert_eq!(pieces.len(), 1);
        assert_eq!(pieces[0].len(), 5);
        assert_eq!(pieces[0][0], pieces[0][4]);
    }

    #[test]
    fn union_merges_overlaps_and_keeps_holes() {
        let u = union_polygons(&[square(0.0, 0.0, 2.0), square(1.0, 0.0, 2.0), square(10.0, 10.0, 1.0)]);
        assert_eq!(u.len(), 2);
        let areas: Vec<f64> = u.iter().map(|p| ring_signed_area2(&p.exterior) / 2.0).collect();
        assert!(areas.iter().any(|a| (a - 6.0).abs() < 1e-6), "{areas:?}");
        assert!(areas.iter().all(|a| *a > 0.0));
        // A ring of four squares around a hole.
        let ring =
            [square(0.0, 0.0, 3.0), square(3.0, 0.0, 3.0), square(3.0, 3.0, 3.0), square(0.0, 3.0, 3.0)];
        let mut holed = ring.to_vec();
        holed[0].holes.push(vec![[1.0, 1.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0]]);
        let u = union_polygons(&holed);
        assert_eq!(u.len(), 1);
        assert_eq!(u[0].holes.len(), 1);
        assert!(ring_signed_area2(&u[0].holes[0]) < 0.0);
        assert!(!u[0].contains([1.5, 1.5]) && u[0].contains([4.5, 4.5]));
    }

    #[test]
    fn two_longest_edges_of_a_rectangle() {
        let rect = vec![[0.0, 0.0], [4.0, 0.0], [4.0, 1.0], [0.0, 1.0]];
        let mut e = two_longest_edges(&rect);
        e.sort_by(|a, b| a[0][1].total_cmp(&b[0][1]));
        assert_eq!(e, vec![vec![[0.0, 0.0], [4.0, 0.0]], vec![[4.0, 1.0], [0.0, 1.0]]]);
    }
}
