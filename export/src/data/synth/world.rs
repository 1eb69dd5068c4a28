//! The static 3D world of a town: ground, carriageways, curbs, sidewalks, paint (thin raised
//! strips with their own material, so rays hit them), and the scenery behind the sidewalks.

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
pub const PAINT_Z_M: f64 = 0.005;

/// The lawn plane under the town (ray-cast analytically, see [`GroundPlane`]).
pub fn ground_plane() -> GroundPlane {
    GroundPlane { z_m: GROUND_Z_M as f32, surface: Surface::of(Material::Grass) }
}

/// Draws the condition of every marking of `layout` (indexed by [`super::layout::PaintPiece::marking`]).
pub fn draw_markings(layout: &Layout, mix: &PaintMix, rng: &mut SynthRng) -> Vec<MarkingCondition> {
    (0..layout.markings).map(|_| MarkingCondition::draw(mix, rng)).collect()
}

/// Meshes the town's ground surfaces (everything in `layout`) into `mb`, every marking new.
pub fn mesh_ground(layout: &Layout, mb: &mut MeshBuilder) {
    mesh_ground_with(layout, &[], mb)
}

/// Meshes the town's ground surfaces into `mb`, each marking's paint in its condition
/// (`markings[piece.marking]`; a marking without one is new), one segment per layout station.
pub fn mesh_ground_with(layout: &Layout, markings: &[MarkingCondition], mb: &mut MeshBuilder) {
    let asphalt = Surface::of(Material::Asphalt);
    for r in &layout.roads {
        mb.strip(&r.left, &r.right, 0.0, 0.0, asphalt);
    }
    for ring in &layout.intersection_rings {
        mb.polygon(ring, 0.0, asphalt);
    }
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
            mb.strip(&p.left[i - 1..=i], &p.right[i - 1..=i], PAINT_Z_M, PAINT_Z_M, seg);
        }
    }
}

/// Builds the static world mesh (ground surfaces and scenery) with its BVH, every marking new;
/// the lawn plane under it is [`ground_plane`].
pub fn build_static_world(layout: &Layout, scenery: &Scenery) -> Result<TaggedMesh> {
    build_static_world_with(layout, &[], scenery)
}

/// [`build_static_world`] with each marking in its condition (see [`mesh_ground_with`]).
pub fn build_static_world_with(
    layout: &Layout,
    markings: &[MarkingCondition],
    scenery: &Scenery,
) -> Result<TaggedMesh> {
    let mut mb = MeshBuilder::new();
    mesh_ground_with(layout, markings, &mut mb);
    scenery.mesh(&mut mb);
    mb.build()?.ok_or_else(|| Error::Internal("synthetic world has no triangles".into()))
}
