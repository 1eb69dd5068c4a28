//! The static 3D world of a town: ground, carriageways (crowned, see [`super::crown`]), curbs,
//! sidewalks, paint (thin raised strips with their own material, so rays hit them), and the
//! scenery behind the sidewalks.

use super::crown::RoadSurface;
use super::geom2::V2;
use super::layout::{Layout, PaintColour};
use super::material::{MarkingCondition, Material, PaintMix, Surface};
use super::mesh::{MeshBuilder, TaggedMesh};
use super::raycast::GroundPlane;
use super::rng::SynthRng;
use super::scenery::Scenery;
use lidar2map::{Error, Result};

/// Height of the lawn / verge plane, metres (just below the carriageway at 0).
pub const GROUND_Z_M: f64 = -0.03;
/// Height of road paint above the asphalt, metres.
pub const PAINT_Z_M: f64 = 0.01;
/// Largest width of one flat piece of paint across its marking, metres: on a 3 % cross slope a
/// piece bridging the crown's ridge dips at most 3.75 mm, below [`PAINT_Z_M`].
const PAINT_ACROSS_M: f64 = 0.25;
/// Largest length of one flat piece of paint along its marking, metres.
const PAINT_ALONG_M: f64 = 2.0;

/// The lawn plane under the town (ray-cast analytically, see [`GroundPlane`]).
pub fn ground_plane() -> GroundPlane {
    GroundPlane { z_m: GROUND_Z_M as f32, surface: Surface::of(Material::Grass) }
}

/// Draws the condition of every marking of `layout` (indexed by [`super::layout::PaintPiece::marking`]).
pub fn draw_markings(layout: &Layout, mix: &PaintMix, rng: &mut SynthRng) -> Vec<MarkingCondition> {
    (0..layout.markings).map(|_| MarkingCondition::draw(mix, rng)).collect()
}

/// Meshes the town's ground surfaces (everything in `layout`) into `mb`, every marking new, the
/// carriageways as `surface` shapes them.
pub fn mesh_ground(layout: &Layout, surface: &RoadSurface, mb: &mut MeshBuilder) {
    mesh_ground_with(layout, &[], surface, mb)
}

/// Meshes the town's ground surfaces into `mb`, each marking's paint in its condition
/// (`markings[piece.marking]`; a marking without one is new), one segment per layout station,
/// [`PAINT_Z_M`] above the road surface.
pub fn mesh_ground_with(
    layout: &Layout,
    markings: &[MarkingCondition],
    surface: &RoadSurface,
    mb: &mut MeshBuilder,
) {
    surface.mesh_into(layout, mb);
    let (curb, walk) = (Surface::of(Material::Curb), Surface::of(Material::Sidewalk));
    for s in &layout.sidewalks {
        let zeros = vec![0.0; s.inner.len()];
        let ground = vec![GROUND_Z_M; s.outer.len()];
        mb.wall_varying(&s.inner, &zeros, &s.curb_height_m, curb);
        mb.strip_varying(&s.outer, &s.inner, &s.curb_height_m, &s.curb_height_m, walk);
        mb.wall_varying(&s.outer, &ground, &s.curb_height_m, curb);
    }
    for p in &layout.paint {
        let material = match p.colour {
            PaintColour::White => Material::PaintWhite,
            PaintColour::Yellow => Material::PaintYellow,
        };
        let cond = markings.get(p.marking).copied().unwrap_or(MarkingCondition::PRISTINE);
        let paint = Surface::of(material);
        let n = p.left.len().min(p.right.len());
        for i in 1..n {
            let seg = cond.surface(paint, i);
            mesh_paint_quad([p.left[i - 1], p.left[i], p.right[i], p.right[i - 1]], surface, seg, mb);
        }
    }
}

/// Paint on a crowned road: the quad `[left0, left1, right1, right0]` cut into pieces at most
/// [`PAINT_ACROSS_M`] wide and [`PAINT_ALONG_M`] long, each vertex [`PAINT_Z_M`] above the road
/// surface, so that no flat piece of paint bridges the crown's ridge below the asphalt.
fn mesh_paint_quad(q: [V2; 4], surface: &RoadSurface, seg: Surface, mb: &mut MeshBuilder) {
    let [l0, l1, r1, r0] = q;
    let along = l0.dist(l1).max(r0.dist(r1));
    let across = l0.dist(r0).max(l1.dist(r1));
    let nu = ((along / PAINT_ALONG_M).ceil() as usize).max(1);
    let nv = ((across / PAINT_ACROSS_M).ceil() as usize).max(1);
    let at = |u: f64, v: f64| {
        let l = l0 + (l1 - l0) * u;
        let r = r0 + (r1 - r0) * u;
        l + (r - l) * v
    };
    for j in 1..=nv {
        let (v0, v1) = ((j - 1) as f64 / nv as f64, j as f64 / nv as f64);
        let left: Vec<V2> = (0..=nu).map(|i| at(i as f64 / nu as f64, v0)).collect();
        let right: Vec<V2> = (0..=nu).map(|i| at(i as f64 / nu as f64, v1)).collect();
        let z = |pts: &[V2]| pts.iter().map(|&p| surface.height_m(p) + PAINT_Z_M).collect::<Vec<f64>>();
        mb.strip_varying(&left, &right, &z(&left), &z(&right), seg);
    }
}

/// Builds the static world mesh (ground surfaces and scenery) with its BVH, every marking new;
/// the lawn plane under it is [`ground_plane`].
pub fn build_static_world(layout: &Layout, surface: &RoadSurface, scenery: &Scenery) -> Result<TaggedMesh> {
    build_static_world_with(layout, &[], surface, scenery)
}

/// [`build_static_world`] with each marking in its condition (see [`mesh_ground_with`]).
pub fn build_static_world_with(
    layout: &Layout,
    markings: &[MarkingCondition],
    surface: &RoadSurface,
    scenery: &Scenery,
) -> Result<TaggedMesh> {
    let mut mb = MeshBuilder::new();
    mesh_ground_with(layout, markings, surface, &mut mb);
    scenery.mesh(&mut mb);
    mb.build()?.ok_or_else(|| Error::Internal("synthetic world has no triangles".into()))
}
