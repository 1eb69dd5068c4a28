//! Triangle-mesh building: strips, walls, fans, boxes and ellipsoids, each triangle tagged with
//! its [`Surface`] and (for movable things) the object it belongs to.

use parry3d::math::Vector;
use parry3d::shape::TriMesh;

use super::geom2::V2;
use super::material::Surface;
use lidar2map::{Error, Result};

/// "No object": the tag of static scenery triangles.
pub const NO_OBJECT: u32 = u32::MAX;

/// A triangle soup under construction.
#[derive(Clone, Debug, Default)]
pub struct MeshBuilder {
    vertices: Vec<Vector>,
    indices: Vec<[u32; 3]>,
    surfaces: Vec<Surface>,
    objects: Vec<u32>,
}

/// A finished mesh with its BVH and per-triangle tags.
#[derive(Debug)]
pub struct TaggedMesh {
    /// The parry3d mesh (its BVH answers the ray casts).
    pub mesh: TriMesh,
    /// Surface of each triangle.
    pub surfaces: Vec<Surface>,
    /// Object of each triangle ([`NO_OBJECT`] for scenery).
    pub objects: Vec<u32>,
}

fn v3(p: V2, z: f64) -> Vector {
    Vector::new(p.x as f32, p.y as f32, z as f32)
}

impl MeshBuilder {
    /// An empty builder.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of triangles so far.
    pub fn triangle_count(&self) -> usize {
        self.indices.len()
    }

    /// Adds one triangle.
    pub fn tri(&mut self, a: Vector, b: Vector, c: Vector, surface: Surface, object: u32) {
        let i = self.vertices.len() as u32;
        self.vertices.extend([a, b, c]);
        self.indices.push([i, i + 1, i + 2]);
        self.surfaces.push(surface);
        self.objects.push(object);
    }

    /// Adds the quad `a b c d` (in order around its edge) as two triangles.
    pub fn quad(&mut self, a: Vector, b: Vector, c: Vector, d: Vector, surface: Surface, object: u32) {
        let i = self.vertices.len() as u32;
        self.vertices.extend([a, b, c, d]);
        self.indices.push([i, i + 1, i + 2]);
        self.indices.push([i, i + 2, i + 3]);
        self.surfaces.extend([surface, surface]);
        self.objects.extend([object, object]);
    }

    /// A strip between two polylines of equal length at constant heights per side.
    pub fn strip(&mut self, left: &[V2], right: &[V2], z_left: f64, z_right: f64, surface: Surface) {
        let n = left.len().min(right.len());
        self.strip_varying(left, right, &vec![z_left; n], &vec![z_right; n], surface);
    }

    /// A strip between two polylines of equal length with a height per vertex.
    pub fn strip_varying(
        &mut self,
        left: &[V2],
        right: &[V2],
        z_left: &[f64],
        z_right: &[f64],
        surface: Surface,
    ) {
        let n = left.len().min(right.len()).min(z_left.len()).min(z_right.len());
        for i in 1..n {
            self.quad(
                v3(right[i - 1], z_right[i - 1]),
                v3(right[i], z_right[i]),
                v3(left[i], z_left[i]),
                v3(left[i - 1], z_left[i - 1]),
                surface,
                NO_OBJECT,
            );
        }
    }

    /// A vertical wall along a polyline from height `z0[i]` to `z1[i]` at each vertex.
    pub fn wall_varying(&mut self, pts: &[V2], z0: &[f64], z1: &[f64], surface: Surface) {
        let n = pts.len().min(z0.len()).min(z1.len());
        for i in 1..n {
            let (a, b) = (pts[i - 1], pts[i]);
            self.quad(v3(a, z0[i - 1]), v3(b, z0[i]), v3(b, z1[i]), v3(a, z1[i - 1]), surface, NO_OBJECT);
        }
    }

