//! One square tile of a global map: a log-odds plane per class and an observation count per
//! cell, and the tile's binary file format (shared by saved maps and spill files).
//!
//! Layout in memory: `log_odds[(row * n + col) * classes + class]` (classes interleaved, so a
//! row span of cells is one contiguous run), `counts[row * n + col]`, with `n = tile_cells`,
//! row along world y (row 0 = smallest y) and col along world x.
//!
//! File (little-endian): magic `L2MTILE\0`, format version `u32`, `tx i32`, `ty i32`,
//! `tile_cells u32`, `classes u32`, storage `u32` (0 = f32, 1 = f16), the log-odds values,
//! the counts as `u16`, then the CRC-32 (IEEE) of all preceding bytes as `u32`.

use half::f16;
use half::slice::HalfFloatSliceExt;
use serde::{Deserialize, Serialize};

use super::config::Storage;

/// Integer coordinates of a tile in the world frame: tile `(tx, ty)` covers
/// `x in [tx, tx + 1) * tile_size_m`, `y in [ty, ty + 1) * tile_size_m`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct TileKey {
    /// Tile index along world x.
    pub tx: i32,
    /// Tile index along world y.
    pub ty: i32,
}

impl std::fmt::Display for TileKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "tile ({}, {})", self.tx, self.ty)
    }
}

/// The log-odds planes of a tile in the map's storage type.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum LogOdds {
    F32(Vec<f32>),
    F16(Vec<f16>),
}

/// A resident tile.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Tile {
    pub(crate) log_odds: LogOdds,
    pub(crate) counts: Vec<u16>,
}

/// What a tile file must hold to belong to a map.
#[derive(Clone, Copy, Debug)]
pub(crate) struct TileShape {
    pub(crate) tile_cells: usize,
    pub(crate) classes: usize,
    pub(crate) storage: Storage,
}

const MAGIC: [u8; 8] = *b"L2MTILE\0";
/// Version of the tile file format.
pub(crate) const TILE_FORMAT_VERSION: u32 = 1;
const HEADER_BYTES: usize = 32;

impl TileShape {
    pub(crate) fn cells(&self) -> usize {
        self.tile_cells * self.tile_cells
    }

    /// Size of a tile file of this shape, bytes.
    pub(crate) fn file_bytes(&self) -> usize {
        HEADER_BYTES + self.cells() * (self.classes * self.storage.bytes_per_value() + 2) + 4
    }

    /// Memory of a resident tile of this shape, bytes (payload only).
    pub(crate) fn memory_bytes(&self) -> usize {
        self.cells() * (self.classes * self.storage.bytes_per_value() + 2)
    }
}

impl Tile {
    /// A tile in which every cell holds the prior and no observation.
    pub(crate) fn new(shape: &TileShape, prior_log_odds: &[f32]) -> Tile {
        let cells = shape.cells();
        let log_odds = match shape.storage {
            Storage::F32 => LogOdds::F32(prior_log_odds.repeat(cells)),
            Storage::F16 => LogOdds::F16(
                prior_log_odds.iter().map(|&l| f16::from_f32(l)).collect::<Vec<_>>().repeat(cells),
            ),
        };
        Tile { log_odds, counts: vec![0; cells] }
    }

    /// The log-odds of all classes at flat cell index `cell` into `out` (`out.len()` = classes);
    /// false when `cell` is out of range.
    #[inline]
    pub(crate) fn cell_log_odds(&self, cell: usize, out: &mut [f32]) -> bool {
        let c = out.len();
        let range = cell * c..(cell + 1) * c;
        match &self.log_odds {
            LogOdds::F32(v) => v.get(range).map(|src| out.copy_from_slice(src)).is_some(),
            LogOdds::F16(v) => v.get(range).map(|src| src.convert_to_f32_slice(out)).is_some(),
        }
    }

    /// The log-odds of the cells `start ..` into `out` (`[cells, classes]`, whole cells);
    /// false when out of range.
    pub(crate) fn span_log_odds(&self, start: usize, classes: usize, out: &mut [f32]) -> bool {
        let range = start * classes..start * classes + out.len();
        match &self.log_odds {
            LogOdds::F32(v) => v.get(range).map(|src| out.copy_from_slice(src)).is_some(),
            LogOdds::F16(v) => v.get(range).map(|src| src.convert_to_f32_slice(out)).is_some(),
        }
    }

