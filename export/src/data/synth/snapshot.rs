//! One instant of a generated town, for benchmarks and tests: the static world (crowned roads),
//! the parked vehicles as actors, and the ego on a lane with its sensors.

use super::actors::park_vehicles;
use super::config::LOCATIONS;
use super::crown::RoadSurface;
use super::ego;
use super::layout::Layout;
use super::mesh::{MeshBuilder, TaggedMesh};
use super::raycast::SceneView;
use super::rng::{Stream, SynthRng};
use super::road_graph::{Dir, Town, TownParams};
use super::route::{lane_heading, lane_point};
use super::scenery::Scenery;
use super::traffic::ActorState;
use lidar2map::pose::Pose;
use lidar2map::Result;

/// A town at one instant with the ego placed on a lane.
#[derive(Debug)]
pub struct Snapshot {
    /// The town plan.
    pub town: Town,
    /// Static world mesh.
    pub statics: TaggedMesh,
    /// Parked vehicles near the ego.
    pub movers: Option<TaggedMesh>,
    /// `world_from_ego`.
    pub world_from_ego: Pose,
}

impl Snapshot {
    /// Town `location` (index into [`LOCATIONS`]) of `seed`, ego in the middle of edge 0.
    pub fn new(seed: u64, location: usize, grid: (usize, usize)) -> Result<Self> {
        let (name, drive) = LOCATIONS[location.min(LOCATIONS.len() - 1)];
        let mut rng = SynthRng::new(seed, Stream::Town(location as u64));
        let town = Town::generate(&mut rng, name, drive, TownParams { grid, ..TownParams::default() });
        let layout = Layout::of(&town);
        let scenery = Scenery::generate(&town, &mut rng);
        let parked = park_vehicles(&town, &mut rng);
        let surface =
            RoadSurface::crowned(&layout, &mut SynthRng::new(seed, Stream::Crown(location as u64)))?;
        let statics = super::world::build_static_world(&layout, &surface, &scenery)?;
        let e = &town.edges[0];
        let u = e.length_m() * 0.5;
        let pos = lane_point(&town, 0, Dir::Forward, e.lane_offset_m(Dir::Forward, 0, town.drive), u);
        let yaw = lane_heading(&town, 0, Dir::Forward, u).angle();
        let world_from_ego =
            ego::world_from_ego_on(&ActorState { pos, yaw_rad: yaw, speed_mps: 0.0 }, &surface);
        let mut mb = MeshBuilder::new();
        for (i, p) in parked.iter().enumerate() {
            if p.pos.dist(pos) < 95.0 {
                p.shape.mesh(&mut mb, p.pos, surface.height_m(p.pos), p.yaw_rad, i as u32);
            }
        }
        Ok(Snapshot { town, statics, movers: mb.build()?, world_from_ego })
    }

    /// The world as the sensors see it.
    pub fn view(&self) -> SceneView<'_> {
        SceneView {
            statics: &self.statics,
            ground: Some(super::world::ground_plane()),
            movers: self.movers.as_ref(),
        }
    }

    /// `world_from_lidar` of LIDAR_TOP.
    pub fn world_from_lidar(&self) -> Pose {
        self.world_from_ego.then(&ego::ego_from_lidar())
    }
}
