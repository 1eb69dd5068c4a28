//! Movable things: vehicles (cars, trucks, buses) and pedestrians, their realistic sizes, their
//! meshes (a few boxes each) and the nuScenes categories they are annotated with; plus the
//! vehicles parked in the parking lanes of a town.

use super::geom2::V2;
use super::material::{Material, Surface};
use super::mesh::MeshBuilder;
use super::rng::SynthRng;
use super::road_graph::{Dir, Town};

/// What an actor is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ActorKind {
    /// A passenger car.
    Car,
    /// A rigid truck.
    Truck,
    /// A rigid bus.
    Bus,
    /// An adult pedestrian.
    Pedestrian,
}

impl ActorKind {
    /// All kinds, in category-table order.
    pub const ALL: [ActorKind; 4] = [ActorKind::Car, ActorKind::Truck, ActorKind::Bus, ActorKind::Pedestrian];

    /// The nuScenes category name.
    pub fn category(self) -> &'static str {
        match self {
            ActorKind::Car => "vehicle.car",
            ActorKind::Truck => "vehicle.truck",
            ActorKind::Bus => "vehicle.bus.rigid",
            ActorKind::Pedestrian => "human.pedestrian.adult",
        }
    }

    /// The nuScenes category description.
    pub fn description(self) -> &'static str {
        match self {
            ActorKind::Car => "Vehicle designed primarily for personal use, e.g. sedans, hatch-backs, wagons, vans.",
            ActorKind::Truck => "Vehicles primarily designed to haul cargo including pick-ups, lorrys, trucks and semi-tractors.",
            ActorKind::Bus => "Rigid bus, city or coach.",
            ActorKind::Pedestrian => "An adult pedestrian moving around the cityscape.",
        }
    }

    /// Whether this is a vehicle.
    pub fn is_vehicle(self) -> bool {
        !matches!(self, ActorKind::Pedestrian)
    }
}

/// An actor's size and colours. The box is `length` along its heading, standing on the ground.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActorShape {
    /// Kind.
    pub kind: ActorKind,
    /// Length (along the heading), metres.
    pub length_m: f64,
    /// Width, metres.
    pub width_m: f64,
    /// Height, metres.
    pub height_m: f64,
    /// Main colour (body paint or shirt).
    pub rgb: [u8; 3],
    /// Second colour (trousers), pedestrians only.
    pub rgb2: [u8; 3],
}

const CAR_COLOURS: [[u8; 3]; 9] = [
    [230, 230, 228],
    [20, 22, 26],
    [140, 142, 146],
    [190, 192, 196],
    [150, 28, 30],
    [28, 52, 120],
    [60, 66, 74],
    [200, 170, 60],
    [40, 90, 60],
];
const CLOTHES: [[u8; 3]; 8] = [
    [30, 30, 34],
    [200, 200, 196],
    [40, 60, 120],
    [150, 40, 40],
    [90, 110, 70],
    [180, 150, 110],
    [70, 70, 76],
    [220, 180, 60],
];

impl ActorShape {
    /// A random actor of `kind` with a realistic size.
    pub fn random(kind: ActorKind, rng: &mut SynthRng) -> Self {
        let pick = |rng: &mut SynthRng, pal: &[[u8; 3]]| pal[rng.int(0, pal.len() - 1)];
        let (length_m, width_m, height_m) = match kind {
            ActorKind::Car => (rng.uniform(4.1, 4.95), rng.uniform(1.75, 1.95), rng.uniform(1.42, 1.7)),
            ActorKind::Truck => (rng.uniform(6.5, 9.5), rng.uniform(2.3, 2.55), rng.uniform(2.8, 3.6)),
            ActorKind::Bus => (rng.uniform(10.5, 12.5), rng.uniform(2.5, 2.6), rng.uniform(3.1, 3.4)),
            ActorKind::Pedestrian => {
                (rng.uniform(0.55, 0.8), rng.uniform(0.55, 0.75), rng.uniform(1.55, 1.92))
            }
        };
        let (rgb, rgb2) = if kind == ActorKind::Pedestrian {
            (pick(rng, &CLOTHES), pick(rng, &CLOTHES))
        } else {
            (pick(rng, &CAR_COLOURS), [0, 0, 0])
        };
        ActorShape { kind, length_m, width_m, height_m, rgb, rgb2 }
    }

    /// A random vehicle kind: mostly cars.
    pub fn random_vehicle(rng: &mut SynthRng) -> Self {
        let kind = [ActorKind::Car, ActorKind::Truck, ActorKind::Bus][rng.weighted(&[0.82, 0.12, 0.06])];
        Self::random(kind, rng)
    }

