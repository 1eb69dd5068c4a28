//! Lane-level routes through the town: lane centrelines along edges (with lane changes), lane
//! connectors through intersections, and the resulting drivable [`Path`] with a speed limit
//! from its curvature.

use super::geom2::{hermite, wrap_angle, Polyline2, V2};
use super::rng::SynthRng;
use super::road_graph::{Dir, Town};

/// Lateral acceleration drivers accept in curves, m/s².
pub const LATERAL_ACCEL_MPS2: f64 = 2.0;
/// Comfortable deceleration used to anticipate curves, m/s².
pub const COMFORT_DECEL_MPS2: f64 = 1.5;

/// A lane of an edge in one driving direction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct LaneRef {
    /// The edge.
    pub edge: usize,
    /// The direction of travel.
    pub dir: Dir,
    /// Lane index, 0 next to the road divider.
    pub lane: usize,
}

/// Turn at an intersection, relative to the direction of travel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Turn {
    /// Straight on.
    Straight,
    /// A turn across the kerb side (right in right-hand traffic).
    Near,
    /// A turn across the oncoming lanes (left in right-hand traffic).
    Far,
}

/// Where a lane's traversal starts/ends, and where it goes next.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Exit {
    /// The intersection at the lane's end.
    pub node: usize,
    /// The arm taken out of it.
    pub arm: usize,
    /// The next edge.
    pub edge: usize,
    /// Direction on the next edge.
    pub dir: Dir,
    /// The turn.
    pub turn: Turn,
}

/// Point on the lane at travel distance `u` (from the lane's start) with lateral offset `offset`.
pub fn lane_point(town: &Town, edge: usize, dir: Dir, offset_m: f64, u_m: f64) -> V2 {
    let e = &town.edges[edge];
    let s = if dir == Dir::Forward { u_m } else { e.length_m() - u_m };
    e.centerline.offset_point(s, offset_m)
}

/// Unit heading of travel on `edge` in `dir` at travel distance `u`.
pub fn lane_heading(town: &Town, edge: usize, dir: Dir, u_m: f64) -> V2 {
    let e = &town.edges[edge];
    let s = if dir == Dir::Forward { u_m } else { e.length_m() - u_m };
    let t = e.centerline.sample(s).1;
    if dir == Dir::Forward {
        t
    } else {
        -t
    }
}

/// The intersection and arm at the end of travel along `edge` in `dir`.
pub fn end_node(town: &Town, edge: usize, dir: Dir) -> (usize, usize) {
    let e = &town.edges[edge];
    if dir == Dir::Forward {
        e.to
    } else {
        e.from
    }
}

/// All exits from the end of `edge` travelled in `dir` (no U-turns).
pub fn exits(town: &Town, edge: usize, dir: Dir) -> Vec<Exit> {
    let (node, arm_in) = end_node(town, edge, dir);
    let mut out = Vec::new();
    for k in 0..4 {
        if k == arm_in {
            continue;
        }
        let Some(a) = town.intersections[node].arms[k] else { continue };
        let rel = (k + 4 - arm_in) % 4;
        let left_turn = rel == 3;
        let turn = match rel {
            2 => Turn::Straight,
            _ => {
                let near_is_left = town.drive == super::road_graph::DriveSide::Left;
                if left_turn == near_is_left {
                    Turn::Near
                } else {
                    Turn::Far
                }
            }
        };
        out.push(Exit {
            node,
            arm: k,
            edge: a.edge,
            dir: if a.at_start { Dir::Forward } else { Dir::Backward },
            turn,
        });
    }
    out
}

/// The lane to be in before (or to land in after) a turn, given the current lane.
pub fn lane_for_turn(town: &Town, edge: usize, dir: Dir, turn: Turn, current: usize) -> usize {
    let n = town.edges[edge].drivable_lanes(dir);
    match turn {
        Turn::Near => n - 1,
        Turn::Far => 0,
        Turn::Straight => current.min(n - 1),
    }
}

