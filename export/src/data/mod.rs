//! Data: the synthetic nuScenes-layout world generator, dataset loaders (nuScenes layout,
//! Argoverse 2), HDMapNet ground truth, splits.

pub mod av2;
pub mod av2_ground;
pub mod geojson;
pub mod geometry;
pub mod map_expansion;
pub mod nuscenes;
pub mod preview;
pub mod rasterize;
pub mod sample;
pub mod source;
pub mod split;
pub mod synth;
pub mod vehicle_gt;