    /// Meshes the actor standing at height `base_z_m` at `pos` facing `yaw_rad`, tagged with `object`.
    pub fn mesh(&self, mb: &mut MeshBuilder, pos: V2, base_z_m: f64, yaw_rad: f64, object: u32) {
        let z = base_z_m;
        let (l, w, h) = (self.length_m, self.width_m, self.height_m);
        let paint = Surface::coloured(Material::CarPaint, self.rgb);
        let glass = Surface::of(Material::CarGlass);
        let fwd = V2::from_angle(yaw_rad);
        match self.kind {
            ActorKind::Car => {
                let body_top = 0.6 * h;
                mb.cuboid(pos, yaw_rad, l, w, z + 0.22, body_top - 0.22, paint, paint, object);
                mb.cuboid(
                    pos - fwd * (0.08 * l),
                    yaw_rad,
                    0.52 * l,
                    w - 0.12,
                    z + body_top,
                    h - body_top,
                    glass,
                    paint,
                    object,
                );
            }
            ActorKind::Truck => {
                let cab = 2.2;
                let cab_pos = pos + fwd * (l * 0.5 - cab * 0.5);
                mb.cuboid(cab_pos, yaw_rad, cab, w, z + 0.4, 0.5 * h, paint, paint, object);
                mb.cuboid(
                    cab_pos,
                    yaw_rad,
                    cab - 0.3,
                    w - 0.1,
                    z + 0.4 + 0.5 * h,
                    0.3 * h - 0.4,
                    glass,
                    paint,
                    object,
                );
                let box_len = l - cab - 0.2;
                let cargo = Surface::coloured(Material::CarPaint, [210, 210, 205]);
                mb.cuboid(
                    pos - fwd * (l * 0.5 - box_len * 0.5),
                    yaw_rad,
                    box_len,
                    w,
                    z + 0.9,
                    h - 0.9,
                    cargo,
                    cargo,
                    object,
                );
            }
            ActorKind::Bus => {
                mb.cuboid(pos, yaw_rad, l, w, z + 0.35, 1.55, paint, paint, object);
                mb.cuboid(pos, yaw_rad, l - 0.1, w - 0.04, z + 1.9, 0.8, glass, glass, object);
                mb.cuboid(pos, yaw_rad, l, w, z + 2.7, h - 2.7, paint, paint, object);
            }
            ActorKind::Pedestrian => {
                let legs = Surface::coloured(Material::Cloth, self.rgb2);
                let shirt = Surface::coloured(Material::Cloth, self.rgb);
                let skin = Surface::coloured(Material::Cloth, [196, 150, 120]);
                mb.cuboid(pos, yaw_rad, 0.28, w * 0.55, z, 0.47 * h, legs, legs, object);
                mb.cuboid(pos, yaw_rad, 0.32, w * 0.85, z + 0.47 * h, 0.38 * h, shirt, shirt, object);
                mb.ellipsoid(pos, z + h - 0.12, [0.1, 0.1, 0.12], skin, object);
            }
        }
    }
}

/// A vehicle parked in a parking lane.
#[derive(Clone, Copy, Debug)]
pub struct ParkedVehicle {
    /// Its shape.
    pub shape: ActorShape,
    /// Box centre in the ground plane.
    pub pos: V2,
    /// Heading, radians.
    pub yaw_rad: f64,
}

/// Parks vehicles along the parking lanes of `town`.
pub fn park_vehicles(town: &Town, rng: &mut SynthRng) -> Vec<ParkedVehicle> {
    let mut out = Vec::new();
    for e in &town.edges {
        for dir in [Dir::Forward, Dir::Backward] {
            if !e.parking[dir.index()] {
                continue;
            }
            let lane = e.lanes[dir.index()] - 1;
            let sign = e.side_sign(dir, town.drive);
            let lat = e.lane_offset_m(dir, lane, town.drive) + sign * 0.35;
            let mut s = 16.0;
            while s < e.length_m() - 16.0 {
                let shape =
                    ActorShape::random(if rng.chance(0.93) { ActorKind::Car } else { ActorKind::Truck }, rng);
                let sc = s + shape.length_m * 0.5;
                if sc + shape.length_m * 0.5 > e.length_m() - 16.0 {
                    break;
                }
                if rng.chance(0.65) {
                    let (p, t) = e.centerline.sample(sc);
                    let heading = if dir == Dir::Forward { t.angle() } else { (-t).angle() };
                    out.push(ParkedVehicle {
                        shape,
                        pos: p + t.left() * lat,
                        yaw_rad: heading + rng.uniform(-0.04, 0.04),
                    });
                }
                s += shape.length_m + rng.uniform(1.0, 3.5);
            }
        }
    }
    out
}