    /// A flat simple polygon at height `z`, triangulated by ear clipping.
    pub fn polygon(&mut self, ring: &[V2], z: f64, surface: Surface) {
        for t in super::geom2::triangulate(ring) {
            self.tri(v3(ring[t[0]], z), v3(ring[t[1]], z), v3(ring[t[2]], z), surface, NO_OBJECT);
        }
    }

    /// A flat fan from `center` to the closed `ring` at height `z` (for star-shaped polygons).
    pub fn fan(&mut self, center: V2, ring: &[V2], z: f64, surface: Surface) {
        let n = ring.len();
        for i in 0..n {
            self.tri(v3(center, z), v3(ring[i], z), v3(ring[(i + 1) % n], z), surface, NO_OBJECT);
        }
    }

    /// An oriented box standing on `z0`: footprint centre, heading, length (along the heading),
    /// width and height, with separate side and top surfaces. The bottom face is left out.
    #[allow(clippy::too_many_arguments)]
    pub fn cuboid(
        &mut self,
        center: V2,
        yaw_rad: f64,
        length_m: f64,
        width_m: f64,
        z0_m: f64,
        height_m: f64,
        side: Surface,
        top: Surface,
        object: u32,
    ) {
        let f = V2::from_angle(yaw_rad);
        let l = f.left();
        let (hl, hw) = (length_m * 0.5, width_m * 0.5);
        let c = [
            center + f * hl - l * hw,
            center + f * hl + l * hw,
            center - f * hl + l * hw,
            center - f * hl - l * hw,
        ];
        let z1 = z0_m + height_m;
        for i in 0..4 {
            let (a, b) = (c[i], c[(i + 1) % 4]);
            self.quad(v3(a, z0_m), v3(b, z0_m), v3(b, z1), v3(a, z1), side, object);
        }
        self.quad(v3(c[0], z1), v3(c[1], z1), v3(c[2], z1), v3(c[3], z1), top, object);
    }

    /// An ellipsoid (a once-subdivided octahedron, 32 triangles) centred at `(center, z_m)`.
    pub fn ellipsoid(&mut self, center: V2, z_m: f64, radii_m: [f64; 3], surface: Surface, object: u32) {
        let axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];
        let top = [0.0, 0.0, 1.0];
        let bottom = [0.0, 0.0, -1.0];
        let mid = |a: [f64; 3], b: [f64; 3]| {
            let m = [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
            let n = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
            [m[0] / n, m[1] / n, m[2] / n]
        };
        let place = |u: [f64; 3]| {
            Vector::new(
                (center.x + u[0] * radii_m[0]) as f32,
                (center.y + u[1] * radii_m[1]) as f32,
                (z_m + u[2] * radii_m[2]) as f32,
            )
        };
        for i in 0..4 {
            let (a, b) = (axes[i], axes[(i + 1) % 4]);
            for pole in [top, bottom] {
                let (ab, ap, bp) = (mid(a, b), mid(a, pole), mid(b, pole));
                for t in [[a, ab, ap], [ab, b, bp], [ap, bp, pole], [ab, bp, ap]] {
                    self.tri(place(t[0]), place(t[1]), place(t[2]), surface, object);
                }
            }
        }
    }

    /// Appends another builder's triangles.
    pub fn append(&mut self, other: MeshBuilder) {
        let base = self.vertices.len() as u32;
        self.vertices.extend(other.vertices);
        self.indices.extend(other.indices.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
        self.surfaces.extend(other.surfaces);
        self.objects.extend(other.objects);
    }

    /// Builds the mesh and its BVH; `None` when there are no triangles.
    pub fn build(self) -> Result<Option<TaggedMesh>> {
        if self.indices.is_empty() {
            return Ok(None);
        }
        let mesh = TriMesh::new(self.vertices, self.indices)
            .map_err(|e| Error::Internal(format!("synthetic world mesh: {e:?}")))?;
        Ok(Some(TaggedMesh { mesh, surfaces: self.surfaces, objects: self.objects }))
    }
}
