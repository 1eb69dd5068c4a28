//! The town plan: a road graph of intersections (2 to 4 arms) joined by road edges with straight
//! and curved centrelines, lane layouts, dividers and crossings. Everything else — the 3D world,
//! the HD map and the routes — is derived from this one plan, so they cannot disagree.
//!
//! Conventions: world frame x east, y north, metres. An edge runs from intersection `from` to
//! `to`; "forward" lanes drive that way. Lateral offsets are positive to the left of the edge's
//! centreline. Intersection arm `k` points at `rotation + k * 90 deg`.

use super::geom2::{hermite, line_intersection, quad_bezier, Polyline2, V2};
use super::rng::SynthRng;

/// Which side of the road traffic drives on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriveSide {
    /// Right-hand traffic (Boston).
    Right,
    /// Left-hand traffic (Singapore).
    Left,
}

/// How the two directions of a road are separated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DividerStyle {
    /// One solid line.
    Single,
    /// Two solid lines with a gap.
    Double,
}

/// A direction of travel along an edge.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Dir {
    /// From `from` to `to`.
    Forward,
    /// From `to` to `from`.
    Backward,
}

impl Dir {
    /// 0 for forward, 1 for backward.
    pub fn index(self) -> usize {
        match self {
            Dir::Forward => 0,
            Dir::Backward => 1,
        }
    }
}

/// One end of an edge at an intersection arm.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Arm {
    /// The edge.
    pub edge: usize,
    /// Whether the intersection is the edge's `from` end.
    pub at_start: bool,
}

/// An intersection (or a bend, with two adjacent arms).
#[derive(Clone, Debug)]
pub struct Intersection {
    /// Centre, metres.
    pub center: V2,
    /// Heading of arm 0, radians.
    pub rotation_rad: f64,
    /// Distance from the centre to where each arm's road edge begins, metres.
    pub radius_m: f64,
    /// The arms present.
    pub arms: [Option<Arm>; 4],
    /// Curb height around this intersection, metres.
    pub curb_height_m: f64,
}

impl Intersection {
    /// Unit direction of arm `k`.
    pub fn arm_dir(&self, k: usize) -> V2 {
        V2::from_angle(self.rotation_rad + k as f64 * std::f64::consts::FRAC_PI_2)
    }

    /// Number of arms.
    pub fn degree(&self) -> usize {
        self.arms.iter().flatten().count()
    }
}

/// Paint and crossing layout at one end of an edge, as distances from that end, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EndMarkings {
    /// The zebra crossing's extent, when there is one.
    pub crossing: Option<(f64, f64)>,
    /// The stop line's extent (across the lanes arriving at this end).
    pub stop_line: (f64, f64),
    /// Where lane and road dividers start.
    pub paint_start: f64,
}

/// A road between two intersections.
#[derive(Clone, Debug)]
pub struct RoadEdge {
    /// Start intersection and its arm index.
    pub from: (usize, usize),
    /// End intersection and its arm index.
    pub to: (usize, usize),
    /// Centreline from the start arm's end to the end arm's end, sampled every metre.
    pub centerline: Polyline2,
    /// Lanes per direction, indexed by [`Dir::index`].
    pub lanes: [usize; 2],
    /// Whether the outermost lane of a direction is used for parking.
    pub parking: [bool; 2],
    /// Lane width, metres.
    pub lane_width_m: f64,
    /// Gap between the two directions (the road divider's width), metres.
    pub divider_gap_m: f64,
    /// Road divider style.
    pub divider: DividerStyle,
    /// Whether solid edge lines run along the curbs.
    pub edge_lines: bool,
    /// Zebra crossing at the start / end.
    pub crossing: [bool; 2],
}

impl RoadEdge {
    /// Centreline length, metres.
    pub fn length_m(&self) -> f64 {
        self.centerline.length()
    }

    /// +1 when the lanes of `dir` lie left of the centreline, -1 when right.
    pub fn side_sign(&self, dir: Dir, drive: DriveSide) -> f64 {
        match (dir, drive) {
            (Dir::Forward, DriveSide::Right) | (Dir::Backward, DriveSide::Left) => -1.0,
            _ => 1.0,
        }
    }

    /// Lateral offset of lane `j` (0 = next to the divider) of direction `dir`.
    pub fn lane_offset_m(&self, dir: Dir, lane: usize, drive: DriveSide) -> f64 {
        self.side_sign(dir, drive) * (self.divider_gap_m * 0.5 + (lane as f64 + 0.5) * self.lane_width_m)
    }

