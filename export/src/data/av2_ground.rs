//! The height of Argoverse 2's ego origin above the road, from the log's ground-height raster.
//!
//! AV2's `egovehicle` frame has its origin at the centre of the rear axle, about a wheel
//! radius above the road; nuScenes' ego frame (and so the SDK's `points_in_ego`, the synthetic
//! world and every model trained on them) has it on the road below the rear axle. On the log in
//! `../shared/data` the ground returns near the ego lie at z ≈ -0.33 m in AV2's frame and at
//! z ≈ 0 in nuScenes' sample. The AV2 reader ([`super::av2`]) therefore moves AV2's frame down
//! by this height.
//!
//! Every AV2 sensor log ships `map/<log>_ground_height_surface____<CITY>.npy` (a float16
//! raster of the road height in the city frame, 30 cm cells) and `map/<log>___img_Sim2_city.json`
//! (`{"R": [r00, r01, r10, r11], "t": [tx, ty], "s": scale}`: raster column, row =
//! `s · (R · city_xy + t)`). The height is the median over the log's poses of the pose's z minus
//! the raster under it; without the raster it is [`lidar2map::points::AV2_EGO_ORIGIN_HEIGHT_M`].

use std::path::{Path, PathBuf};

use lidar2map::pose::Pose;
use lidar2map::{Error, Result};
use serde::Deserialize;

use crate::onnx::verify::{NpyArray, NpyData};

/// Where a log's ego-origin height came from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EgoHeightSource {
    /// The median over this many poses of pose z minus the ground raster under it.
    GroundRaster {
        /// Poses that fell on a known raster cell.
        poses: usize,
    },
    /// No raster in `map/` (or no pose over a known cell): the AV2 fleet's nominal height.
    Nominal,
}

/// The road-height raster of a log and its city-to-raster transform.
#[derive(Clone, Debug)]
pub struct GroundSurface {
    heights_m: Vec<f32>,
    rows: usize,
    cols: usize,
    r: [f64; 4],
    t: [f64; 2],
    s: f64,
}

#[derive(Deserialize)]
struct Sim2 {
    #[serde(rename = "R")]
    r: [f64; 4],
    t: [f64; 2],
    s: f64,
}

impl GroundSurface {
    /// Reads the raster (`<f2` or `<f4`, C order, 2-D, by [`NpyArray`]) and its Sim(2) file.
    ///
    /// # Errors
    /// [`Error::Io`] naming a file that cannot be read; [`Error::Format`] naming the file and
    /// what is wrong (magic, dtype, shape, size, JSON fields).
    pub fn read(npy: &Path, sim2: &Path) -> Result<Self> {
        let raster = NpyArray::read(npy)?;
        let [rows, cols] = raster.shape[..] else {
            return Err(Error::format(npy, format!("expected a 2-D raster, found shape {:?}", raster.shape)));
        };
        let heights_m = match raster.data {
            NpyData::F16(v) => v.iter().map(|h| h.to_f32()).collect(),
            NpyData::F32(v) => v,
            NpyData::I64(_) => return Err(Error::format(npy, "dtype '<i8': expected '<f2' or '<f4'")),
        };
        let text = std::fs::read(sim2).map_err(|e| Error::io(sim2, e))?;
        let Sim2 { r, t, s } = serde_json::from_slice(&text).map_err(|e| {
            Error::format(sim2, format!("expected {{\"R\": [4 numbers], \"t\": [2], \"s\": n}}: {e}"))
        })?;
        Ok(GroundSurface { heights_m, rows, cols, r, t, s })
    }

    /// The road height (city z, metres) under a city-frame point, or `None` outside the raster
    /// or on an unknown (NaN) cell.
    pub fn height_at(&self, x_in_city_m: f64, y_in_city_m: f64) -> Option<f64> {
        let col = self.s * (self.r[0] * x_in_city_m + self.r[1] * y_in_city_m + self.t[0]);
        let row = self.s * (self.r[2] * x_in_city_m + self.r[3] * y_in_city_m + self.t[1]);
        if !(col >= 0.0 && row >= 0.0 && (col as usize) < self.cols && (row as usize) < self.rows) {
            return None;
        }
        let h = self.heights_m[row as usize * self.cols + col as usize];
        h.is_finite().then_some(f64::from(h))
    }

    /// The median of `pose z − road height` over the poses above a known cell, with their count.
    pub fn ego_origin_height_m<'a>(
        &self,
        city_from_ego: impl IntoIterator<Item = &'a Pose>,
    ) -> Option<(f64, usize)> {
        let mut d: Vec<f64> = city_from_ego
            .into_iter()
            .filter_map(|p| {
                let [x, y, z] = p.translation_m();
                self.height_at(x, y).map(|g| z - g)
            })
            .collect();
        if d.is_empty() {
            return None;
        }
        d.sort_by(f64::total_cmp);
        let n = d.len();
        let median = if n % 2 == 1 { d[n / 2] } else { 0.5 * (d[n / 2 - 1] + d[n / 2]) };
        Some((median, n))
    }
}

