//! Scenery behind the curbs: buildings set back from the sidewalks, trees and hedges in the
//! verges and street-light poles on the sidewalks. Placement keeps clear of every road, sidewalk and
//! intersection through a 1 m occupancy grid.

use super::geom2::V2;
use super::material::{Material, Surface};
use super::mesh::{MeshBuilder, NO_OBJECT};
use super::rng::SynthRng;
use super::road_graph::Town;

/// A box-shaped building.
#[derive(Clone, Copy, Debug)]
pub struct Building {
    /// Footprint centre.
    pub center: V2,
    /// Heading of the frontage, radians.
    pub yaw_rad: f64,
    /// Frontage length, metres.
    pub length_m: f64,
    /// Depth, metres.
    pub depth_m: f64,
    /// Height, metres.
    pub height_m: f64,
    /// Facade colour.
    pub rgb: [u8; 3],
}

/// A tree: trunk and crown.
#[derive(Clone, Copy, Debug)]
pub struct Tree {
    /// Trunk position.
    pub pos: V2,
    /// Trunk height, metres.
    pub trunk_m: f64,
    /// Crown radius, metres.
    pub crown_m: f64,
}

/// A hedge: a box of foliage along the verge.
#[derive(Clone, Copy, Debug)]
pub struct Hedge {
    /// Footprint centre.
    pub center: V2,
    /// Heading along the road, radians.
    pub yaw_rad: f64,
    /// Length, metres.
    pub length_m: f64,
    /// Depth, metres.
    pub depth_m: f64,
    /// Height, metres.
    pub height_m: f64,
}

/// A street-light pole with an arm towards the road.
#[derive(Clone, Copy, Debug)]
pub struct Pole {
    /// Foot position.
    pub pos: V2,
    /// Direction of the arm, radians.
    pub arm_yaw_rad: f64,
    /// Height, metres.
    pub height_m: f64,
    /// Height of the sidewalk it stands on, metres.
    pub base_z_m: f64,
}

/// All scenery of a town.
#[derive(Clone, Debug, Default)]
pub struct Scenery {
    /// Buildings.
    pub buildings: Vec<Building>,
    /// Trees.
    pub trees: Vec<Tree>,
    /// Poles.
    pub poles: Vec<Pole>,
    /// Hedges.
    pub hedges: Vec<Hedge>,
}

const FREE: u8 = 0;
const RESERVED: u8 = 1;
const TAKEN: u8 = 2;

/// A 1 m occupancy grid over the canvas.
#[derive(Clone, Debug)]
pub struct Occupancy {
    w: usize,
    h: usize,
    cells: Vec<u8>,
}

impl Occupancy {
    fn new(canvas_m: (f64, f64)) -> Self {
        let (w, h) = (canvas_m.0.ceil() as usize + 1, canvas_m.1.ceil() as usize + 1);
        Occupancy { w, h, cells: vec![FREE; w * h] }
    }

    fn idx(&self, p: V2) -> Option<usize> {
        if p.x < 0.0 || p.y < 0.0 {
            return None;
        }
        let (x, y) = (p.x as usize, p.y as usize);
        (x < self.w && y < self.h).then_some(y * self.w + x)
    }

    fn mark(&mut self, p: V2, v: u8) {
        if let Some(i) = self.idx(p) {
            self.cells[i] = self.cells[i].max(v);
        }
    }

    /// Whether the point is off every road and building (outside the canvas counts as taken).
    fn free(&self, p: V2) -> bool {
        self.idx(p).is_some_and(|i| self.cells[i] == FREE)
    }

    /// Samples a rotated rectangle every half metre.
    fn rect_points(center: V2, yaw: f64, length: f64, depth: f64) -> Vec<V2> {
        let (f, l) = (V2::from_angle(yaw), V2::from_angle(yaw).left());
        let (nl, nd) = ((length / 0.5).ceil() as usize, (depth / 0.5).ceil() as usize);
        let mut pts = Vec::with_capacity((nl + 1) * (nd + 1));
        for i in 0..=nl {
            for j in 0..=nd {
                let a = -length * 0.5 + length * i as f64 / nl as f64;
                let b = -depth * 0.5 + depth * j as f64 / nd as f64;
                pts.push(center + f * a + l * b);
            }
        }
        pts
    }
}

