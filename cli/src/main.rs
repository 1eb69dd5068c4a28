//! `lidar2map`: the command line of the product.

fn main() {
    println!("lidar2map {}", env!("CARGO_PKG_VERSION"));
}