/// The raster and Sim(2) files of a log's `map/` folder, when both are there.
pub fn find_ground_files(map_dir: &Path) -> Option<(PathBuf, PathBuf)> {
    let entries: Vec<PathBuf> =
        std::fs::read_dir(map_dir).ok()?.filter_map(|e| e.ok().map(|e| e.path())).collect();
    let named = |pred: &dyn Fn(&str) -> bool| {
        entries.iter().find(|p| p.file_name().and_then(|n| n.to_str()).is_some_and(pred)).cloned()
    };
    let npy = named(&|n| n.contains("_ground_height_surface_") && n.ends_with(".npy"))?;
    let sim2 = named(&|n| n.ends_with("___img_Sim2_city.json"))?;
    Some((npy, sim2))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
        let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(data);
        out
    }

    fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }

    #[test]
    fn raster_lookup_follows_the_sim2_transform_and_the_median_skips_unknown_cells() {
        let dir = tempfile::tempdir().unwrap();
        // 2 rows x 3 columns: row-major heights 10, 11, 12 / 13, NaN, 15.
        let vals = [10.0f32, 11.0, 12.0, 13.0, f32::NAN, 15.0];
        let data: Vec<u8> = vals.iter().flat_map(|v| half::f16::from_f32(*v).to_le_bytes()).collect();
        let raster = write(dir.path(), "log_ground_height_surface____PIT.npy", &npy("<f2", "(2, 3)", &data));
        // Cells of 0.5 m: column = 2 (x - 100), row = 2 (y - 200).
        let sim2 = write(
            dir.path(),
            "log___img_Sim2_city.json",
            br#"{"R": [1, 0, 0, 1], "t": [-100, -200], "s": 2}"#,
        );
        assert_eq!(find_ground_files(dir.path()), Some((raster.clone(), sim2.clone())));
        let g = GroundSurface::read(&raster, &sim2).unwrap();
        assert_eq!(g.height_at(100.1, 200.1), Some(10.0));
        assert_eq!(g.height_at(101.2, 200.1), Some(12.0));
        assert_eq!(g.height_at(100.2, 200.7), Some(13.0));
        assert_eq!(g.height_at(100.7, 200.7), None, "NaN cell");
        assert_eq!(g.height_at(99.9, 200.1), None, "left of the raster");
        assert_eq!(g.height_at(101.6, 200.1), None, "right of the raster");
        let at = |x, y, z| Pose::from_translation_quaternion([x, y, z], [1.0, 0.0, 0.0, 0.0]).unwrap();
        let poses =
            [at(100.1, 200.1, 10.3), at(101.2, 200.1, 12.4), at(100.7, 200.7, 99.0), at(100.2, 200.7, 13.2)];
        let (h, n) = g.ego_origin_height_m(&poses).unwrap();
        assert_eq!(n, 3);
        assert!((h - 0.3).abs() < 1e-9, "{h}");
        assert_eq!(g.ego_origin_height_m(&poses[2..3]), None);
    }

    #[test]
    fn bad_rasters_are_typed_errors_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let sim2 = write(dir.path(), "s.json", br#"{"R": [1, 0, 0, 1], "t": [0, 0], "s": 1}"#);
        let cases: [(&str, Vec<u8>, &str); 4] = [
            ("magic.npy", b"NOTNUMPY..........".to_vec(), "magic"),
            ("dtype.npy", npy("<i4", "(1, 1)", &[0; 4]), "'<f2' or '<f4'"),
            ("shape.npy", npy("<f4", "(4,)", &[0; 16]), "2-D"),
            ("short.npy", npy("<f4", "(2, 2)", &[0; 12]), "needs 16 bytes"),
        ];
        for (name, bytes, what) in cases {
            let p = write(dir.path(), name, &bytes);
            let e = GroundSurface::read(&p, &sim2).unwrap_err().to_string();
            assert!(e.contains(name) && e.contains(what), "{name}: {e}");
        }
        let ok = write(dir.path(), "ok.npy", &npy("<f4", "(1, 1)", &[0; 4]));
        let bad_json = write(dir.path(), "bad.json", br#"{"R": [1, 0]}"#);
        let e = GroundSurface::read(&ok, &bad_json).unwrap_err().to_string();
        assert!(e.contains("bad.json"), "{e}");
    }
}
