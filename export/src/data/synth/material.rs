//! Surface materials: what the LiDAR measures (reflectivity) and what the cameras see (colour).
//!
//! Reflectivity is on the nuScenes LIDAR_TOP intensity scale (0..255). The real sweep in
//! `shared/data/nuscenes-sample` has ground points with median 11 and 95th percentile 49, and
//! its whole-cloud 99th percentile is 100: asphalt is dark, lane paint (glass beads,
//! retro-reflective) is bright, concrete sits in between.
//!
//! ## Paint states
//!
//! Real road paint is not a perfect lane-marking sensor: it wears, fades and gets wet. Each
//! marking of a town (a road divider line, one lane divider with all its dashes, an edge line, a
//! stop line, a zebra crossing with all its stripes) draws one [`PaintState`] (weights:
//! [`PaintMix`], default new 0.35 / worn 0.30 / faded 0.25 / wet 0.10), which scales the LiDAR
//! reflectivity of the paint (white 85, yellow 70 when new) and leaves its camera colour
//! untouched, so that some markings are camera-visible but LiDAR-faint:
//!
//! | state | reflectivity scale (per marking) | patchiness (per 1 m segment) | incidence |
//! |---|---|---|---|
//! | new | 0.85..1.15 | 0..10 % lower | retro-reflective (0.85 + 0.15 cos) |
//! | worn | 0.35..0.65 | 0..50 % lower | retro-reflective |
//! | faded | 0.13..0.25 (white: 11..21, asphalt 11) | 0..40 % lower | diffuse (0.4 + 0.6 cos) |
//! | wet | 0.25..0.45 | 0..20 % lower | specular: cos^1.5, dark at grazing angles |
//!
//! The per-segment patchiness comes from a hash of the marking and the segment, so it is
//! deterministic. The scale is stored in [`Surface::lidar_pct`] (percent of the material's
//! reflectivity) and the wet film in [`Surface::wet`]; the LiDAR ([`super::lidar`]) adds its
//! own response and the range- and incidence-dependent noise on top.

use super::rng::{hash2, unit_f32, SynthRng};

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
    /// LiDAR reflectivity in percent of the material's [`Material::reflectivity`] (100: as new).
    pub lidar_pct: u8,
    /// A water film on it: lower and specular LiDAR returns.
    pub wet: bool,
}

impl Surface {
    /// A surface of `material` in its base colour.
    pub fn of(material: Material) -> Self {
        Surface { material, rgb: material.base_rgb(), lidar_pct: 100, wet: false }
    }

    /// A surface of `material` in colour `rgb`.
    pub fn coloured(material: Material, rgb: [u8; 3]) -> Self {
        Surface { material, rgb, lidar_pct: 100, wet: false }
    }

    /// The same surface with the LiDAR reflectivity scaled by `scale` (camera colour unchanged).
    pub fn with_lidar_scale(self, scale: f64, wet: bool) -> Self {
        Surface { lidar_pct: (scale * 100.0).round().clamp(0.0, 255.0) as u8, wet, ..self }
    }

    /// The LiDAR reflectivity of this surface, 0..255 scale.
    pub fn reflectivity(&self) -> f32 {
        self.material.reflectivity() * self.lidar_pct as f32 / 100.0
    }
}

/// The condition of one road marking.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PaintState {
    /// Fresh paint with its glass beads: bright and retro-reflective.
    New,
    /// Worn by tyres: about half as bright, patchy.
    Worn,
    /// Faded: barely above asphalt, no retro-reflection left.
    Faded,
    /// Wet: a water film makes it dark and specular.
    Wet,
}

impl PaintState {
    /// All states, in the order of [`PaintMix`]'s weights.
    pub const ALL: [PaintState; 4] = [PaintState::New, PaintState::Worn, PaintState::Faded, PaintState::Wet];

    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            PaintState::New => "new",
            PaintState::Worn => "worn",
            PaintState::Faded => "faded",
            PaintState::Wet => "wet",
        }
    }

    /// The range of the per-marking reflectivity scale.
    pub fn scale_range(self) -> (f64, f64) {
        match self {
            PaintState::New => (0.85, 1.15),
            PaintState::Worn => (0.35, 0.65),
            PaintState::Faded => (0.13, 0.25),
            PaintState::Wet => (0.25, 0.45),
        }
    }

    /// The largest per-segment loss (patches where the paint is gone), as a fraction.
    pub fn patchiness(self) -> f64 {
        match self {
            PaintState::New => 0.1,
            PaintState::Worn => 0.5,
            PaintState::Faded => 0.4,
            PaintState::Wet => 0.2,
        }
    }
}

/// The weights of the paint states markings are drawn from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaintMix {
    /// Weight of [`PaintState::New`].
    pub new: f64,
    /// Weight of [`PaintState::Worn`].
    pub worn: f64,
    /// Weight of [`PaintState::Faded`].
    pub faded: f64,
    /// Weight of [`PaintState::Wet`].
    pub wet: f64,
}

