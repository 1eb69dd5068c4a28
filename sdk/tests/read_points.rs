//! The point readers on the real files of ../shared/data and on bad input.

use std::path::{Path, PathBuf};

use lidar2map::points::{
    parse_kitti_bin, parse_nuscenes_bin, parse_pcd, read_kitti_bin, read_nuscenes_bin, read_pcd, read_points,
    Point, PointCloud, PointFormat, MAX_POINTS_PER_FILE,
};
use lidar2map::ErrorCode;

fn shared_dir() -> PathBuf {
    std::env::var_os("LIDAR2MAP_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared"))
}

fn data(rel: &str) -> PathBuf {
    shared_dir().join("data").join(rel)
}

fn nuscenes_lidar() -> PathBuf {
    data("nuscenes-sample/n015-2018-07-24-11-22-45+0800__LIDAR_TOP__1532402927647951.pcd.bin")
}

/// The road's height near the car: the 10th percentile of z over the points 3-15 m from the
/// origin horizontally (a low percentile, since cars, walls and trees rise above the road).
fn ground_z_near(cloud: &PointCloud) -> f32 {
    let mut z: Vec<f32> =
        cloud.points.iter().filter(|p| (3.0..15.0).contains(&p.x_m.hypot(p.y_m))).map(|p| p.z_m).collect();
    assert!(z.len() > 1000, "{} points near the car", z.len());
    z.sort_by(f32::total_cmp);
    z[z.len() / 10]
}

/// The fraction of points in the emptiest of the four quadrants around the origin.
fn emptiest_quadrant_fraction(cloud: &PointCloud) -> f64 {
    let mut counts = [0usize; 4];
    for p in &cloud.points {
        counts[usize::from(p.x_m >= 0.0) * 2 + usize::from(p.y_m >= 0.0)] += 1;
    }
    *counts.iter().min().unwrap() as f64 / cloud.len() as f64
}

/// `(POINTS, header length in bytes)` read straight from a PCD header, independently of the reader.
fn pcd_header_points(bytes: &[u8]) -> (usize, usize) {
    let text = String::from_utf8_lossy(&bytes[..1024.min(bytes.len())]).into_owned();
    let points = text.lines().find_map(|l| l.strip_prefix("POINTS ")).unwrap().trim().parse().unwrap();
    let data_at = text.find("DATA binary\n").unwrap() + "DATA binary\n".len();
    (points, data_at)
}

// ---------------------------------------------------------------- real files

#[test]
fn nuscenes_lidar_top_sweep() {
    let path = nuscenes_lidar();
    let cloud = read_nuscenes_bin(&path).unwrap();
    let size = std::fs::metadata(&path).unwrap().len() as usize;
    assert_eq!(cloud.len(), size / 20);
    assert_eq!(cloud.len(), 34_688);
    assert_eq!(cloud.ring.len(), cloud.len());
    // HDL-32E: rings 0..=31, every one present; intensity 0..255 stored, read as 0..1 (the
    // brightest return exactly 1); one sweep, no time lag.
    let mut seen = [false; 32];
    for &r in &cloud.ring {
        seen[usize::from(r)] = true;
    }
    assert!(seen.iter().all(|&s| s), "rings seen: {seen:?}");
    assert!(cloud.points.iter().all(|p| (0.0..=1.0).contains(&p.intensity) && p.time_lag_s == 0.0));
    assert_eq!(cloud.points.iter().map(|p| p.intensity).fold(0.0, f32::max), 1.0);
    assert_eq!(cloud.intensity_full_scale, 255.0);
    assert!(cloud.points.iter().all(|p| p.x_m.is_finite() && p.y_m.is_finite() && p.z_m.is_finite()));
    // Sensor frame: the LiDAR sits about 1.8 m above the road.
    let ground = ground_z_near(&cloud);
    assert!((-2.1..-1.5).contains(&ground), "road height near the car {ground}");
    assert!(emptiest_quadrant_fraction(&cloud) > 0.1);

    // Same cloud through every entry point.
    let format = PointFormat::from_path(&path).unwrap();
    assert_eq!(format, PointFormat::NuScenesBin);
    assert_eq!(read_points(&path, format).unwrap(), cloud);
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(parse_nuscenes_bin(&bytes, "mem").unwrap(), cloud);
    // The first record, decoded by hand.
    let f = |i: usize| f32::from_le_bytes(bytes[4 * i..4 * i + 4].try_into().unwrap());
    assert_eq!(
        cloud.points[0],
        Point { x_m: f(0), y_m: f(1), z_m: f(2), intensity: f(3) / 255.0, time_lag_s: 0.0 }
    );
    assert_eq!(f32::from(cloud.ring[0]), f(4));
}

