//! The student network (Burn): pillar encoder, BEV-FPD and their configuration.

pub mod conv_bn;
pub mod conv_train;
pub mod fpd;
pub mod init;
pub mod macs;
pub mod params;
pub mod pillar_net;
pub mod precision;
pub mod resize;
pub mod student;

pub use student::{
    alias_list, canonical_preset, Student, StudentConfig, StudentFeatures, StudentWidths, PRESETS,
    PRESET_ALIASES,
};
