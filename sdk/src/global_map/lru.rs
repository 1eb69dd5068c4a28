//! Which tiles are in memory: an optional bound on resident tiles, least-recently-used
//! eviction, and spill files for evicted tiles that the map directory does not already hold.
//!
//! A tile is in one of three places: resident (in memory), spilled (in this map's spill
//! directory), or stored (unchanged since the last save or load, so the map directory's file
//! is its content). Evicting a stored-clean tile costs nothing; a changed one is written to
//! the spill directory.

use std::borrow::Cow;
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use super::tile::{Tile, TileKey, TileShape};
use crate::error::{Error, Result};

/// A bound on the memory a map holds: at most `max_resident_tiles` tiles in memory, the
/// others in files under `spill_dir` (a directory of this map's own; created if missing).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TileBudget {
    /// Most tiles held in memory at once (at least 1).
    pub max_resident_tiles: usize,
    /// Directory for evicted tiles. The map removes its spill files when dropped.
    pub spill_dir: PathBuf,
}

/// A tile as the last committed manifest lists it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct CommittedTile {
    /// File name under the map directory's `tiles/`.
    pub(crate) file: String,
    /// File size, bytes.
    pub(crate) bytes: u64,
    /// CRC-32 of the whole file.
    pub(crate) crc32: u32,
}

#[derive(Debug)]
pub(crate) enum Place {
    Resident(Box<Tile>),
    Spilled(PathBuf),
    Stored,
}

#[derive(Debug)]
pub(crate) struct Entry {
    pub(crate) place: Place,
    /// Changed since the last save or load.
    pub(crate) dirty: bool,
    /// The tile's file in the map directory `Tiles::store_dir`, if any.
    pub(crate) committed: Option<CommittedTile>,
    pub(crate) last_used: u64,
}

/// All tiles of a map and where they are.
#[derive(Debug)]
pub(crate) struct Tiles {
    pub(crate) entries: HashMap<TileKey, Entry>,
    pub(crate) shape: TileShape,
    pub(crate) prior_log_odds: Vec<f32>,
    pub(crate) budget: Option<TileBudget>,
    /// The map directory of the last save or load.
    pub(crate) store_dir: Option<PathBuf>,
    clock: u64,
    resident: usize,
}

pub(crate) fn tile_problem(path: &Path, key: TileKey, what: impl std::fmt::Display) -> Error {
    Error::MapStore { path: path.to_path_buf(), what: format!("{key}: {what}") }
}

/// Reads and checks one tile file.
pub(crate) fn read_tile_file(path: &Path, key: TileKey, shape: &TileShape) -> Result<(Tile, Vec<u8>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let tile = Tile::decode(&bytes, key, shape).map_err(|what| tile_problem(path, key, what))?;
    Ok((tile, bytes))
}

impl Tiles {
    pub(crate) fn new(shape: TileShape, prior_log_odds: Vec<f32>) -> Self {
        Tiles {
            entries: HashMap::new(),
            shape,
            prior_log_odds,
            budget: None,
            store_dir: None,
            clock: 0,
            resident: 0,
        }
    }

    pub(crate) fn resident_count(&self) -> usize {
        self.resident
    }

    /// Sets or clears the budget, evicting tiles as needed.
    pub(crate) fn set_budget(&mut self, budget: Option<TileBudget>) -> Result<()> {
        if let Some(b) = &budget {
            if b.max_resident_tiles == 0 {
                return Err(Error::InvalidArgument(
                    "tile budget: max_resident_tiles: expected at least 1, found 0".into(),
                ));
            }
            std::fs::create_dir_all(&b.spill_dir).map_err(|e| Error::io(&b.spill_dir, e))?;
        }
        self.budget = budget;
        self.evict_over_budget(&HashSet::new())
    }

    /// The most tiles one step may hold at once.
    pub(crate) fn max_resident(&self) -> usize {
        self.budget.as_ref().map_or(usize::MAX, |b| b.max_resident_tiles)
    }

    fn spill_path(&self, key: TileKey) -> Option<PathBuf> {
        self.budget.as_ref().map(|b| b.spill_dir.join(format!("spill_{}_{}.l2t", key.tx, key.ty)))
    }

    /// The path of a stored tile's file.
    pub(crate) fn stored_path(&self, entry: &Entry) -> Option<PathBuf> {
        let (dir, c) = (self.store_dir.as_ref()?, entry.committed.as_ref()?);
        Some(dir.join("tiles").join(&c.file))
    }

