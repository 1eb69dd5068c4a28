//! Online camera-to-LiDAR distillation: the tree filter behind the feature distillation and
//! the training losses.

pub mod losses;
pub mod tree_filter;