    /// Lateral offsets of the inner and outer boundary of lane `j` of `dir`.
    pub fn lane_bounds_m(&self, dir: Dir, lane: usize, drive: DriveSide) -> (f64, f64) {
        let s = self.side_sign(dir, drive);
        let inner = self.divider_gap_m * 0.5 + lane as f64 * self.lane_width_m;
        (s * inner, s * (inner + self.lane_width_m))
    }

    /// Lanes of `dir` that traffic may use (the parking lane excluded).
    pub fn drivable_lanes(&self, dir: Dir) -> usize {
        let n = self.lanes[dir.index()];
        if self.parking[dir.index()] {
            n.saturating_sub(1).max(1)
        } else {
            n
        }
    }

    /// Half width of the carriageway on the left (`true`) or right side of the centreline.
    pub fn half_width_m(&self, left: bool, drive: DriveSide) -> f64 {
        let dir =
            if (self.side_sign(Dir::Forward, drive) > 0.0) == left { Dir::Forward } else { Dir::Backward };
        self.divider_gap_m * 0.5 + self.lanes[dir.index()] as f64 * self.lane_width_m
    }

    /// The direction whose lanes are on the left (`true`) or right side.
    pub fn dir_on_side(&self, left: bool, drive: DriveSide) -> Dir {
        if (self.side_sign(Dir::Forward, drive) > 0.0) == left {
            Dir::Forward
        } else {
            Dir::Backward
        }
    }

    /// Markings at the start (`at_start`) or end of the edge.
    pub fn end_markings(&self, at_start: bool, crossing_length_m: f64) -> EndMarkings {
        let has = self.crossing[if at_start { 0 } else { 1 }];
        let crossing = has.then_some((0.6, 0.6 + crossing_length_m));
        let s0 = crossing.map_or(0.8, |c| c.1 + 0.8);
        EndMarkings { crossing, stop_line: (s0, s0 + 0.4), paint_start: s0 + 0.4 }
    }

    /// Converts a distance from one end into centreline arc length.
    pub fn s_from_end(&self, at_start: bool, d_m: f64) -> f64 {
        if at_start {
            d_m
        } else {
            self.length_m() - d_m
        }
    }
}

/// The whole plan of one town.
#[derive(Clone, Debug)]
pub struct Town {
    /// The nuScenes location name the town is written under.
    pub location: String,
    /// Traffic side.
    pub drive: DriveSide,
    /// Intersections.
    pub intersections: Vec<Intersection>,
    /// Road edges.
    pub edges: Vec<RoadEdge>,
    /// Sidewalk width, metres.
    pub sidewalk_width_m: f64,
    /// Zebra crossing length along the road, metres.
    pub crossing_length_m: f64,
    /// The map canvas: every feature lies in `[0, w] x [0, h]`, metres.
    pub canvas_m: (f64, f64),
}

/// Sizes of the generated town.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TownParams {
    /// Intersections per row and per column.
    pub grid: (usize, usize),
    /// Range of the distance between neighbouring grid lines, metres.
    pub spacing_m: (f64, f64),
}

impl Default for TownParams {
    fn default() -> Self {
        TownParams { grid: (5, 5), spacing_m: (105.0, 150.0) }
    }
}

/// A gap between two consecutive arms of an intersection: the curb curve running from the left
/// corner of arm `a` to the right corner of the next arm counter-clockwise.
#[derive(Clone, Debug)]
pub struct CurbGap {
    /// The arm before the gap.
    pub arm_before: usize,
    /// The arm after the gap.
    pub arm_after: usize,
    /// The curb curve, counter-clockwise around the intersection (road on its left).
    pub curve: Vec<V2>,
}