    /// Makes `keys` resident (creating prior-filled tiles for new keys), evicting the least
    /// recently used other tiles to stay within the budget. `keys.len()` must not exceed it.
    pub(crate) fn ensure_resident(&mut self, keys: &[TileKey]) -> Result<()> {
        if keys.len() > self.max_resident() {
            return Err(Error::Internal(format!(
                "{} tiles requested at once, budget {}",
                keys.len(),
                self.max_resident()
            )));
        }
        let protect: HashSet<TileKey> = keys.iter().copied().collect();
        for &key in keys {
            self.clock += 1;
            let clock = self.clock;
            if let Some(Entry { place: Place::Resident(_), last_used, .. }) = self.entries.get_mut(&key) {
                *last_used = clock;
                continue;
            }
            if self.resident >= self.max_resident() {
                self.evict_one(&protect)?;
            }
            let tile = match self.entries.get(&key) {
                None => None,
                Some(entry) => Some(self.load(key, entry)?),
            };
            match (tile, self.entries.get_mut(&key)) {
                (Some(tile), Some(entry)) => {
                    if let Place::Spilled(path) = &entry.place {
                        // The tile lives in memory again; its spill copy is stale from now on.
                        let _ = std::fs::remove_file(path);
                    }
                    entry.place = Place::Resident(Box::new(tile));
                    entry.last_used = clock;
                }
                _ => {
                    let tile = Tile::new(&self.shape, &self.prior_log_odds);
                    self.entries.insert(
                        key,
                        Entry {
                            place: Place::Resident(Box::new(tile)),
                            dirty: true,
                            committed: None,
                            last_used: clock,
                        },
                    );
                }
            }
            self.resident += 1;
        }
        Ok(())
    }

    /// Reads a non-resident tile from its spill or store file.
    fn load(&self, key: TileKey, entry: &Entry) -> Result<Tile> {
        let path = match &entry.place {
            Place::Resident(t) => return Ok((**t).clone()),
            Place::Spilled(p) => p.clone(),
            Place::Stored => self
                .stored_path(entry)
                .ok_or_else(|| Error::Internal(format!("{key} is stored but has no committed file")))?,
        };
        let (tile, bytes) = read_tile_file(&path, key, &self.shape)?;
        if let (Place::Stored, Some(c)) = (&entry.place, &entry.committed) {
            let crc = crc32fast::hash(&bytes);
            if crc != c.crc32 {
                return Err(tile_problem(
                    &path,
                    key,
                    format!("checksum: expected crc32 {:08x} (manifest), found {crc:08x}", c.crc32),
                ));
            }
        }
        Ok(tile)
    }

    /// A tile for reading: borrowed when resident, read from disk otherwise; `None` when the
    /// map has no such tile.
    pub(crate) fn read(&self, key: TileKey) -> Result<Option<Cow<'_, Tile>>> {
        match self.entries.get(&key) {
            None => Ok(None),
            Some(Entry { place: Place::Resident(t), .. }) => Ok(Some(Cow::Borrowed(&**t))),
            Some(entry) => Ok(Some(Cow::Owned(self.load(key, entry)?))),
        }
    }

    /// Evicts least recently used tiles outside `protect` until the budget holds.
    pub(crate) fn evict_over_budget(&mut self, protect: &HashSet<TileKey>) -> Result<()> {
        while self.resident > self.max_resident() {
            if !self.evict_one(protect)? {
                break;
            }
        }
        Ok(())
    }

    /// Evicts the least recently used resident tile outside `protect`; false when none.
    fn evict_one(&mut self, protect: &HashSet<TileKey>) -> Result<bool> {
        let victim = self
            .entries
            .iter()
            .filter(|(k, e)| matches!(e.place, Place::Resident(_)) && !protect.contains(k))
            .min_by_key(|(_, e)| e.last_used)
            .map(|(k, _)| *k);
        let Some(key) = victim else { return Ok(false) };
        let spill_path = self.spill_path(key);
        let store_ok = self.store_dir.is_some();
        let Some(entry) = self.entries.get_mut(&key) else { return Ok(false) };
        let new_place = if !entry.dirty && entry.committed.is_some() && store_ok {
            Place::Stored
        } else {
            let path =
                spill_path.ok_or_else(|| Error::Internal("eviction without a spill directory".into()))?;
            if let Place::Resident(tile) = &entry.place {
                let bytes = tile.encode(key, &self.shape);
                std::fs::write(&path, bytes).map_err(|e| Error::io(&path, e))?;
            }
            Place::Spilled(path)
        };
        entry.place = new_place;
        self.resident -= 1;
        Ok(true)
    }

    /// Marks `key` changed and recently used.
    pub(crate) fn touch_dirty(&mut self, key: TileKey) {
        self.clock += 1;
        if let Some(e) = self.entries.get_mut(&key) {
            e.dirty = true;
            e.last_used = self.clock;
        }
    }

    /// Inserts a tile read from a map directory (clean, committed there).
    pub(crate) fn insert_loaded(&mut self, key: TileKey, tile: Option<Tile>, committed: CommittedTile) {
        self.clock += 1;
        let place = match tile {
            Some(t) if self.resident < self.max_resident() => {
                self.resident += 1;
                Place::Resident(Box::new(t))
            }
            _ => Place::Stored,
        };
        self.entries
            .insert(key, Entry { place, dirty: false, committed: Some(committed), last_used: self.clock });
    }

    /// Removes this map's spill files.
    fn remove_spill_files(&mut self) {
        for e in self.entries.values() {
            if let Place::Spilled(p) = &e.place {
                let _ = std::fs::remove_file(p);
            }
        }
    }
}