/// Marks every road, sidewalk and intersection (with a margin) as reserved.
fn reserve_roads(town: &Town, occ: &mut Occupancy) {
    let sw = town.sidewalk_width_m;
    for e in &town.edges {
        let (hl, hr) = (e.half_width_m(true, town.drive), e.half_width_m(false, town.drive));
        let mut s = 0.0;
        while s <= e.length_m() {
            let mut lat = -(hr + sw + 0.8);
            while lat <= hl + sw + 0.8 {
                occ.mark(e.centerline.offset_point(s, lat), RESERVED);
                lat += 0.5;
            }
            s += 0.5;
        }
    }
    for n in &town.intersections {
        let widest = (0..4)
            .filter_map(|k| n.arms[k].map(|a| &town.edges[a.edge]))
            .map(|e| e.half_width_m(true, town.drive).max(e.half_width_m(false, town.drive)))
            .fold(0.0, f64::max);
        let r = (n.radius_m.powi(2) + (widest + sw).powi(2)).sqrt() + 1.0;
        let mut y = -r;
        while y <= r {
            let mut x = -r;
            while x <= r {
                if x * x + y * y <= r * r {
                    occ.mark(n.center + V2::new(x, y), RESERVED);
                }
                x += 0.5;
            }
            y += 0.5;
        }
    }
}

const FACADES: [[u8; 3]; 8] = [
    [182, 164, 140],
    [150, 150, 155],
    [196, 188, 170],
    [140, 96, 80],
    [120, 130, 140],
    [210, 205, 195],
    [168, 120, 96],
    [98, 104, 112],
];

impl Scenery {
    /// Places scenery along every edge of `town`.
    pub fn generate(town: &Town, rng: &mut SynthRng) -> Scenery {
        let mut occ = Occupancy::new(town.canvas_m);
        reserve_roads(town, &mut occ);
        let mut out = Scenery::default();
        let sw = town.sidewalk_width_m;
        for e in &town.edges {
            let len = e.length_m();
            for left in [true, false] {
                let side = if left { 1.0 } else { -1.0 };
                let hw = e.half_width_m(left, town.drive);
                // Poles on the sidewalk near the curb.
                let mut s = rng.uniform(8.0, 20.0);
                while s < len - 8.0 {
                    let (p, t) = e.centerline.sample(s);
                    let pos = p + t.left() * (side * (hw + 0.6));
                    let arm_dir = t.left() * (-side);
                    let h0 = town.intersections[e.from.0].curb_height_m;
                    let h1 = town.intersections[e.to.0].curb_height_m;
                    out.poles.push(Pole {
                        pos,
                        arm_yaw_rad: arm_dir.angle(),
                        height_m: rng.uniform(6.0, 8.0),
                        base_z_m: h0 + (h1 - h0) * s / len,
                    });
                    s += rng.uniform(25.0, 40.0);
                }
                // Trees in the verge just behind the sidewalk.
                let mut s = rng.uniform(4.0, 12.0);
                while s < len - 4.0 {
                    let pos = e.centerline.offset_point(s, side * (hw + sw + 1.3));
                    if occ.free(pos) && rng.chance(0.7) {
                        let crown = rng.uniform(1.6, 3.0);
                        out.trees.push(Tree { pos, trunk_m: rng.uniform(2.0, 3.2), crown_m: crown });
                        for q in Occupancy::rect_points(pos, 0.0, 2.0, 2.0) {
                            occ.mark(q, TAKEN);
                        }
                    } else if rng.chance(0.5) {
                        // Where there is no tree, often a hedge along the verge (LiDAR sees
                        // vegetation at curb height, as on real roads).
                        let length = rng.uniform(3.0, 9.0);
                        let depth = rng.uniform(0.7, 1.4);
                        let (p, t) = e.centerline.sample((s + length * 0.5).min(len));
                        let center = p + t.left() * (side * (hw + sw + 0.9 + depth * 0.5));
                        let pts = Occupancy::rect_points(center, t.angle(), length, depth);
                        if pts.iter().all(|q| occ.free(*q)) {
                            out.hedges.push(Hedge {
                                center,
                                yaw_rad: t.angle(),
                                length_m: length,
                                depth_m: depth,
                                height_m: rng.uniform(0.6, 1.8),
                            });
                            for q in pts {
                                occ.mark(q, TAKEN);
                            }
                        }
                    }
                    s += rng.uniform(8.0, 15.0);
                }
                // Buildings set back from the verge.
                let mut s = rng.uniform(2.0, 10.0);
                while s < len {
                    let length = rng.uniform(8.0, 26.0);
                    let depth = rng.uniform(8.0, 20.0);
                    let setback = rng.uniform(3.0, 7.0);
                    let (p, t) = e.centerline.sample(s + length * 0.5);
                    let center = p + t.left() * (side * (hw + sw + setback + depth * 0.5));
                    let yaw = t.angle();
                    let pts = Occupancy::rect_points(center, yaw, length + 1.0, depth + 1.0);
                    if pts.iter().all(|q| occ.free(*q)) {
                        let tall = rng.chance(0.2);
                        out.buildings.push(Building {
                            center,
                            yaw_rad: yaw,
                            length_m: length,
                            depth_m: depth,
                            height_m: if tall { rng.uniform(18.0, 40.0) } else { rng.uniform(4.0, 14.0) },
                            rgb: FACADES[rng.int(0, FACADES.len() - 1)],
                        });
                        for q in pts {
                            occ.mark(q, TAKEN);
                        }
                    }
                    s += length + rng.uniform(1.0, 9.0);
                }
            }
        }
        out
    }