impl Town {
    /// Generates a town from `rng`.
    pub fn generate(rng: &mut SynthRng, location: &str, drive: DriveSide, params: TownParams) -> Town {
        let (nx, ny) = (params.grid.0.max(2), params.grid.1.max(2));
        let margin = 70.0;
        let mut xs = vec![margin];
        for _ in 1..nx {
            let last = xs[xs.len() - 1];
            xs.push(last + rng.uniform(params.spacing_m.0, params.spacing_m.1));
        }
        let mut ys = vec![margin];
        for _ in 1..ny {
            let last = ys[ys.len() - 1];
            ys.push(last + rng.uniform(params.spacing_m.0, params.spacing_m.1));
        }
        let node = |i: usize, j: usize| j * nx + i;
        let mut intersections: Vec<Intersection> = Vec::with_capacity(nx * ny);
        for &y in &ys {
            for &x in &xs {
                let jitter = V2::new(rng.uniform(-9.0, 9.0), rng.uniform(-9.0, 9.0));
                intersections.push(Intersection {
                    center: V2::new(x, y) + jitter,
                    rotation_rad: rng.uniform(-8.0, 8.0).to_radians(),
                    radius_m: 0.0,
                    arms: [None; 4],
                    curb_height_m: rng.uniform(0.10, 0.20),
                });
            }
        }
        // Candidate edges of the grid: (a, arm at a, b, arm at b).
        let mut cand: Vec<(usize, usize, usize, usize)> = Vec::new();
        for j in 0..ny {
            for i in 0..nx {
                if i + 1 < nx {
                    cand.push((node(i, j), 0, node(i + 1, j), 2));
                }
                if j + 1 < ny {
                    cand.push((node(i, j), 1, node(i, j + 1), 3));
                }
            }
        }
        let mut keep = vec![true; cand.len()];
        let degree = |keep: &[bool], n: usize| {
            cand.iter().zip(keep).filter(|(c, k)| **k && (c.0 == n || c.2 == n)).count()
        };
        let mut order: Vec<usize> = (0..cand.len()).collect();
        rng.shuffle(&mut order);
        let target_removed = cand.len() / 6;
        let mut removed = 0;
        for &e in &order {
            if removed >= target_removed {
                break;
            }
            let (a, _, b, _) = cand[e];
            if degree(&keep, a) < 4 || degree(&keep, b) < 4 {
                continue;
            }
            keep[e] = false;
            if connected(intersections.len(), &cand, &keep) {
                removed += 1;
            } else {
                keep[e] = true;
            }
        }
        let sidewalk_width_m = rng.uniform(2.5, 4.0);
        let crossing_length_m = rng.uniform(3.0, 4.0);
        let mut edges: Vec<RoadEdge> = Vec::new();
        for (e, &(a, ka, b, kb)) in cand.iter().enumerate() {
            if !keep[e] {
                continue;
            }
            let nf = 1 + rng.weighted(&[0.4, 0.42, 0.18]);
            let nb = if rng.chance(0.2) {
                (nf as i64 + if rng.chance(0.5) { 1 } else { -1 }).clamp(1, 3) as usize
            } else {
                nf
            };
            let lanes = [nf, nb];
            let parking = [nf >= 2 && rng.chance(0.4), nb >= 2 && rng.chance(0.4)];
            let double = nf.max(nb) >= 2 || rng.chance(0.6);
            let id = edges.len();
            intersections[a].arms[ka] = Some(Arm { edge: id, at_start: true });
            intersections[b].arms[kb] = Some(Arm { edge: id, at_start: false });
            edges.push(RoadEdge {
                from: (a, ka),
                to: (b, kb),
                centerline: Polyline2::default(),
                lanes,
                parking,
                lane_width_m: rng.uniform(3.0, 3.6),
                divider_gap_m: if double { 0.35 } else { 0.2 },
                divider: if double { DividerStyle::Double } else { DividerStyle::Single },
                edge_lines: rng.chance(0.35),
                crossing: [rng.chance(0.75), rng.chance(0.75)],
            });
        }
        // Intersection radii: wide enough for the widest arm plus a curb fillet that leaves
        // room for the sidewalk behind it.
        let fillet = 1.5 * sidewalk_width_m + 3.0;
        for n in &mut intersections {
            let widest = n
                .arms
                .iter()
                .flatten()
                .map(|arm| {
                    let e = &edges[arm.edge];
                    e.half_width_m(true, drive).max(e.half_width_m(false, drive))
                })
                .fold(0.0, f64::max);
            n.radius_m = widest + fillet;
        }
        for e in &mut edges {
            let (na, ka) = e.from;
            let (nb, kb) = e.to;
            let (ia, ib) = (&intersections[na], &intersections[nb]);
            let (da, db) = (ia.arm_dir(ka), ib.arm_dir(kb));
            let p0 = ia.center + da * ia.radius_m;
            let p1 = ib.center + db * ib.radius_m;
            let chord = p0.dist(p1);
            let n = ((chord / 0.25).ceil() as usize).max(8);
            let mut pts = hermite(p0, da * chord, p1, -db * chord, n);
            let hw = e.half_width_m(true, drive).max(e.half_width_m(false, drive));
            if rng.chance(0.3) {
                let bulge = rng.uniform(8.0, 20.0) * if rng.chance(0.5) { 1.0 } else { -1.0 };
                let side = (p1 - p0).normalized().left();
                let bent: Vec<V2> = pts
                    .iter()
                    .enumerate()
                    .map(|(k, p)| {
                        let t = k as f64 / n as f64;
                        *p + side * (bulge * (std::f64::consts::PI * t).sin().powi(2))
                    })
                    .collect();
                if min_radius(&bent) > hw + sidewalk_width_m + 15.0 {
                    pts = bent;
                }
            }
            e.centerline = Polyline2::new(pts).resampled(1.0);
        }
        let mut max = V2::new(0.0, 0.0);
        for n in &intersections {
            max.x = max.x.max(n.center.x + n.radius_m);
            max.y = max.y.max(n.center.y + n.radius_m);
        }
        for e in &edges {
            for p in e.centerline.points() {
                max.x = max.x.max(p.x);
                max.y = max.y.max(p.y);
            }
        }
        Town {
            location: location.to_string(),
            drive,
            intersections,
            edges,
            sidewalk_width_m,
            crossing_length_m,
            canvas_m: ((max.x + margin).ceil(), (max.y + margin).ceil()),
        }
    }

