//! PNG pictures: a small RGB [`Canvas`] with a built-in 5 x 7 [`font`], a class [`palette`],
//! [`legend()`]s, and the local-map pictures ([`render_local_map`], [`write_labels_png`]).
//!
//! Canvas, font, palette and legend know nothing about maps, so any picture (local or global
//! maps, evaluation plots) can use them.

pub mod canvas;
pub mod compare;
pub mod font;
pub mod legend;
pub mod local_map;
pub mod palette;
mod png_file;

pub use canvas::Canvas;
pub use compare::{render_comparison, render_world_comparison};
pub use legend::{legend, legend_size};
pub use local_map::{read_labels_png, render_local_map, write_label_raster_png, write_labels_png};
pub use palette::class_colour;