impl Drop for Tiles {
    fn drop(&mut self) {
        self.remove_spill_files();
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{assert_same_map, integrate_frames};
    use super::super::{GlobalMap, GlobalMapConfig, LoadOptions, Storage};
    use super::*;

    fn config() -> GlobalMapConfig {
        GlobalMapConfig { storage: Storage::F16, tile_cells: 64, ..GlobalMapConfig::map_setting() }
    }

    #[test]
    fn a_budget_bounds_resident_tiles_and_spilled_tiles_round_trip() {
        let tmp = tempfile::tempdir().unwrap();
        let spill_dir = tmp.path().join("spill");
        let budget = TileBudget { max_resident_tiles: 12, spill_dir: spill_dir.clone() };
        let mut bounded = GlobalMap::new(config()).unwrap();
        bounded.set_tile_budget(Some(budget.clone())).unwrap();
        let mut unbounded = GlobalMap::new(config()).unwrap();
        // A single frame covers more tiles than the budget: it is fused in chunks.
        for k in 0..12 {
            integrate_frames(&mut bounded, k..k + 1);
            integrate_frames(&mut unbounded, k..k + 1);
            assert!(
                bounded.resident_tile_count() <= 12,
                "frame {k}: {} resident",
                bounded.resident_tile_count()
            );
        }
        assert!(bounded.tile_count() > 3 * 12, "{} tiles", bounded.tile_count());
        assert_eq!(bounded.resident_bytes(), 12 * 64 * 64 * (4 * 2 + 2));
        assert_same_map(&bounded, &unbounded);
        let rect = bounded.bounds().unwrap();
        assert_eq!(bounded.rasterize(&rect).unwrap(), unbounded.rasterize(&rect).unwrap());

        // Saving writes the spilled tiles too; a bounded load reads lazily from the directory.
        let dir = tmp.path().join("map");
        bounded.save(&dir).unwrap();
        assert!(bounded.resident_tile_count() <= 12);
        let loaded =
            GlobalMap::load(&dir, LoadOptions { strict: true, budget: Some(budget.clone()) }).unwrap();
        let mut loaded = loaded.map;
        assert!(loaded.resident_tile_count() <= 12);
        assert_same_map(&loaded, &unbounded);
        integrate_frames(&mut loaded, 12..15);
        integrate_frames(&mut unbounded, 12..15);
        assert!(loaded.resident_tile_count() <= 12);
        assert_same_map(&loaded, &unbounded);

        // Spill files go with the maps.
        drop(bounded);
        drop(loaded);
        assert_eq!(std::fs::read_dir(&spill_dir).unwrap().count(), 0);
        let e = GlobalMap::new(config())
            .unwrap()
            .set_tile_budget(Some(TileBudget { max_resident_tiles: 0, spill_dir }))
            .unwrap_err();
        assert!(e.to_string().contains("max_resident_tiles"), "{e}");
    }
}
