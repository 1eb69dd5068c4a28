//! Traffic: vehicles following their routes with the Intelligent Driver Model (they brake for
//! whoever is on their path ahead, including crossing traffic), and pedestrians walking along
//! the sidewalks. Agent 0 is the ego vehicle.

use super::actors::{ActorKind, ActorShape};
use super::geom2::{wrap_angle, V2};
use super::rng::SynthRng;
use super::road_graph::Town;
use super::route::Path;

/// IDM maximum acceleration, m/s².
const IDM_ACCEL: f64 = 1.4;
/// IDM comfortable deceleration, m/s².
const IDM_DECEL: f64 = 2.0;
/// IDM jam distance, metres.
const IDM_GAP_M: f64 = 2.5;
/// IDM time headway, seconds.
const IDM_HEADWAY_S: f64 = 1.4;
/// How far ahead drivers look for someone on their path, metres.
const LOOKAHEAD_M: f64 = 45.0;

/// A vehicle driving a route.
#[derive(Clone, Debug)]
pub struct Driver {
    /// Its route.
    pub path: Path,
    /// Position along the route, metres.
    pub s_m: f64,
    /// Speed, m/s.
    pub v_mps: f64,
    /// Its shape.
    pub shape: ActorShape,
}

/// The state of an actor at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActorState {
    /// Box centre in the ground plane (world frame).
    pub pos: V2,
    /// Heading, radians.
    pub yaw_rad: f64,
    /// Speed, m/s.
    pub speed_mps: f64,
}

/// Simulates the drivers for `steps` steps of `dt_s`; returns the states at every step
/// (`result[step][driver]`), the first being the initial state.
pub fn simulate(drivers: &mut [Driver], steps: usize, dt_s: f64) -> Vec<Vec<ActorState>> {
    let lengths: Vec<f64> = drivers.iter().map(|d| d.shape.length_m).collect();
    let mut out = Vec::with_capacity(steps);
    for _ in 0..steps {
        let states: Vec<ActorState> = drivers
            .iter()
            .map(|d| {
                let (pos, yaw) = d.path.pose_at(d.s_m);
                ActorState { pos, yaw_rad: yaw, speed_mps: d.v_mps }
            })
            .collect();
        // Who is on whose path, and how far ahead.
        let leaders: Vec<Option<(usize, f64)>> =
            (0..drivers.len()).map(|i| find_leader(drivers, &states, i)).collect();
        for (i, d) in drivers.iter_mut().enumerate() {
            let mut lead = leaders[i];
            if let Some((j, dist)) = lead {
                if let Some((k, dist_j)) = leaders[j] {
                    // Each is on the other's path: the one nearer the conflict goes first.
                    if k == i && (dist < dist_j || (dist == dist_j && i < j)) {
                        lead = None;
                    }
                }
            }
            let v0 = d.path.limit_at(d.s_m).max(0.1);
            let free = 1.0 - (d.v_mps / v0).powi(4);
            let interaction = match lead {
                Some((j, dist)) => {
                    let gap = (dist - 0.5 * (lengths[i] + lengths[j])).max(0.1);
                    let closing = states[j].speed_mps
                        * wrap_angle(states[j].yaw_rad - states[i].yaw_rad).cos().max(0.0);
                    let dv = d.v_mps - closing;
                    let s_star = IDM_GAP_M
                        + d.v_mps * IDM_HEADWAY_S
                        + d.v_mps * dv / (2.0 * (IDM_ACCEL * IDM_DECEL).sqrt());
                    (s_star.max(0.0) / gap).powi(2)
                }
                None => 0.0,
            };
            let a = (IDM_ACCEL * (free - interaction)).max(-8.0);
            let v = (d.v_mps + a * dt_s).clamp(0.0, v0.max(0.0));
            d.s_m = (d.s_m + 0.5 * (d.v_mps + v) * dt_s).min(d.path.length_m());
            d.v_mps = if d.s_m >= d.path.length_m() { 0.0 } else { v };
        }
        out.push(states);
    }
    out
}

fn find_leader(drivers: &[Driver], states: &[ActorState], i: usize) -> Option<(usize, f64)> {
    let d = &drivers[i];
    let mut ahead = 1.0;
    while ahead <= LOOKAHEAD_M {
        let q = d.path.point_at(d.s_m + ahead);
        if d.s_m + ahead > d.path.length_m() {
            return None;
        }
        for (j, st) in states.iter().enumerate() {
            if j != i && st.pos.dist(q) < 1.7 {
                return Some((j, ahead));
            }
        }
        ahead += 1.0;
    }
    None
}