    /// The file bytes of this tile.
    pub(crate) fn encode(&self, key: TileKey, shape: &TileShape) -> Vec<u8> {
        let mut out = Vec::with_capacity(shape.file_bytes());
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&TILE_FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&key.tx.to_le_bytes());
        out.extend_from_slice(&key.ty.to_le_bytes());
        out.extend_from_slice(&(shape.tile_cells as u32).to_le_bytes());
        out.extend_from_slice(&(shape.classes as u32).to_le_bytes());
        let storage_code: u32 = match shape.storage {
            Storage::F32 => 0,
            Storage::F16 => 1,
        };
        out.extend_from_slice(&storage_code.to_le_bytes());
        match &self.log_odds {
            LogOdds::F32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
            LogOdds::F16(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_bits().to_le_bytes())),
        }
        self.counts.iter().for_each(|c| out.extend_from_slice(&c.to_le_bytes()));
        let crc = crc32fast::hash(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }

    /// Parses tile file bytes, checking the trailer checksum and that the header matches
    /// `key` and `shape`. The error text names the field, expected vs found.
    pub(crate) fn decode(bytes: &[u8], key: TileKey, shape: &TileShape) -> Result<Tile, String> {
        let expected_len = shape.file_bytes();
        if bytes.len() != expected_len {
            return Err(format!("file size: expected {expected_len} bytes, found {}", bytes.len()));
        }
        let (body, trailer) = bytes.split_at(expected_len - 4);
        let stored_crc = u32::from_le_bytes([trailer[0], trailer[1], trailer[2], trailer[3]]);
        let crc = crc32fast::hash(body);
        if crc != stored_crc {
            return Err(format!("checksum: expected crc32 {stored_crc:08x} (trailer), found {crc:08x}"));
        }
        let word = |i: usize| u32::from_le_bytes([body[i], body[i + 1], body[i + 2], body[i + 3]]);
        if body[..8] != MAGIC {
            return Err("magic: expected L2MTILE".into());
        }
        let storage_code = match shape.storage {
            Storage::F32 => 0,
            Storage::F16 => 1,
        };
        let fields = [
            ("version", TILE_FORMAT_VERSION as i64, word(8) as i64),
            ("tx", key.tx as i64, word(12) as i32 as i64),
            ("ty", key.ty as i64, word(16) as i32 as i64),
            ("tile_cells", shape.tile_cells as i64, word(20) as i64),
            ("classes", shape.classes as i64, word(24) as i64),
            ("storage", storage_code, word(28) as i64),
        ];
        for (name, expected, found) in fields {
            if expected != found {
                return Err(format!("header field {name}: expected {expected}, found {found}"));
            }
        }
        let values = shape.cells() * shape.classes;
        let payload = &body[HEADER_BYTES..];
        let (lo_bytes, count_bytes) = payload.split_at(values * shape.storage.bytes_per_value());
        let log_odds = match shape.storage {
            Storage::F32 => LogOdds::F32(
                lo_bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
            ),
            Storage::F16 => LogOdds::F16(
                lo_bytes.chunks_exact(2).map(|b| f16::from_bits(u16::from_le_bytes([b[0], b[1]]))).collect(),
            ),
        };
        let counts = count_bytes.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
        Ok(Tile { log_odds, counts })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encode_decode_round_trip_and_checks() {
        for storage in [Storage::F32, Storage::F16] {
            let shape = TileShape { tile_cells: 8, classes: 3, storage };
            let mut t = Tile::new(&shape, &[-1.0, 0.5, 2.0]);
            t.counts[5] = 7;
            if let LogOdds::F32(v) = &mut t.log_odds {
                v[70] = 1.25;
            }
            let key = TileKey { tx: -3, ty: 12 };
            let bytes = t.encode(key, &shape);
            assert_eq!(bytes.len(), shape.file_bytes());
            assert_eq!(Tile::decode(&bytes, key, &shape).unwrap(), t);
            let mut cell = [0.0f32; 3];
            assert!(t.cell_log_odds(0, &mut cell) && cell == [-1.0, 0.5, 2.0]);
            assert!(!t.cell_log_odds(64, &mut cell));
            let e = Tile::decode(&bytes, TileKey { tx: -3, ty: 13 }, &shape).unwrap_err();
            assert!(e.contains("ty"), "{e}");
            let mut flipped = bytes.clone();
            flipped[100] ^= 0x5a;
            assert!(Tile::decode(&flipped, key, &shape).unwrap_err().contains("checksum"));
            assert!(Tile::decode(&bytes[..bytes.len() - 1], key, &shape).unwrap_err().contains("file size"));
        }
    }
}