#[test]
fn kitti_pcds_with_padding() {
    for file in ["pcd/0000000048.pcd", "pcd/0000000049.pcd"] {
        let path = data(file);
        let bytes = std::fs::read(&path).unwrap();
        let (points, header_bytes) = pcd_header_points(&bytes);
        let cloud = read_pcd(&path).unwrap();
        assert_eq!(cloud.len(), points, "{file}");
        assert!(cloud.ring.is_empty());
        // The 3,906 zero bytes after the points are accepted.
        assert_eq!(bytes.len() - header_bytes - points * 16, 3906, "{file}");
        // KITTI reflectance is 0..1; HDL-64E on the car roof, about 1.73 m above the road.
        assert!(cloud.points.iter().all(|p| (0.0..=1.0).contains(&p.intensity)), "{file}");
        assert_eq!(cloud.intensity_full_scale, 1.0, "{file}: stored 0..1, read as stored");
        let ground = ground_z_near(&cloud);
        assert!((-2.0..-1.4).contains(&ground), "{file}: road height near the car {ground}");
        assert_eq!(parse_pcd(&bytes, file).unwrap(), cloud);
        assert_eq!(read_points(&path, PointFormat::from_path(&path).unwrap()).unwrap(), cloud);
    }
    assert_eq!(read_pcd(data("pcd/0000000048.pcd")).unwrap().len(), 121_608);
}

#[test]
fn fast_gicp_pcds() {
    for (file, expected) in [("pcd/251370668.pcd", 69_088), ("pcd/251371071.pcd", 69_792)] {
        let path = data(file);
        let (points, _) = pcd_header_points(&std::fs::read(&path).unwrap());
        let cloud = read_pcd(&path).unwrap();
        assert_eq!((cloud.len(), points), (expected, expected), "{file}");
        assert!(cloud.points.iter().all(|p| p.x_m.is_finite() && p.y_m.is_finite() && p.z_m.is_finite()));
        assert!(emptiest_quadrant_fraction(&cloud) > 0.05, "{file}");
        // Float intensity stored on 0..255 (PCL's Velodyne convention, up to 215 here): by
        // range, divided by 255 onto 0..1, the same scale as the KITTI scans beside them.
        assert_eq!(cloud.intensity_full_scale, 255.0, "{file}");
        let max = cloud.points.iter().map(|p| p.intensity).fold(0.0, f32::max);
        assert!((0.5..=1.0).contains(&max), "{file}: brightest {max}");
    }
}

