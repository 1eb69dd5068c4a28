//! A synthetic driving world, ray-cast with parry3d and written in the nuScenes layout.
//!
//! A procedural town ([`road_graph`]: straight and curved roads, 3- and 4-way intersections, 1-3
//! lanes per direction) is laid out once ([`layout`]: carriageways, curbs, sidewalks, lane and road
//! dividers, zebra crossings, stop lines; [`crown`]: each carriageway's cross slope) and turned
//! into both a 3D world ([`world`], [`scenery`], [`actors`]) and an HD map ([`map_expansion`],
//! [`map_png`]). An ego vehicle and traffic drive lane routes ([`route`], [`traffic`], [`ego`]); a
//! spinning LIDAR_TOP ([`lidar`]: per scene a 32-, 64- or 128-beam model, mounting height, rate and
//! intensity response, domain-randomised) and up to six cameras ([`camera`]) are simulated by ray
//! casting ([`raycast`]), over road paint whose LiDAR reflectivity varies per marking
//! ([`material`]); [`generate()`] writes the result, with box annotations ([`annotations`]), as a
//! nuScenes dataset ([`writer`]) that the official devkit loads unchanged. The same seed gives the
//! same bytes: planning draws from seeded streams ([`rng`]) and per-ray noise comes from a
//! counter-based hash, independent of threading. [`snapshot`] is one instant of a town for
//! benchmarks; [`preview`] draws a keyframe for people to check.

pub mod actors;
pub mod annotations;
pub mod camera;
pub mod config;
pub mod crown;
pub mod ego;
pub mod generate;
pub mod geom2;
pub mod layout;
pub mod lidar;
pub mod map_expansion;
pub mod map_png;
pub mod material;
pub mod mesh;
pub mod preview;
pub mod raycast;
pub mod rng;
pub mod road_graph;
pub mod route;
pub mod scenery;
pub mod snapshot;
pub mod traffic;
pub mod world;
pub mod writer;

pub use config::{GenerateConfig, GenerateReport, LOCATIONS};
pub use generate::generate;