impl Default for PaintMix {
    fn default() -> Self {
        PaintMix { new: 0.35, worn: 0.30, faded: 0.25, wet: 0.10 }
    }
}

impl PaintMix {
    /// Every marking new: bright paint everywhere (the world before paint states).
    pub const ALL_NEW: PaintMix = PaintMix { new: 1.0, worn: 0.0, faded: 0.0, wet: 0.0 };

    /// The weights in the order of [`PaintState::ALL`].
    pub fn weights(&self) -> [f64; 4] {
        [self.new, self.worn, self.faded, self.wet]
    }

    /// Whether the weights are usable (finite, non-negative, not all zero).
    pub fn is_valid(&self) -> bool {
        let w = self.weights();
        w.iter().all(|v| v.is_finite() && *v >= 0.0) && w.iter().sum::<f64>() > 0.0
    }

    /// Parses `new=0.4,worn=0.3,faded=0.2,wet=0.1` (missing states weigh 0) or a single state
    /// name (`new`: every marking new).
    pub fn parse(s: &str) -> Result<PaintMix, String> {
        let mut mix = PaintMix { new: 0.0, worn: 0.0, faded: 0.0, wet: 0.0 };
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (name, w) = match part.split_once('=') {
                Some((n, w)) => {
                    (n.trim(), w.trim().parse::<f64>().map_err(|e| format!("{part:?} in {s:?}: {e}"))?)
                }
                None => (part, 1.0),
            };
            let slot = match name {
                "new" => &mut mix.new,
                "worn" => &mut mix.worn,
                "faded" => &mut mix.faded,
                "wet" => &mut mix.wet,
                _ => {
                    return Err(format!(
                        "unknown paint state {name:?} in {s:?}: expected new, worn, faded or wet"
                    ))
                }
            };
            *slot = w;
        }
        if !mix.is_valid() {
            return Err(format!("paint states {s:?}: expected non-negative weights, not all zero"));
        }
        Ok(mix)
    }
}

/// The drawn condition of one marking.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MarkingCondition {
    /// Its state.
    pub state: PaintState,
    /// Its reflectivity scale (before patchiness).
    pub scale: f64,
    /// A key for its per-segment patchiness.
    pub key: u64,
}

impl MarkingCondition {
    /// As new, scale 1, no patches (the world before paint states).
    pub const PRISTINE: MarkingCondition = MarkingCondition { state: PaintState::New, scale: 1.0, key: 0 };

    /// Draws a condition from `mix`.
    pub fn draw(mix: &PaintMix, rng: &mut SynthRng) -> Self {
        let state = PaintState::ALL[rng.weighted(&mix.weights())];
        let (lo, hi) = state.scale_range();
        let scale = rng.uniform(lo, hi);
        let key = rng.uniform(0.0, 1.0).to_bits();
        MarkingCondition { state, scale, key }
    }

    /// The surface of segment `segment` of this marking painted in `paint`.
    pub fn surface(&self, paint: Surface, segment: usize) -> Surface {
        if self.key == 0 && self.state == PaintState::New {
            return paint.with_lidar_scale(self.scale, false);
        }
        let loss = self.state.patchiness() * unit_f32(hash2(self.key, segment as u64)) as f64;
        paint.with_lidar_scale(self.scale * (1.0 - loss), self.state == PaintState::Wet)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::rng::Stream;

    #[test]
    fn paint_mix_parses_and_refuses_nonsense() {
        assert_eq!(PaintMix::parse("new").unwrap(), PaintMix::ALL_NEW);
        let m = PaintMix::parse("new=0.5, faded=0.5").unwrap();
        assert_eq!(m.weights(), [0.5, 0.0, 0.5, 0.0]);
        assert!(PaintMix::parse("shiny=1").is_err());
        assert!(PaintMix::parse("new=0").is_err());
        assert!(PaintMix::parse("new=-1,wet=2").is_err());
    }

    #[test]
    fn marking_states_scale_lidar_but_not_the_camera() {
        let mut rng = SynthRng::new(1, Stream::Paint(0));
        let paint = Surface::of(Material::PaintWhite);
        let mut seen = [false; 4];
        for _ in 0..200 {
            let c = MarkingCondition::draw(&PaintMix::default(), &mut rng);
            seen[c.state as usize] = true;
            let s = c.surface(paint, 3);
            assert_eq!(s.rgb, paint.rgb);
            assert_eq!(s.wet, c.state == PaintState::Wet);
            let (lo, hi) = c.state.scale_range();
            let r = s.reflectivity() / paint.reflectivity();
            assert!(
                r <= hi as f32 + 0.01 && r >= (lo * (1.0 - c.state.patchiness())) as f32 - 0.01,
                "{c:?}: {r}"
            );
            if c.state == PaintState::Faded {
                assert!(s.reflectivity() < 2.0 * Material::Asphalt.reflectivity());
            }
        }
        assert_eq!(seen, [true; 4]);
        assert_eq!(MarkingCondition::PRISTINE.surface(paint, 7), paint);
    }
}