#[test]
fn kitti_bin_round_trip_of_a_real_scan() {
    // A real KITTI scan written as a KITTI .bin must read back as the same points.
    let cloud = read_pcd(data("pcd/0000000049.pcd")).unwrap();
    let mut bytes = Vec::with_capacity(cloud.len() * 16);
    for p in &cloud.points {
        for v in [p.x_m, p.y_m, p.z_m, p.intensity] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("0000000049.bin");
    std::fs::write(&path, &bytes).unwrap();
    assert_eq!(PointFormat::from_path(&path).unwrap(), PointFormat::KittiBin);
    assert_eq!(read_kitti_bin(&path).unwrap(), cloud);
    assert_eq!(read_points(&path, PointFormat::KittiBin).unwrap(), cloud);
    assert_eq!(parse_kitti_bin(&bytes, "mem").unwrap(), cloud);
}

#[test]
fn a_corrupt_ring_costs_its_point_not_the_sweep() {
    let bytes = std::fs::read(nuscenes_lidar()).unwrap();
    let clean = parse_nuscenes_bin(&bytes, "clean").unwrap();
    assert_eq!(clean.dropped_points, 0);
    let mut corrupt = bytes.clone();
    for (point, ring) in [(100usize, 2.5f32), (200, f32::NAN), (300, -1.0), (400, 70_000.0)] {
        corrupt[point * 20 + 16..point * 20 + 20].copy_from_slice(&ring.to_le_bytes());
    }
    let cloud = parse_nuscenes_bin(&corrupt, "corrupt").unwrap();
    assert_eq!(cloud.dropped_points, 4);
    assert_eq!((cloud.len(), cloud.ring.len()), (clean.len() - 4, clean.len() - 4));
    let kept: Vec<usize> = (0..clean.len()).filter(|i| ![100, 200, 300, 400].contains(i)).collect();
    assert!(kept
        .iter()
        .enumerate()
        .all(|(j, &i)| cloud.points[j] == clean.points[i] && cloud.ring[j] == clean.ring[i]));
}

#[test]
fn a_kitti_scan_read_as_nuscenes_is_refused_as_a_whole() {
    // A real KITTI scan's bytes, cut to whole 20-byte records: its "rings" are other fields.
    let cloud = read_pcd(data("pcd/0000000049.pcd")).unwrap();
    let mut bytes: Vec<u8> = cloud
        .points
        .iter()
        .flat_map(|p| [p.x_m, p.y_m, p.z_m, p.intensity])
        .flat_map(f32::to_le_bytes)
        .collect();
    bytes.truncate(bytes.len() / 20 * 20);
    let e = parse_nuscenes_bin(&bytes, "kitti-as-nuscenes.pcd.bin").unwrap_err();
    assert_eq!(e.code(), ErrorCode::Format);
    let msg = e.to_string();
    assert!(msg.contains("kitti-as-nuscenes.pcd.bin") && msg.contains("not a nuScenes sweep"), "{msg}");
}

// ---------------------------------------------------------------- bad .bin input

#[test]
fn bin_size_errors() {
    let bytes = std::fs::read(nuscenes_lidar()).unwrap();
    let e = parse_nuscenes_bin(&bytes[..bytes.len() - 7], "cut.pcd.bin").unwrap_err();
    assert_eq!(e.code(), ErrorCode::Format);
    let msg = e.to_string();
    assert!(
        msg.contains("cut.pcd.bin") && msg.contains("693753 bytes") && msg.contains("20-byte record"),
        "{msg}"
    );
    let msg = parse_kitti_bin(&bytes[..50], "odd.bin").unwrap_err().to_string();
    assert!(
        msg.contains("size 50 bytes") && msg.contains("16-byte record") && msg.contains("2 bytes left over"),
        "{msg}"
    );
    // A file whose only point has a ring that is not a laser index is not a nuScenes sweep.
    let five: Vec<u8> = [1.0f32, 2.0, 3.0, 4.0, 2.5].iter().flat_map(|v| v.to_le_bytes()).collect();
    let msg = parse_nuscenes_bin(&five, "ring.pcd.bin").unwrap_err().to_string();
    assert!(msg.contains("1 of 1 points") && msg.contains("point 0: ring 2.5"), "{msg}");

    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.pcd.bin");
    std::fs::write(&empty, b"").unwrap();
    for e in [read_nuscenes_bin(&empty).unwrap_err(), read_kitti_bin(&empty).unwrap_err()] {
        assert_eq!(e.code(), ErrorCode::Format);
        assert!(e.to_string().contains("no points") && e.to_string().contains("empty.pcd.bin"), "{e}");
    }
    let missing = dir.path().join("missing.bin");
    assert_eq!(read_kitti_bin(&missing).unwrap_err().code(), ErrorCode::Io);
}

#[test]
fn fifty_million_points_are_refused_before_reading() {
    let dir = tempfile::tempdir().unwrap();
    let n: u64 = 50_000_000;
    assert!(n > MAX_POINTS_PER_FILE);
    // Sparse files: no disk blocks, no memory; the readers must refuse from the size alone.
    let nus = dir.path().join("huge.pcd.bin");
    std::fs::File::create(&nus).unwrap().set_len(n * 20).unwrap();
    let kitti = dir.path().join("huge.bin");
    std::fs::File::create(&kitti).unwrap().set_len(n * 16).unwrap();
    // A PCD whose header announces 50 M points, followed by the sparse data.
    let pcd = dir.path().join("huge.pcd");
    let header = format!(
        "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {n}\n\
         HEIGHT 1\nPOINTS {n}\nDATA binary\n"
    );
    std::fs::write(&pcd, &header).unwrap();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&pcd)
        .unwrap()
        .set_len(header.len() as u64 + n * 16)
        .unwrap();
    for (path, format) in
        [(&nus, PointFormat::NuScenesBin), (&kitti, PointFormat::KittiBin), (&pcd, PointFormat::Pcd)]
    {
        let e = read_points(path, format).unwrap_err();
        assert_eq!(e.code(), ErrorCode::TooLarge, "{e}");
        let msg = e.to_string();
        assert!(msg.contains("50000000 points") && msg.contains("16777216"), "{msg}");
    }
}

// ---------------------------------------------------------------- bad PCD input

