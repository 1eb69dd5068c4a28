//! Vehicle ground truth for the vehicle settings: box footprints as filled rotated rectangles.

use lidar2map::pose::Pose;
use lidar2map::{GridSpec, Result};

use super::geometry::{point_in_ring, Point2, Rect};
use super::sample::BoxRecord;

/// Argoverse 2 cuboid categories counted as vehicles.
pub const AV2_VEHICLE_CATEGORIES: [&str; 11] = [
    "REGULAR_VEHICLE",
    "LARGE_VEHICLE",
    "BUS",
    "BOX_TRUCK",
    "TRUCK",
    "TRUCK_CAB",
    "VEHICULAR_TRAILER",
    "SCHOOL_BUS",
    "ARTICULATED_BUS",
    "MOTORCYCLE",
    "RAILED_VEHICLE",
];

/// Whether a category is a vehicle: nuScenes `vehicle.*` or one of
/// [`AV2_VEHICLE_CATEGORIES`].
pub fn is_vehicle_category(category: &str) -> bool {
    category.starts_with("vehicle.") || AV2_VEHICLE_CATEGORIES.contains(&category)
}

/// The ego-frame footprint corners (x, y) of a box, counter-clockwise.
pub fn footprint_in_ego(b: &BoxRecord, ego_from_world: &Pose) -> [Point2; 4] {
    let (hl, hw) = (0.5 * b.length_m, 0.5 * b.width_m);
    [[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]].map(|c| {
        let w = b.world_from_box.transform_point([c[0], c[1], 0.0]);
        let e = ego_from_world.transform_point(w);
        [e[0], e[1]]
    })
}

/// Rasterises the footprints of the vehicle boxes among `boxes` onto `grid` around
/// `world_from_ego`: a cell is 1 when its centre lies inside a footprint.
///
/// # Shapes
/// - output: `[grid.rows(), grid.cols()]`, row-major, values 0 or 1.
pub fn rasterize_vehicles(boxes: &[BoxRecord], world_from_ego: &Pose, grid: &GridSpec) -> Result<Vec<u8>> {
    grid.validate()?;
    let (rows, cols) = (grid.rows(), grid.cols());
    let res = f64::from(grid.resolution_m);
    let (x0, y0) = (f64::from(grid.x_min_m), f64::from(grid.y_min_m));
    let ego_from_world = world_from_ego.inverse();
    let mut mask = vec![0u8; rows * cols];
    for b in boxes.iter().filter(|b| is_vehicle_category(&b.category)) {
        let quad = footprint_in_ego(b, &ego_from_world);
        let Some(bb) = Rect::bounding(&quad) else { continue };
        // Cell index ranges whose centres can fall inside the bounding box.
        let c0 = ((bb.x_min - x0) / res - 0.5).ceil().max(0.0);
        let c1 = ((bb.x_max - x0) / res - 0.5).floor().min(cols as f64 - 1.0);
        let r0 = ((bb.y_min - y0) / res - 0.5).ceil().max(0.0);
        let r1 = ((bb.y_max - y0) / res - 0.5).floor().min(rows as f64 - 1.0);
        if !(c0 <= c1 && r0 <= r1) {
            continue;
        }
        for r in r0 as usize..=r1 as usize {
            for c in c0 as usize..=c1 as usize {
                let p = [x0 + (c as f64 + 0.5) * res, y0 + (r as f64 + 0.5) * res];
                if point_in_ring(p, &quad) {
                    mask[r * cols + c] = 1;
                }
            }
        }
    }
    Ok(mask)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rotated_car_fills_its_footprint() {
        let grid = GridSpec::VEHICLE_SETTING_2; // 0.5 m cells, [-50, 50)^2
        let world_from_ego = Pose::from_xy_yaw(1000.0, 2000.0, 0.3);
        // A 4 m x 2 m car 10 m ahead of the ego, rotated 90° relative to it.
        let ahead = world_from_ego.transform_point([10.0, 0.0, 0.0]);
        let car = BoxRecord {
            category: "vehicle.car".into(),
            instance: "a".into(),
            world_from_box: Pose::from_xy_yaw(ahead[0], ahead[1], 0.3 + std::f64::consts::FRAC_PI_2),
            length_m: 4.0,
            width_m: 2.0,
            height_m: 1.5,
        };
        let person = BoxRecord { category: "human.pedestrian.adult".into(), ..car.clone() };
        let mask = rasterize_vehicles(&[car, person], &world_from_ego, &grid).unwrap();
        // 2 m along ego x (4 cells) by 4 m along ego y (8 cells).
        assert_eq!(mask.iter().filter(|&&v| v == 1).count(), 32);
        let (r, c) = grid.cell_of(10.1, 1.9, 0.0).unwrap();
        assert_eq!(mask[r * grid.cols() + c], 1);
        let (r, c) = grid.cell_of(11.1, 0.0, 0.0).unwrap();
        assert_eq!(mask[r * grid.cols() + c], 0);
    }
}