    /// Meshes the scenery into `mb`.
    pub fn mesh(&self, mb: &mut MeshBuilder) {
        for b in &self.buildings {
            let wall = Surface::coloured(Material::Wall, b.rgb);
            let roof = Surface::coloured(Material::Wall, [110, 104, 100]);
            mb.cuboid(b.center, b.yaw_rad, b.length_m, b.depth_m, -0.05, b.height_m, wall, roof, NO_OBJECT);
            // A band of windows on each floor above the ground floor, slightly proud of the facade.
            let glass = Surface::of(Material::Window);
            let mut z = 3.2;
            while z + 1.6 < b.height_m {
                mb.cuboid(
                    b.center,
                    b.yaw_rad,
                    b.length_m + 0.06,
                    b.depth_m - 1.0,
                    z,
                    1.3,
                    glass,
                    glass,
                    NO_OBJECT,
                );
                z += 3.2;
            }
        }
        let (bark, leaves) = (Surface::of(Material::Bark), Surface::of(Material::Foliage));
        for t in &self.trees {
            mb.cuboid(
                t.pos,
                0.0,
                0.3,
                0.3,
                super::world::GROUND_Z_M,
                t.trunk_m + t.crown_m * 0.5,
                bark,
                bark,
                NO_OBJECT,
            );
            let r = t.crown_m;
            mb.ellipsoid(t.pos, t.trunk_m + r * 0.8, [r, r, r * 0.85], leaves, NO_OBJECT);
        }
        for h in &self.hedges {
            mb.cuboid(
                h.center,
                h.yaw_rad,
                h.length_m,
                h.depth_m,
                super::world::GROUND_Z_M,
                h.height_m,
                leaves,
                leaves,
                NO_OBJECT,
            );
        }
        let metal = Surface::of(Material::Metal);
        for p in &self.poles {
            mb.cuboid(p.pos, 0.0, 0.18, 0.18, p.base_z_m, p.height_m, metal, metal, NO_OBJECT);
            let d = V2::from_angle(p.arm_yaw_rad);
            mb.cuboid(
                p.pos + d * 0.9,
                p.arm_yaw_rad,
                1.8,
                0.12,
                p.base_z_m + p.height_m - 0.15,
                0.12,
                metal,
                metal,
                NO_OBJECT,
            );
        }
    }
}