const XYZI_HEADER: &str = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\n\
                           COUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n";

fn xyzi_header(n: usize, data: &str) -> String {
    XYZI_HEADER.replace("{n}", &n.to_string()).replace("{data}", data)
}

fn xyzi_binary(points: &[[f32; 4]]) -> Vec<u8> {
    points.iter().flatten().flat_map(|v| v.to_le_bytes()).collect()
}

fn sample_points(n: usize) -> Vec<[f32; 4]> {
    (0..n)
        .map(|i| [i as f32 * 0.5 - 3.0, (i % 7) as f32 - 2.25, -1.5 + i as f32 * 0.01, (i % 5) as f32 * 0.25])
        .collect()
}

fn as_points(values: &[[f32; 4]]) -> Vec<Point> {
    values
        .iter()
        .map(|&[x_m, y_m, z_m, intensity]| Point { x_m, y_m, z_m, intensity, time_lag_s: 0.0 })
        .collect()
}

#[test]
fn pcd_header_that_lies_about_its_point_count() {
    let values = sample_points(10);
    // Says 12 points, holds 10: expected vs found bytes.
    let mut file = xyzi_header(12, "binary").into_bytes();
    file.extend(xyzi_binary(&values));
    let e = parse_pcd(&file, "more.pcd").unwrap_err();
    assert_eq!(e.code(), ErrorCode::Format);
    let msg = e.to_string();
    assert!(msg.contains("POINTS 12 x 16 bytes per point needs 192 bytes, found 160 bytes"), "{msg}");
    // Says 8 points, holds 10: the last two records are data, not zero padding.
    let mut file = xyzi_header(8, "binary").into_bytes();
    file.extend(xyzi_binary(&values));
    let msg = parse_pcd(&file, "fewer.pcd").unwrap_err().to_string();
    assert!(msg.contains("gives 128 bytes, found 160 bytes") && msg.contains("not zero padding"), "{msg}");
    // Zero padding of any length, and a partial record of anything, are accepted.
    for padding in [vec![0u8; 3906], vec![7u8; 15]] {
        let mut file = xyzi_header(10, "binary").into_bytes();
        file.extend(xyzi_binary(&values));
        file.extend(&padding);
        assert_eq!(parse_pcd(&file, "pad.pcd").unwrap().points, as_points(&values));
    }
    // ascii: too few lines and too many lines.
    let lines: String = values.iter().map(|v| format!("{} {} {} {}\n", v[0], v[1], v[2], v[3])).collect();
    let msg = parse_pcd(format!("{}{lines}", xyzi_header(11, "ascii")).as_bytes(), "a.pcd")
        .unwrap_err()
        .to_string();
    assert!(msg.contains("POINTS is 11 but the data ends after 10 points"), "{msg}");
    let msg =
        parse_pcd(format!("{}{lines}", xyzi_header(9, "ascii")).as_bytes(), "a.pcd").unwrap_err().to_string();
    assert!(msg.contains("line 21: more point lines than the header's POINTS 9"), "{msg}");
    // WIDTH x HEIGHT must equal POINTS.
    let header = xyzi_header(10, "binary").replace("HEIGHT 1", "HEIGHT 2");
    let msg = parse_pcd(header.as_bytes(), "wh.pcd").unwrap_err().to_string();
    assert!(msg.contains("POINTS 10 disagrees with WIDTH x HEIGHT = 10 x 2"), "{msg}");
}

#[test]
fn pcd_unknown_type_and_missing_field() {
    let header = xyzi_header(0, "binary").replace("TYPE F F F F", "TYPE F F F X");
    let e = parse_pcd(header.as_bytes(), "type.pcd").unwrap_err();
    assert_eq!(e.code(), ErrorCode::Format);
    assert!(e.to_string().contains("TYPE of field 'intensity': unknown type 'X'"), "{e}");

    let header = xyzi_header(0, "binary").replace("FIELDS x y z intensity", "FIELDS a y z intensity");
    let msg = parse_pcd(header.as_bytes(), "nox.pcd").unwrap_err().to_string();
    assert!(msg.contains("missing field 'x'") && msg.contains("the file has: a y z intensity"), "{msg}");
    let header = xyzi_header(0, "binary").replace("FIELDS x y z intensity", "FIELDS x y z i");
    let msg = parse_pcd(header.as_bytes(), "noi.pcd").unwrap_err().to_string();
    assert!(msg.contains("missing field 'intensity'"), "{msg}");
}

