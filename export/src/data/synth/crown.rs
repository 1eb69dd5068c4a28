//! Road crowns: the height of the carriageway above its gutters.
//!
//! Real carriageways are not flat: they fall from the middle to the gutters by a cross slope of
//! 1-3 % so that rain runs off (the real Argoverse 2 sweep in `../shared/data` has its gutters
//! 0.2 m below the ego's lane, and the sidewalk beside them level with it). A flat world lets a
//! model learn "z = 0 is road, z > 0.1 is sidewalk", which fails on such a road: the sidewalk,
//! at the lane's height, reads as road and the boundary lands on the walls behind it.
//!
//! Each road edge draws a cross slope ([`CROSS_SLOPE`]); its carriageway rises from both curbs
//! (height 0, where the curbs and sidewalks stand as before) to the middle line between them, at
//! `slope x half width`, tapered to flat over [`TAPER_M`] at the edge's ends (intersections
//! stay flat). [`RoadSurface`] meshes the crowned carriageways and answers the road height at a
//! point, so that paint, vehicles and the ego (whose frame's origin is on the ground below its
//! rear axle) sit on the surface.

use parry3d::math::Vector;

use super::geom2::V2;
use super::layout::{Layout, RoadStrip};
use super::material::{Material, Surface};
use super::mesh::{MeshBuilder, TaggedMesh};
use super::raycast::SceneView;
use super::rng::SynthRng;
use lidar2map::Result;

/// Range of the cross slopes drawn per road edge (fall per metre from the middle to the curbs).
pub const CROSS_SLOPE: (f64, f64) = (0.01, 0.03);
/// Length over which a crown grows from flat at an edge's end to its full height, metres.
pub const TAPER_M: f64 = 15.0;
/// Highest point a height query starts from, metres (above any crown).
const QUERY_TOP_M: f32 = 2.0;

/// Crown heights of one carriageway: its middle line and the height there per station.
#[derive(Clone, Debug, PartialEq)]
pub struct Crown {
    /// Middle line between the curbs (one point per station of the road strip).
    pub middle: Vec<V2>,
    /// Height of the middle line above the gutters per station, metres.
    pub height_m: Vec<f64>,
}

impl Crown {
    /// The crown of `road` at cross slope `slope`: `slope x half width` at each station, tapered
    /// by a smoothstep over [`TAPER_M`] from each end.
    pub fn of(road: &RoadStrip, slope: f64) -> Crown {
        let n = road.left.len().min(road.right.len());
        let middle: Vec<V2> = (0..n).map(|i| (road.left[i] + road.right[i]) * 0.5).collect();
        let mut s = vec![0.0; n];
        for i in 1..n {
            s[i] = s[i - 1] + middle[i].dist(middle[i - 1]);
        }
        let len = s.last().copied().unwrap_or(0.0);
        let height_m = (0..n)
            .map(|i| {
                let t = (s[i].min(len - s[i]) / TAPER_M).clamp(0.0, 1.0);
                let taper = t * t * (3.0 - 2.0 * t);
                slope * 0.5 * road.left[i].dist(road.right[i]) * taper
            })
            .collect();
        Crown { middle, height_m }
    }

    /// A flat carriageway.
    pub fn flat(road: &RoadStrip) -> Crown {
        Crown::of(road, 0.0)
    }

    /// The largest height, metres.
    pub fn peak_m(&self) -> f64 {
        self.height_m.iter().copied().fold(0.0, f64::max)
    }
}

/// The carriageways of a town with their crowns, meshed, and the road height at a point.
#[derive(Debug)]
pub struct RoadSurface {
    /// One crown per road strip of the layout (same order).
    pub crowns: Vec<Crown>,
    /// Carriageways and intersections only (no curbs, paint or scenery), for height queries.
    mesh: Option<TaggedMesh>,
}

impl RoadSurface {
    /// Draws a cross slope per road edge of `layout` from `rng` and builds the surface.
    pub fn crowned(layout: &Layout, rng: &mut SynthRng) -> Result<Self> {
        let crowns =
            layout.roads.iter().map(|r| Crown::of(r, rng.uniform(CROSS_SLOPE.0, CROSS_SLOPE.1))).collect();
        Self::with_crowns(layout, crowns)
    }

    /// Every carriageway flat (height 0).
    pub fn flat(layout: &Layout) -> Result<Self> {
        Self::with_crowns(layout, layout.roads.iter().map(Crown::flat).collect())
    }

    fn with_crowns(layout: &Layout, crowns: Vec<Crown>) -> Result<Self> {
        let mut mb = MeshBuilder::new();
        mesh_carriageways(layout, &crowns, &mut mb);
        Ok(RoadSurface { crowns, mesh: mb.build()? })
    }

