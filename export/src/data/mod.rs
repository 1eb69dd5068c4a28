//! Data: the synthetic nuScenes-layout world generator, loaders and ground truth.

pub mod synth;