#[test]
fn pcd_empty_file_and_zero_points() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.pcd");
    std::fs::write(&empty, b"").unwrap();
    let e = read_pcd(&empty).unwrap_err();
    assert_eq!(e.code(), ErrorCode::Format);
    assert!(e.to_string().contains("empty file") && e.to_string().contains("empty.pcd"), "{e}");
    // POINTS 0 is a legitimate empty cloud in every encoding.
    for data in ["ascii", "binary"] {
        assert!(parse_pcd(xyzi_header(0, data).as_bytes(), "zero.pcd").unwrap().is_empty());
    }
    let mut compressed = xyzi_header(0, "binary_compressed").into_bytes();
    compressed.extend([0u8; 8]);
    assert!(parse_pcd(&compressed, "zero.pcd").unwrap().is_empty());
    // A binary file that is not a PCD at all.
    let bytes = std::fs::read(nuscenes_lidar()).unwrap();
    assert_eq!(parse_pcd(&bytes, "bin.pcd").unwrap_err().code(), ErrorCode::Format);
}

#[test]
fn pcd_ascii_malformed_number_names_the_line() {
    let mut text = xyzi_header(3, "ascii");
    text.push_str("1 2 3 4\n\n5 6 7 8\n9 1O 11 12\n");
    let e = parse_pcd(text.as_bytes(), "bad.pcd").unwrap_err();
    assert_eq!(e.code(), ErrorCode::Format);
    // The header has 11 lines; the data lines are 12, 13 (blank), 14 and 15.
    let msg = e.to_string();
    assert!(
        msg.contains("bad.pcd") && msg.contains("line 15, field 'y': cannot read '1O' as a number"),
        "{msg}"
    );
    let mut text = xyzi_header(1, "ascii");
    text.push_str("1 2 3\n");
    let msg = parse_pcd(text.as_bytes(), "short.pcd").unwrap_err().to_string();
    assert!(msg.contains("line 12: 3 values, expected 4"), "{msg}");
}

/// A PCD with every kind of field: required ones of several types, skipped ones with COUNT > 1.
struct MixedPcd {
    header: String,
    binary: Vec<u8>,
    compressed_payload: Vec<u8>,
    ascii: String,
    expected: Vec<Point>,
}

fn mixed_pcd(n: usize) -> MixedPcd {
    // Fields: rgb (U4), intensity (U1), _ (padding, 3 x U1), x (F8), ring (U2), y (F4), z (F2), t (I4 x 2).
    let header = format!(
        "VERSION 0.7\nFIELDS rgb intensity _ x ring y z t\nSIZE 4 1 1 8 2 4 2 4\nTYPE U U U F U F F I\n\
         COUNT 1 1 3 1 1 1 1 2\nWIDTH {n}\nHEIGHT 1\nPOINTS {n}\nDATA "
    );
    let mut columns: Vec<Vec<u8>> = vec![Vec::new(); 8];
    let mut binary = Vec::new();
    let mut ascii = String::new();
    let mut expected = Vec::new();
    for i in 0..n {
        let x = i as f64 * 0.25 - 40.0;
        let y = (i % 13) as f32 * -1.5;
        let z = half::f16::from_f32(((i % 9) as f32) * 0.5 - 2.0); // exact in f16
        let intensity = (i * 37 % 256) as u8;
        let ring = (i % 64) as u16;
        let rgb = 0x00ff_8000u32 + i as u32;
        let fields: [Vec<u8>; 8] = [
            rgb.to_le_bytes().to_vec(),
            vec![intensity],
            vec![0xAB, 0xCD, 0xEF],
            x.to_le_bytes().to_vec(),
            ring.to_le_bytes().to_vec(),
            y.to_le_bytes().to_vec(),
            z.to_le_bytes().to_vec(),
            [(-(i as i32)).to_le_bytes(), 5i32.to_le_bytes()].concat(),
        ];
        for (column, bytes) in columns.iter_mut().zip(&fields) {
            column.extend(bytes);
            binary.extend(bytes);
        }
        ascii.push_str(&format!(
            "{rgb} {intensity} 171 205 239 {x} {ring} {y} {} {} 5\n",
            z.to_f32(),
            -(i as i32)
        ));
        expected.push(Point {
            x_m: x as f32,
            y_m: y,
            z_m: z.to_f32(),
            // A U 1 intensity field is read as 0..255.
            intensity: f32::from(intensity) / 255.0,
            time_lag_s: 0.0,
        });
    }
    MixedPcd { header, binary, compressed_payload: columns.concat(), ascii, expected }
}