    /// Curb (sidewalk) height along edge `edge` at arc length `s_m`, metres.
    pub fn curb_height_m(&self, edge: usize, s_m: f64) -> f64 {
        let Some(e) = self.edges.get(edge) else { return 0.15 };
        let (a, b) = (self.intersections[e.from.0].curb_height_m, self.intersections[e.to.0].curb_height_m);
        a + (b - a) * (s_m / e.length_m().max(1e-9)).clamp(0.0, 1.0)
    }

    /// Left and right half widths of arm `k` of intersection `n`, seen looking out along the arm.
    pub fn arm_half_widths(&self, n: usize, k: usize) -> Option<(f64, f64)> {
        let arm = self.intersections.get(n)?.arms.get(k).copied().flatten()?;
        let e = self.edges.get(arm.edge)?;
        let (l, r) = (e.half_width_m(true, self.drive), e.half_width_m(false, self.drive));
        Some(if arm.at_start { (l, r) } else { (r, l) })
    }

    /// Right and left corner of arm `k` of intersection `n` (where the curbs meet the arm's end).
    pub fn arm_corners(&self, n: usize, k: usize) -> Option<(V2, V2)> {
        let node = self.intersections.get(n)?;
        let (hl, hr) = self.arm_half_widths(n, k)?;
        let d = node.arm_dir(k);
        let end = node.center + d * node.radius_m;
        Some((end - d.left() * hr, end + d.left() * hl))
    }

    /// The curb gaps of intersection `n`, counter-clockwise.
    pub fn curb_gaps(&self, n: usize) -> Vec<CurbGap> {
        let Some(node) = self.intersections.get(n) else { return Vec::new() };
        let present: Vec<usize> = (0..4).filter(|&k| node.arms[k].is_some()).collect();
        let mut gaps = Vec::new();
        for (i, &a) in present.iter().enumerate() {
            let b = present[(i + 1) % present.len()];
            let (Some((_, a_left)), Some((b_right, _))) = (self.arm_corners(n, a), self.arm_corners(n, b))
            else {
                continue;
            };
            let (da, db) = (node.arm_dir(a), node.arm_dir(b));
            let span = (b + 4 - a) % 4;
            let curve = match line_intersection(a_left, da, b_right, db) {
                // The outside of a bend: the curbs meet near the centre; round the corner a little.
                Some(x) if span == 3 => {
                    let rho = 3.0f64.min(a_left.dist(x) * 0.5).min(b_right.dist(x) * 0.5);
                    let pa = x + (a_left - x).normalized() * rho;
                    let pb = x + (b_right - x).normalized() * rho;
                    let mut c = vec![a_left];
                    c.extend(quad_bezier(pa, x, pb, 8));
                    c.push(b_right);
                    c
                }
                Some(x) if a != b => quad_bezier(a_left, x, b_right, 24),
                _ => {
                    let n_seg = ((a_left.dist(b_right) / 1.0).ceil() as usize).max(1);
                    (0..=n_seg).map(|t| a_left + (b_right - a_left) * (t as f64 / n_seg as f64)).collect()
                }
            };
            gaps.push(CurbGap { arm_before: a, arm_after: b, curve });
        }
        gaps
    }