    /// Height of the road surface at `p`, metres: 0 off the carriageways and intersections.
    pub fn height_m(&self, p: V2) -> f64 {
        let Some(mesh) = &self.mesh else { return 0.0 };
        let view = SceneView { statics: mesh, ground: None, movers: None };
        let origin = Vector::new(p.x as f32, p.y as f32, QUERY_TOP_M);
        view.cast(origin, Vector::new(0.0, 0.0, -1.0), 2.0 * QUERY_TOP_M)
            .map_or(0.0, |h| f64::from(QUERY_TOP_M - h.range_m))
    }

    /// Meshes the carriageways (asphalt) into `mb`.
    pub fn mesh_into(&self, layout: &Layout, mb: &mut MeshBuilder) {
        mesh_carriageways(layout, &self.crowns, mb);
    }
}

fn mesh_carriageways(layout: &Layout, crowns: &[Crown], mb: &mut MeshBuilder) {
    let asphalt = Surface::of(Material::Asphalt);
    for (r, c) in layout.roads.iter().zip(crowns) {
        let gutter = vec![0.0; c.middle.len()];
        mb.strip_varying(&r.left, &c.middle, &gutter, &c.height_m, asphalt);
        mb.strip_varying(&c.middle, &r.right, &c.height_m, &gutter, asphalt);
    }
    for ring in &layout.intersection_rings {
        mb.polygon(ring, 0.0, asphalt);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::rng::Stream;
    use crate::data::synth::road_graph::DriveSide;
    use crate::data::synth::road_graph::{Town, TownParams};

    fn town() -> (Town, Layout) {
        let mut rng = SynthRng::new(5, Stream::Town(0));
        let town = Town::generate(
            &mut rng,
            "boston-seaport",
            DriveSide::Right,
            TownParams { grid: (3, 3), ..TownParams::default() },
        );
        let layout = Layout::of(&town);
        (town, layout)
    }

    #[test]
    fn crowns_rise_from_the_curbs_to_the_middle_and_flatten_at_the_ends() {
        let (_, layout) = town();
        let mut rng = SynthRng::new(5, Stream::Crown(0));
        let surface = RoadSurface::crowned(&layout, &mut rng).unwrap();
        for (r, c) in layout.roads.iter().zip(&surface.crowns) {
            let n = c.middle.len();
            assert!(c.height_m[0].abs() < 1e-9 && c.height_m[n - 1].abs() < 1e-9, "flat at the ends");
            let mid = n / 2;
            let half = 0.5 * r.left[mid].dist(r.right[mid]);
            let slope = c.height_m[mid] / half;
            let long = c.middle[0].dist(c.middle[n - 1]) > 2.0 * TAPER_M + 5.0;
            if long {
                assert!(
                    (CROSS_SLOPE.0 - 1e-9..=CROSS_SLOPE.1 + 1e-9).contains(&slope),
                    "cross slope {slope} outside {CROSS_SLOPE:?}"
                );
                // The surface itself: the middle at the crown's height, the curb side at 0 and
                // halfway between them at half of it.
                let h = c.height_m[mid];
                let at = |p: V2| surface.height_m(p);
                assert!((at(c.middle[mid]) - h).abs() < 0.005, "middle {} vs {h}", at(c.middle[mid]));
                let near_curb = r.left[mid] + (c.middle[mid] - r.left[mid]) * 0.02;
                assert!(at(near_curb) < 0.05 * h + 0.005);
                let halfway = (r.left[mid] + c.middle[mid]) * 0.5;
                assert!((at(halfway) - 0.5 * h).abs() < 0.01, "halfway {} vs {}", at(halfway), 0.5 * h);
            }
        }
        assert!(surface.crowns.iter().any(|c| c.peak_m() > 0.05), "some crown is over 5 cm high");
    }

    #[test]
    fn crowns_are_deterministic_per_seed_and_the_flat_surface_is_flat() {
        let (_, layout) = town();
        let a = RoadSurface::crowned(&layout, &mut SynthRng::new(5, Stream::Crown(0))).unwrap();
        let b = RoadSurface::crowned(&layout, &mut SynthRng::new(5, Stream::Crown(0))).unwrap();
        let c = RoadSurface::crowned(&layout, &mut SynthRng::new(6, Stream::Crown(0))).unwrap();
        assert_eq!(a.crowns, b.crowns);
        assert_ne!(a.crowns, c.crowns);
        let flat = RoadSurface::flat(&layout).unwrap();
        let p = flat.crowns[0].middle[flat.crowns[0].middle.len() / 2];
        assert_eq!(flat.height_m(p), 0.0);
        assert_eq!(flat.height_m(V2::new(-1e4, -1e4)), 0.0, "off the roads");
    }
}