/// A pedestrian walking back and forth along a sidewalk.
#[derive(Clone, Copy, Debug)]
pub struct Walker {
    /// Its shape.
    pub shape: ActorShape,
    /// The edge whose sidewalk it walks.
    pub edge: usize,
    /// Lateral offset from the edge's centreline, metres.
    pub lateral_m: f64,
    /// Start arc length, metres.
    pub s0_m: f64,
    /// Signed walking speed along the edge, m/s (0 = standing).
    pub v_mps: f64,
    /// Heading when standing, radians.
    pub stand_yaw_rad: f64,
}

impl Walker {
    /// A random walker on a sidewalk of `edge`.
    pub fn random(town: &Town, edge: usize, rng: &mut SynthRng) -> Walker {
        let e = &town.edges[edge];
        let left = rng.chance(0.5);
        let side = if left { 1.0 } else { -1.0 };
        let hw = e.half_width_m(left, town.drive);
        let lateral_m = side * (hw + town.sidewalk_width_m * rng.uniform(0.3, 0.7));
        let moving = rng.chance(0.75);
        let v = if moving { rng.uniform(1.0, 1.6) * if rng.chance(0.5) { 1.0 } else { -1.0 } } else { 0.0 };
        Walker {
            shape: ActorShape::random(ActorKind::Pedestrian, rng),
            edge,
            lateral_m,
            s0_m: rng.uniform(6.0, (e.length_m() - 6.0).max(6.5)),
            v_mps: v,
            stand_yaw_rad: rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
        }
    }

    /// State at time `t_s` after the scene's start, and the height of the sidewalk it stands on.
    pub fn state(&self, town: &Town, t_s: f64) -> (ActorState, f64) {
        let e = &town.edges[self.edge];
        let (lo, hi) = (6.0, (e.length_m() - 6.0).max(6.5));
        let span = hi - lo;
        // Walk back and forth between the two ends (a triangle wave).
        let raw = self.s0_m - lo + self.v_mps * t_s;
        let period = 2.0 * span;
        let m = raw.rem_euclid(period);
        let (s, forward) =
            if m <= span { (lo + m, self.v_mps >= 0.0) } else { (lo + period - m, self.v_mps < 0.0) };
        let (p, tan) = e.centerline.sample(s);
        let yaw = if self.v_mps == 0.0 {
            self.stand_yaw_rad
        } else if forward {
            tan.angle()
        } else {
            (-tan).angle()
        };
        let state =
            ActorState { pos: p + tan.left() * self.lateral_m, yaw_rad: yaw, speed_mps: self.v_mps.abs() };
        (state, town.curb_height_m(self.edge, s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::rng::Stream;
    use crate::data::synth::road_graph::{Dir, DriveSide, TownParams};
    use crate::data::synth::route::{build_route, LaneRef};

    #[test]
    fn a_follower_keeps_its_distance_and_speeds_are_plausible() {
        let mut rng = SynthRng::new(9, Stream::Town(0));
        let town = Town::generate(&mut rng, "x", DriveSide::Right, TownParams::default());
        let start = LaneRef { edge: 0, dir: Dir::Forward, lane: 0 };
        let fast = build_route(&town, &mut rng, start, 1.0, 600.0, 13.0);
        // The same route driven by a slow leader 25 m ahead.
        let slow = Path::new((0..300).map(|k| fast.point_at(k as f64 * 2.0)).collect(), 3.0, vec![]);
        let car = ActorShape::random(ActorKind::Car, &mut rng);
        let mut drivers = vec![
            Driver { path: fast, s_m: 0.0, v_mps: 12.0, shape: car },
            Driver { path: slow, s_m: 25.0, v_mps: 3.0, shape: car },
        ];
        let states = simulate(&mut drivers, 400, 0.05);
        for st in &states {
            let gap = st[0].pos.dist(st[1].pos);
            assert!(gap > car.length_m + 1.0, "follower ran into its leader: {gap} m");
            assert!(st[0].speed_mps <= 13.0 + 1e-9 && st[0].speed_mps >= 0.0);
        }
        assert!(states[399][0].speed_mps < 5.0, "the follower did not slow down");
    }

    #[test]
    fn walkers_stay_on_their_sidewalk() {
        let mut rng = SynthRng::new(9, Stream::Town(0));
        let town = Town::generate(&mut rng, "x", DriveSide::Left, TownParams::default());
        let w = Walker::random(&town, 2, &mut rng);
        let e = &town.edges[2];
        for k in 0..400 {
            let (st, z) = w.state(&town, k as f64 * 0.05);
            assert!((0.1..=0.2).contains(&z));
            assert!(st.pos.is_finite_pos());
            let near = (0..=e.length_m() as usize)
                .map(|s| e.centerline.offset_point(s as f64, w.lateral_m).dist(st.pos))
                .fold(f64::INFINITY, f64::min);
            assert!(near < 1.0);
        }
    }

    trait Finite {
        fn is_finite_pos(&self) -> bool;
    }
    impl Finite for V2 {
        fn is_finite_pos(&self) -> bool {
            self.x.is_finite() && self.y.is_finite()
        }
    }
}
