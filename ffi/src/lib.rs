//! The C ABI of lidar2map (`include/lidar2map.h`).