/// The lane connector curve from the end of lane `from` to the start of lane `to`, about 1 m apart.
pub fn connector_points(town: &Town, from: LaneRef, to: LaneRef) -> Vec<V2> {
    let ef = &town.edges[from.edge];
    let off_f = ef.lane_offset_m(from.dir, from.lane, town.drive);
    let p0 = lane_point(town, from.edge, from.dir, off_f, ef.length_m());
    let h0 = lane_heading(town, from.edge, from.dir, ef.length_m());
    let et = &town.edges[to.edge];
    let off_t = et.lane_offset_m(to.dir, to.lane, town.drive);
    let p1 = lane_point(town, to.edge, to.dir, off_t, 0.0);
    let h1 = lane_heading(town, to.edge, to.dir, 0.0);
    let chord = p0.dist(p1);
    let turning = h0.dot(h1) < 0.7;
    let k = if turning { 1.17 } else { 1.0 };
    let n = (chord.ceil() as usize).max(4);
    hermite(p0, h0 * (chord * k), p1, h1 * (chord * k), n)
}

fn smoothstep(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// A drivable path: a dense polyline with headings and a curvature speed limit.
#[derive(Clone, Debug)]
pub struct Path {
    line: Polyline2,
    limit_mps: Vec<f64>,
    step_m: f64,
    /// The edges the path runs along, in order.
    pub edges: Vec<usize>,
}

impl Path {
    /// A path through `pts` for a driver who likes `desired_mps`.
    pub fn new(pts: Vec<V2>, desired_mps: f64, edges: Vec<usize>) -> Self {
        let step_m = 0.5;
        let line = Polyline2::new(pts).resampled(step_m);
        let p = line.points();
        let n = p.len();
        let heading: Vec<f64> =
            (0..n).map(|i| (p[(i + 1).min(n - 1)] - p[i.saturating_sub(1)]).angle()).collect();
        let w = 4;
        let mut limit: Vec<f64> = (0..n)
            .map(|i| {
                let (a, b) = (i.saturating_sub(w), (i + w).min(n - 1));
                let ds = (b - a) as f64 * step_m;
                let kappa = if ds > 0.0 { wrap_angle(heading[b] - heading[a]).abs() / ds } else { 0.0 };
                if kappa > 1e-6 {
                    desired_mps.min((LATERAL_ACCEL_MPS2 / kappa).sqrt())
                } else {
                    desired_mps
                }
            })
            .collect();
        for i in (0..n.saturating_sub(1)).rev() {
            let reach = (limit[i + 1] * limit[i + 1] + 2.0 * COMFORT_DECEL_MPS2 * step_m).sqrt();
            limit[i] = limit[i].min(reach);
        }
        Path { line, limit_mps: limit, step_m, edges }
    }

    /// Length, metres.
    pub fn length_m(&self) -> f64 {
        self.line.length()
    }

    /// Position and heading (radians) at arc length `s_m`.
    pub fn pose_at(&self, s_m: f64) -> (V2, f64) {
        let (p, t) = self.line.sample(s_m);
        (p, t.angle())
    }

    /// Position at arc length `s_m`.
    pub fn point_at(&self, s_m: f64) -> V2 {
        self.line.sample(s_m).0
    }

    /// Speed limit at arc length `s_m`, m/s.
    pub fn limit_at(&self, s_m: f64) -> f64 {
        let i = ((s_m / self.step_m).round().max(0.0) as usize).min(self.limit_mps.len().saturating_sub(1));
        self.limit_mps.get(i).copied().unwrap_or(0.0)
    }
}

/// Builds a route of at least `min_length_m` starting on lane `start` at travel distance `u0_m`.
pub fn build_route(
    town: &Town,
    rng: &mut SynthRng,
    start: LaneRef,
    u0_m: f64,
    min_length_m: f64,
    desired_mps: f64,
) -> Path {
    let mut pts: Vec<V2> = Vec::new();
    let mut edges = Vec::new();
    let mut cur = start;
    let mut u = u0_m;
    let mut length = 0.0;
    let pick_exit = |rng: &mut SynthRng, edge: usize, dir: Dir| {
        let ex = exits(town, edge, dir);
        let weights: Vec<f64> = ex
            .iter()
            .map(|x| match x.turn {
                Turn::Straight => 0.5,
                _ => 0.25,
            })
            .collect();
        ex.get(rng.weighted(&weights)).copied()
    };
    let mut exit = pick_exit(rng, cur.edge, cur.dir);
    loop {
        edges.push(cur.edge);
        let e = &town.edges[cur.edge];
        let len = e.length_m();
        let target = exit.map_or(cur.lane, |x| lane_for_turn(town, cur.edge, cur.dir, x.turn, cur.lane));
        let (o1, o2) =
            (e.lane_offset_m(cur.dir, cur.lane, town.drive), e.lane_offset_m(cur.dir, target, town.drive));
        let changes = cur.lane.abs_diff(target) as f64;
        let ub = len - 22.0;
        let ua = (ub - 30.0 * changes).max(u + 5.0);
        let do_change = changes > 0.0 && ub - ua >= 12.0;
        let offset =
            |uu: f64| if do_change { o1 + (o2 - o1) * smoothstep((uu - ua) / (ub - ua)) } else { o1 };
        for uu in Polyline2::stations(u, len, 1.0) {
            pts.push(lane_point(town, cur.edge, cur.dir, offset(uu), uu));
        }
        length += len - u;
        let lane_at_end = if do_change { target } else { cur.lane };
        let Some(x) = exit else { break };
        if length >= min_length_m {
            break;
        }
        let next_exit = pick_exit(rng, x.edge, x.dir);
        let landing_turn = x.turn;
        let mut landing = lane_for_turn(town, x.edge, x.dir, landing_turn, lane_at_end);
        if let (Turn::Straight, Some(nx)) = (landing_turn, next_exit) {
            // Going straight: land in a lane suited to the next turn when the edge is short.
            if town.edges[x.edge].length_m() < 60.0 {
                landing = lane_for_turn(town, x.edge, x.dir, nx.turn, landing);
            }
        }
        let from = LaneRef { edge: cur.edge, dir: cur.dir, lane: lane_at_end };
        let to = LaneRef { edge: x.edge, dir: x.dir, lane: landing };
        let conn = connector_points(town, from, to);
        length += Polyline2::new(conn.clone()).length();
        pts.extend(conn.into_iter().skip(1));
        cur = to;
        u = 1.0;
        exit = next_exit;
    }
    Path::new(pts, desired_mps, edges)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::geom2::point_in_polygon;
    use crate::data::synth::layout::Layout;
    use crate::data::synth::rng::Stream;
    use crate::data::synth::road_graph::{DriveSide, TownParams};

    #[test]
    fn routes_stay_on_the_road_and_slow_down_in_turns() {
        for drive in [DriveSide::Right, DriveSide::Left] {
            let mut rng = SynthRng::new(3, Stream::Town(0));
            let town = Town::generate(&mut rng, "x", drive, TownParams::default());
            let layout = Layout::of(&town);
            let start = LaneRef { edge: 0, dir: Dir::Forward, lane: 0 };
            let path = build_route(&town, &mut rng, start, 5.0, 800.0, 12.0);
            assert!(path.length_m() >= 800.0);
            let rings: Vec<Vec<V2>> = (0..town.edges.len())
                .map(|e| layout.road_ring(e))
                .chain(layout.intersection_rings.iter().cloned())
                .collect();
            let mut s = 0.0;
            let mut min_limit = f64::INFINITY;
            while s < path.length_m() {
                let p = path.point_at(s);
                assert!(
                    rings.iter().any(|r| point_in_polygon(p, r)),
                    "{drive:?}: route leaves the road at s={s}"
                );
                min_limit = min_limit.min(path.limit_at(s));
                s += 2.0;
            }
            assert!(min_limit < 9.0, "no slowing for turns: {min_limit}");
        }
    }
}
