//! Ray casting against the world: the static town mesh plus the movable actors of one instant,
//! each a parry3d [`TriMesh`](parry3d::shape::TriMesh) with its own BVH.

use parry3d::math::Vector;
use parry3d::query::Ray;
use parry3d::shape::CompositeShapeRef;

use super::material::Surface;
use super::mesh::TaggedMesh;

/// What a ray hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance along the (unit) ray, metres.
    pub range_m: f32,
    /// Unit surface normal, facing the ray's origin.
    pub normal: Vector,
    /// The surface hit.
    pub surface: Surface,
    /// The object hit ([`super::mesh::NO_OBJECT`] for scenery).
    pub object: u32,
}

/// An infinite horizontal plane under everything (lawns, verges), intersected analytically:
/// one huge triangle pair in the BVH would make every ray visit its oversized nodes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundPlane {
    /// Height, metres.
    pub z_m: f32,
    /// Its surface.
    pub surface: Surface,
}

/// The world at one instant.
#[derive(Clone, Copy, Debug)]
pub struct SceneView<'a> {
    /// The town.
    pub statics: &'a TaggedMesh,
    /// The ground plane under the town, if any.
    pub ground: Option<GroundPlane>,
    /// The actors, when there are any.
    pub movers: Option<&'a TaggedMesh>,
}

fn cast_one(m: &TaggedMesh, ray: &Ray, max_m: f32) -> Option<Hit> {
    // Time of impact only (cheaper), then the hit triangle's normal.
    let (tri, toi) = CompositeShapeRef(&m.mesh).cast_local_ray(ray, max_m, true)?;
    let i = tri as usize;
    let mut n = m.mesh.triangle(tri).scaled_normal().normalize_or_zero();
    if n.dot(ray.dir) > 0.0 {
        n = -n;
    }
    Some(Hit {
        range_m: toi,
        normal: n,
        surface: *m.surfaces.get(i)?,
        object: m.objects.get(i).copied().unwrap_or(super::mesh::NO_OBJECT),
    })
}

impl SceneView<'_> {
    /// The nearest hit of the ray from `origin` along the unit vector `dir` within `max_m`.
    pub fn cast(&self, origin: Vector, dir: Vector, max_m: f32) -> Option<Hit> {
        let ray = Ray::new(origin, dir);
        let ground = self.ground.and_then(|g| {
            let t = (g.z_m - origin.z) / dir.z;
            (dir.z < 0.0 && t >= 0.0 && t < max_m).then_some(Hit {
                range_m: t,
                normal: Vector::new(0.0, 0.0, 1.0),
                surface: g.surface,
                object: super::mesh::NO_OBJECT,
            })
        });
        let max_m = ground.map_or(max_m, |g| g.range_m);
        let first = cast_one(self.statics, &ray, max_m).or(ground);
        let limit = first.map_or(max_m, |h| h.range_m);
        match self.movers.and_then(|m| cast_one(m, &ray, limit)) {
            Some(h) if h.range_m < limit => Some(h),
            _ => first,
        }
    }
}