/// A small greedy LZF compressor (liblzf's format), so the test does not trust the reader's
/// own code: literal runs of up to 32 bytes, back-references of 3..=264 bytes up to 8192 back.
fn lzf_compress(data: &[u8]) -> Vec<u8> {
    fn flush(out: &mut Vec<u8>, literal: &mut Vec<u8>) {
        for run in literal.chunks(32) {
            out.push(run.len() as u8 - 1);
            out.extend_from_slice(run);
        }
        literal.clear();
    }
    let (mut out, mut literal, mut i) = (Vec::new(), Vec::new(), 0);
    while i < data.len() {
        let (mut best_len, mut best_dist) = (0, 0);
        for j in i.saturating_sub(8192)..i {
            let mut len = 0;
            while len < 264 && i + len < data.len() && data[j + len] == data[i + len] {
                len += 1;
            }
            if len > best_len {
                (best_len, best_dist) = (len, i - j);
            }
        }
        if best_len >= 3 {
            flush(&mut out, &mut literal);
            let (len, d) = (best_len - 2, best_dist - 1);
            if len < 7 {
                out.push(((len << 5) | (d >> 8)) as u8);
            } else {
                out.push(((7 << 5) | (d >> 8)) as u8);
                out.push((len - 7) as u8);
            }
            out.push((d & 0xff) as u8);
            i += best_len;
        } else {
            literal.push(data[i]);
            i += 1;
        }
    }
    flush(&mut out, &mut literal);
    out
}

#[test]
fn pcd_encodings_and_field_types_agree() {
    let pcd = mixed_pcd(300);
    let mut binary = format!("{}binary\n", pcd.header).into_bytes();
    binary.extend(&pcd.binary);
    let ascii = format!("{}ascii\n{}", pcd.header, pcd.ascii);
    let packed = lzf_compress(&pcd.compressed_payload);
    assert!(packed.len() < pcd.compressed_payload.len() / 2, "the test compressor found back-references");
    let mut compressed = format!("{}binary_compressed\n", pcd.header).into_bytes();
    compressed.extend((packed.len() as u32).to_le_bytes());
    compressed.extend((pcd.compressed_payload.len() as u32).to_le_bytes());
    compressed.extend(&packed);

    for (label, bytes) in
        [("binary", binary.as_slice()), ("ascii", ascii.as_bytes()), ("compressed", &compressed)]
    {
        let cloud = parse_pcd(bytes, label).unwrap();
        assert_eq!(cloud.points, pcd.expected, "{label}");
    }

    // Corrupt LZF data and a wrong uncompressed size are format errors.
    let mut bad = compressed.clone();
    let at = bad.len() - packed.len();
    bad[at] = 0xFF; // the first run becomes a back-reference before the start of the output
    let msg = parse_pcd(&bad, "lzf.pcd").unwrap_err().to_string();
    assert!(msg.contains("LZF stream") && msg.contains("bytes back but only 0"), "{msg}");
    let mut bad = compressed.clone();
    let at = bad.len() - packed.len() - 4;
    bad[at..at + 4].copy_from_slice(&1000u32.to_le_bytes());
    let msg = parse_pcd(&bad, "size.pcd").unwrap_err().to_string();
    assert!(
        msg.contains(&format!("needs {} bytes uncompressed, the data says 1000", pcd.binary.len())),
        "{msg}"
    );
    let msg = parse_pcd(&compressed[..compressed.len() - 10], "cut.pcd").unwrap_err().to_string();
    assert!(
        msg.contains(&format!("{} compressed bytes expected, found {}", packed.len(), packed.len() - 10)),
        "{msg}"
    );
}