    /// The drivable outline of intersection `n`, counter-clockwise.
    pub fn intersection_ring(&self, n: usize) -> Vec<V2> {
        let mut ring = Vec::new();
        for gap in self.curb_gaps(n) {
            // Each gap starts at an arm's left corner; the arm's right corner comes first.
            if let Some((right, _)) = self.arm_corners(n, gap.arm_before) {
                ring.push(right);
            }
            ring.extend(gap.curve.iter().copied());
        }
        ring
    }
}

fn connected(n: usize, cand: &[(usize, usize, usize, usize)], keep: &[bool]) -> bool {
    let mut seen = vec![false; n];
    let mut stack = vec![0usize];
    seen[0] = true;
    while let Some(v) = stack.pop() {
        for (c, k) in cand.iter().zip(keep) {
            if !*k {
                continue;
            }
            let w = if c.0 == v {
                c.2
            } else if c.2 == v {
                c.0
            } else {
                continue;
            };
            if !seen[w] {
                seen[w] = true;
                stack.push(w);
            }
        }
    }
    seen.iter().all(|s| *s)
}

/// Smallest radius of curvature of a polyline (from circumscribed circles of vertex triples).
pub fn min_radius(pts: &[V2]) -> f64 {
    let mut r = f64::INFINITY;
    for w in pts.windows(3).step_by(2) {
        let (a, b, c) = (w[0], w[1], w[2]);
        let area2 = (b - a).cross(c - a).abs();
        if area2 > 1e-12 {
            r = r.min(a.dist(b) * b.dist(c) * c.dist(a) / (2.0 * area2));
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::geom2::{point_in_polygon, signed_area, triangulate};
    use crate::data::synth::rng::Stream;

    fn town() -> Town {
        let mut rng = SynthRng::new(11, Stream::Town(0));
        Town::generate(&mut rng, "boston-seaport", DriveSide::Right, TownParams::default())
    }

    #[test]
    fn graph_has_three_and_four_way_intersections_and_consistent_geometry() {
        let t = town();
        let degs: Vec<usize> = t.intersections.iter().map(|n| n.degree()).collect();
        assert!(degs.contains(&3) && degs.contains(&4), "{degs:?}");
        assert!(degs.iter().all(|&d| d >= 2));
        for (i, e) in t.edges.iter().enumerate() {
            assert!(e.length_m() > 30.0, "edge {i} is {} m", e.length_m());
            assert!(min_radius(e.centerline.points()) > 20.0, "edge {i} bends too sharply");
            // The edge begins exactly at its arms' ends.
            let (n, k) = e.from;
            let node = &t.intersections[n];
            let start = node.center + node.arm_dir(k) * node.radius_m;
            assert!(e.centerline.points()[0].dist(start) < 1e-6);
        }
        for n in 0..t.intersections.len() {
            let ring = t.intersection_ring(n);
            assert!(signed_area(&ring) > 0.0, "ring {n} is not counter-clockwise");
            // A simple polygon: its triangulation covers exactly its area.
            let tri_area: f64 = triangulate(&ring)
                .iter()
                .map(|t| signed_area(&[ring[t[0]], ring[t[1]], ring[t[2]]]).abs())
                .sum();
            assert!((tri_area - signed_area(&ring)).abs() < 1e-6 * tri_area, "ring {n} is not simple");
            assert!(
                point_in_polygon(t.intersections[n].center, &ring),
                "centre of {n} (arms {:?}) outside its ring {:?}",
                t.intersections[n].arms.map(|a| a.is_some()),
                ring
            );
        }
        assert!(t.edges.iter().any(|e| e.lanes[0] >= 2) && t.edges.iter().any(|e| e.lanes[0] == 1));
    }

    #[test]
    fn lane_offsets_follow_the_drive_side() {
        let t = town();
        let e = &t.edges[0];
        assert!(e.lane_offset_m(Dir::Forward, 0, DriveSide::Right) < 0.0);
        assert!(e.lane_offset_m(Dir::Forward, 0, DriveSide::Left) > 0.0);
        let (inner, outer) = e.lane_bounds_m(Dir::Backward, 0, DriveSide::Right);
        assert!(
            (inner - e.divider_gap_m * 0.5).abs() < 1e-12 && (outer - inner - e.lane_width_m).abs() < 1e-12
        );
    }
}
