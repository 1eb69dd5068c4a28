//! Surface materials: what the LiDAR measures (reflectivity) and what the cameras see (colour).
//!
//! Reflectivity is on the nuScenes LIDAR_TOP intensity scale (0..255). The real sweep in
//! `shared/data/nuscenes-sample` has ground points with median 11 and 95th percentile 49, and
//! its whole-cloud 99th percentile is 100: asphalt is dark, lane paint (glass beads,
//! retro-reflective) is bright, concrete sits in between.

/// A surface material.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Material {
    /// Road surface.
    Asphalt,
    /// White road paint (lane dividers, stop lines, zebra stripes, edge lines).
    PaintWhite,
    /// Yellow road paint (road dividers in right-hand-traffic towns).
    PaintYellow,
    /// Sidewalk paving.
    Sidewalk,
    /// Curb stones.
    Curb,
    /// Lawns and verges.
    Grass,
    /// Building facades.
    Wall,
    /// Building windows.
    Window,
    /// Metal poles.
    Metal,
    /// Tree trunks.
    Bark,
    /// Tree crowns.
    Foliage,
    /// Vehicle body paint.
    CarPaint,
    /// Vehicle glazing.
    CarGlass,
    /// Clothing and skin.
    Cloth,
}

impl Material {
    /// Mean reflectivity on the 0..255 intensity scale.
    pub fn reflectivity(self) -> f32 {
        match self {
            Material::Asphalt => 11.0,
            Material::PaintWhite => 85.0,
            Material::PaintYellow => 70.0,
            Material::Sidewalk => 26.0,
            Material::Curb => 34.0,
            Material::Grass => 16.0,
            Material::Wall => 28.0,
            Material::Window => 5.0,
            Material::Metal => 42.0,
            Material::Bark => 11.0,
            Material::Foliage => 12.0,
            Material::CarPaint => 16.0,
            Material::CarGlass => 3.0,
            Material::Cloth => 16.0,
        }
    }

    /// Relative spread of the reflectivity (standard deviation / mean).
    pub fn reflectivity_spread(self) -> f32 {
        match self {
            Material::Asphalt => 0.4,
            Material::PaintWhite | Material::PaintYellow => 0.25,
            Material::Foliage | Material::Grass => 0.45,
            _ => 0.3,
        }
    }

    /// Whether the return hardly depends on the angle of incidence (glass-bead road paint).
    pub fn retro_reflective(self) -> bool {
        matches!(self, Material::PaintWhite | Material::PaintYellow)
    }

    /// Base camera colour (sRGB) when the surface has no colour of its own.
    pub fn base_rgb(self) -> [u8; 3] {
        match self {
            Material::Asphalt => [72, 72, 75],
            Material::PaintWhite => [232, 232, 226],
            Material::PaintYellow => [228, 186, 44],
            Material::Sidewalk => [168, 163, 152],
            Material::Curb => [186, 182, 172],
            Material::Grass => [86, 128, 62],
            Material::Wall => [176, 160, 140],
            Material::Window => [58, 72, 88],
            Material::Metal => [120, 124, 128],
            Material::Bark => [92, 68, 46],
            Material::Foliage => [52, 98, 44],
            Material::CarPaint => [150, 30, 30],
            Material::CarGlass => [34, 40, 48],
            Material::Cloth => [70, 80, 120],
        }
    }

    /// Whether this is road paint.
    pub fn is_paint(self) -> bool {
        matches!(self, Material::PaintWhite | Material::PaintYellow)
    }
}

/// What one triangle is made of.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Surface {
    /// The material.
    pub material: Material,
    /// Camera colour (sRGB).
    pub rgb: [u8; 3],
}

impl Surface {
    /// A surface of `material` in its base colour.
    pub fn of(material: Material) -> Self {
        Surface { material, rgb: material.base_rgb() }
    }

    /// A surface of `material` in colour `rgb`.
    pub fn coloured(material: Material, rgb: [u8; 3]) -> Self {
        Surface { material, rgb }
    }
}