#[test]
fn pcd_every_scalar_type_for_a_required_field() {
    // The intensity's full scale: 255 for 8-bit integers, 65535 for 16-bit, by range otherwise
    // (the largest value, 0 when all are negative, rounded up to 1, 255, 65535 or itself).
    for (ty, size, bytes, value, full_scale) in [
        ("U", 1, vec![200u8], 200.0, 255.0),
        ("U", 2, 60_000u16.to_le_bytes().to_vec(), 60_000.0, 65_535.0),
        ("U", 4, 70_000u32.to_le_bytes().to_vec(), 70_000.0, 70_000.0),
        ("U", 8, 12u64.to_le_bytes().to_vec(), 12.0, 255.0),
        ("I", 1, (-100i8).to_le_bytes().to_vec(), -100.0, 255.0),
        ("I", 2, (-30_000i16).to_le_bytes().to_vec(), -30_000.0, 65_535.0),
        ("I", 4, (-70_000i32).to_le_bytes().to_vec(), -70_000.0, 1.0),
        ("I", 8, (-12i64).to_le_bytes().to_vec(), -12.0, 1.0),
        ("F", 2, half::f16::from_f32(0.375).to_le_bytes().to_vec(), 0.375, 1.0),
        ("F", 4, 0.25f32.to_le_bytes().to_vec(), 0.25, 1.0),
        ("F", 4, 100f32.to_le_bytes().to_vec(), 100.0, 255.0),
        ("F", 8, 0.125f64.to_le_bytes().to_vec(), 0.125, 1.0),
    ] {
        let header = xyzi_header(1, "binary")
            .replace("SIZE 4 4 4 4", &format!("SIZE 4 4 4 {size}"))
            .replace("TYPE F F F F", &format!("TYPE F F F {ty}"));
        let mut file = header.into_bytes();
        file.extend(&xyzi_binary(&[[1.0, 2.0, 3.0, 0.0]])[..12]);
        file.extend(&bytes);
        let cloud = parse_pcd(&file, "t.pcd").unwrap();
        assert_eq!(cloud.points, as_points(&[[1.0, 2.0, 3.0, value / full_scale]]), "{ty}{size}");
        assert_eq!(cloud.intensity_full_scale, full_scale, "{ty}{size}");
    }
    let header = xyzi_header(1, "binary").replace("SIZE 4 4 4 4", "SIZE 4 4 4 1");
    let msg = parse_pcd(header.as_bytes(), "f1.pcd").unwrap_err().to_string();
    assert!(msg.contains("SIZE of field 'intensity' (TYPE F): 1, expected 2, 4 or 8"), "{msg}");
}

// ---------------------------------------------------------------- Argoverse 2

#[cfg(feature = "av2")]
mod av2 {
    use std::sync::Arc;

    use arrow_array::{ArrayRef, Float32Array, Int32Array, RecordBatch, UInt8Array};
    use arrow_ipc::writer::{FileWriter, IpcWriteOptions};
    use arrow_ipc::CompressionType;
    use arrow_schema::{Field, Schema};
    use lidar2map::points::{parse_av2_feather, read_av2_feather};

    use super::*;

    #[test]
    fn real_sweeps_in_the_ego_frame() {
        let dir = data("av2-7fab2350/sensors/lidar");
        for (file, expected) in
            [("315966265259836000.feather", 99_229), ("315966265360032000.feather", 99_466)]
        {
            let path = dir.join(file);
            assert_eq!(PointFormat::from_path(&path).unwrap(), PointFormat::Av2Feather);
            let cloud = read_points(&path, PointFormat::Av2Feather).unwrap();
            assert_eq!(cloud.len(), expected, "{file}");
            assert_eq!(cloud.ring.len(), expected);
            // Two stacked 32-beam VLP-32C: laser_number 0..=63, every one present.
            let mut seen = [false; 64];
            cloud.ring.iter().for_each(|&r| seen[usize::from(r)] = true);
            assert!(seen.iter().all(|&s| s), "{file}: lasers seen {seen:?}");
            assert!(cloud.points.iter().all(|p| (0.0..=1.0).contains(&p.intensity) && p.time_lag_s == 0.0));
            assert_eq!(cloud.intensity_full_scale, 255.0, "{file}: u8 intensity read as 0..1");
            // Ego frame: origin at the rear axle, a few decimetres above the road (the LiDAR
            // itself is about 1.9 m up), points all around it.
            let ground = ground_z_near(&cloud);
            assert!((-0.6..0.0).contains(&ground), "{file}: road height near the car {ground}");
            assert!(emptiest_quadrant_fraction(&cloud) > 0.1, "{file}");
            let bytes = std::fs::read(&path).unwrap();
            assert_eq!(parse_av2_feather(&bytes, file).unwrap(), cloud);
        }
    }

    /// An Arrow IPC file holding the batch of `columns` twice.
    fn feather(columns: Vec<(&str, ArrayRef)>, compression: Option<CompressionType>) -> Vec<u8> {
        let fields: Vec<Field> =
            columns.iter().map(|(n, a)| Field::new(*n, a.data_type().clone(), a.null_count() > 0)).collect();
        let schema = Arc::new(Schema::new(fields));
        let batch =
            RecordBatch::try_new(schema.clone(), columns.into_iter().map(|(_, a)| a).collect()).unwrap();
        let options = IpcWriteOptions::default().try_with_compression(compression).unwrap();
        let mut out = Vec::new();
        let mut writer = FileWriter::try_new_with_options(&mut out, &schema, options).unwrap();
        writer.write(&batch).unwrap();
        writer.write(&batch).unwrap();
        writer.finish().unwrap();
        drop(writer);
        out
    }

    #[test]
    fn f32_columns_lz4_and_errors() {
        let x: ArrayRef = Arc::new(Float32Array::from(vec![1.5, -2.0, 30.25]));
        let y: ArrayRef = Arc::new(Float32Array::from(vec![0.5, 4.0, -7.75]));
        let z: ArrayRef = Arc::new(Float32Array::from(vec![-0.25, 0.0, 2.0]));
        let intensity: ArrayRef = Arc::new(UInt8Array::from(vec![0, 17, 255]));
        let laser: ArrayRef = Arc::new(UInt8Array::from(vec![3, 40, 63]));
        let offset: ArrayRef = Arc::new(Int32Array::from(vec![0, 1000, 2000]));
        let all = vec![
            ("offset_ns", offset),
            ("z", z.clone()),
            ("x", x.clone()),
            ("y", y.clone()),
            ("intensity", intensity.clone()),
            ("laser_number", laser),
        ];
        let expected =
            as_points(&[[1.5, 0.5, -0.25, 0.0], [-2.0, 4.0, 0.0, 17.0 / 255.0], [30.25, -7.75, 2.0, 1.0]]);
        for compression in [None, Some(CompressionType::LZ4_FRAME)] {
            let cloud = parse_av2_feather(&feather(all.clone(), compression), "f32.feather").unwrap();
            assert_eq!(cloud.points, [expected.clone(), expected.clone()].concat(), "{compression:?}");
            assert_eq!(cloud.ring, vec![3, 40, 63, 3, 40, 63]);
        }
        // Without laser_number: no ring.
        let no_ring = feather(all[..5].to_vec(), None);
        assert!(parse_av2_feather(&no_ring, "r.feather").unwrap().ring.is_empty());

        let no_x = feather(vec![("y", y.clone()), ("z", z.clone()), ("intensity", intensity.clone())], None);
        let e = parse_av2_feather(&no_x, "nox.feather").unwrap_err();
        assert_eq!(e.code(), ErrorCode::Format);
        assert!(
            e.to_string().contains("missing column 'x'") && e.to_string().contains("y z intensity"),
            "{e}"
        );
        let x_int: ArrayRef = Arc::new(Int32Array::from(vec![1, 2, 3]));
        let wrong = feather(
            vec![("x", x_int), ("y", y.clone()), ("z", z.clone()), ("intensity", intensity.clone())],
            None,
        );
        let msg = parse_av2_feather(&wrong, "t.feather").unwrap_err().to_string();
        assert!(msg.contains("column 'x': type Int32, expected Float16 or Float32"), "{msg}");
        let with_null: ArrayRef = Arc::new(Float32Array::from(vec![Some(1.0), None, Some(3.0)]));
        let nulls = feather(vec![("x", x), ("y", y), ("z", with_null), ("intensity", intensity)], None);
        let msg = parse_av2_feather(&nulls, "n.feather").unwrap_err().to_string();
        assert!(msg.contains("column 'z': 1 null values"), "{msg}");
    }

    #[test]
    fn not_a_feather_file() {
        let dir = tempfile::tempdir().unwrap();
        let empty = dir.path().join("empty.feather");
        std::fs::write(&empty, b"").unwrap();
        let e = read_av2_feather(&empty).unwrap_err();
        assert_eq!(e.code(), ErrorCode::Format);
        assert!(e.to_string().contains("empty") && e.to_string().contains("empty.feather"), "{e}");
        let pcd = std::fs::read(data("pcd/251370668.pcd")).unwrap();
        let msg = parse_av2_feather(&pcd, "pcd.feather").unwrap_err().to_string();
        assert!(msg.contains("not an Arrow IPC file"), "{msg}");
        // A real file cut short loses its footer.
        let real = std::fs::read(data("av2-7fab2350/sensors/lidar/315966265259836000.feather")).unwrap();
        let msg = parse_av2_feather(&real[..real.len() / 2], "cut.feather").unwrap_err().to_string();
        assert!(msg.contains("does not end with \"ARROW1\""), "{msg}");
    }
}
