//! Saving and loading a map directory.
//!
//! Layout: `manifest.json` (format name and version, generation, settings, trajectory, and per
//! tile its file name, size and CRC-32) and `tiles/tile_{tx}_{ty}_g{generation}.l2t` (the
//! [tile file format](super::tile)).
//!
//! A save is atomic: each changed tile goes to a new file named with the new generation
//! (written to a temporary name, fsynced, renamed), the `tiles/` directory is fsynced, then
//! the manifest is written the same way and the map directory fsynced. Files of the previous
//! generation are only removed after the new manifest is in place, so a process killed at any
//! moment leaves a directory that loads to the last complete save. Unchanged tiles keep their
//! files, so saving a long drive again writes only what changed.

use std::collections::HashSet;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::config::GlobalMapConfig;
use super::lru::{read_tile_file, tile_problem, CommittedTile, Place, TileBudget};
use super::tile::TileKey;
use super::GlobalMap;
use crate::error::{Error, Result};
use crate::pose::Pose;

/// Name of the manifest file in a map directory.
pub const MANIFEST_FILE: &str = "manifest.json";
/// The manifest's `format` value.
pub const MAP_FORMAT: &str = "lidar2map-global-map";
/// The map directory format version this SDK writes and reads.
pub const MAP_FORMAT_VERSION: u32 = 1;
const TILES_DIR: &str = "tiles";
const TILE_EXT: &str = "l2t";

#[derive(Serialize, Deserialize)]
struct Manifest {
    format: String,
    version: u32,
    generation: u64,
    config: GlobalMapConfig,
    /// `world_from_ego` per integrated local map: tx, ty, tz (m), qw, qx, qy, qz.
    trajectory: Vec<[f64; 7]>,
    tiles: Vec<ManifestTile>,
}

#[derive(Serialize, Deserialize)]
struct ManifestTile {
    tx: i32,
    ty: i32,
    file: String,
    bytes: u64,
    crc32: u32,
}

/// What a save wrote.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SaveReport {
    /// The generation written (one more than the directory's last).
    pub generation: u64,
    /// Tiles written (changed since the last save, or all for a new directory).
    pub tiles_written: usize,
    /// Tiles whose file of an earlier save was kept.
    pub tiles_kept: usize,
    /// Bytes of tile files written.
    pub bytes_written: u64,
}

/// How to load a map directory.
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// Fail on the first bad tile instead of skipping it and reporting it.
    pub strict: bool,
    /// Bound on resident tiles; tiles beyond it stay in the directory until needed.
    pub budget: Option<TileBudget>,
}

/// A tile that could not be loaded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TileProblem {
    /// The tile.
    pub key: TileKey,
    /// Its file.
    pub file: PathBuf,
    /// What was wrong (field, expected vs found).
    pub what: String,
}

impl std::fmt::Display for TileProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({}): {}", self.file.display(), self.key, self.what)
    }
}

/// A loaded map and the tiles that could not be loaded (they read as unobserved).
#[derive(Debug)]
pub struct LoadedMap {
    /// The map.
    pub map: GlobalMap,
    /// Bad tiles, each named by file; empty for a sound directory.
    pub problems: Vec<TileProblem>,
}

fn store_err(path: &Path, what: impl Into<String>) -> Error {
    Error::MapStore { path: path.to_path_buf(), what: what.into() }
}

/// Writes `bytes` to `path` atomically: a temporary file beside it, fsync, rename.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    let mut f = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
    f.write_all(bytes).map_err(|e| Error::io(&tmp, e))?;
    f.sync_all().map_err(|e| Error::io(&tmp, e))?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir).and_then(|d| d.sync_all()).map_err(|e| Error::io(dir, e))
}

fn tile_file_name(key: TileKey, generation: u64) -> String {
    format!("tile_{}_{}_g{generation}.{TILE_EXT}", key.tx, key.ty)
}

/// The generation in a tile file name, `None` for other names.
fn generation_of(name: &str) -> Option<u64> {
    let stem = name.strip_prefix("tile_")?.split('.').next()?;
    stem.rsplit_once("_g")?.1.parse().ok()
}

fn read_manifest(dir: &Path) -> Result<Manifest> {
    let path = dir.join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let manifest: Manifest =
        serde_json::from_str(&text).map_err(|e| store_err(&path, format!("not a map manifest: {e}")))?;
    if manifest.format != MAP_FORMAT {
        return Err(store_err(&path, format!("format: expected {MAP_FORMAT:?}, found {:?}", manifest.format)));
    }
    if manifest.version != MAP_FORMAT_VERSION {
        return Err(store_err(
            &path,
            format!("version: expected {MAP_FORMAT_VERSION} (this SDK), found {}", manifest.version),
        ));
    }
    Ok(manifest)
}

impl GlobalMap {
    /// Saves the map into `dir` (created if missing) as a new generation; see the
    /// [module docs](self) for the atomicity guarantees. Tiles unchanged since the last save
    /// into the same directory are not rewritten; files no longer referenced are removed.
    pub fn save(&mut self, dir: &Path) -> Result<SaveReport> {
        let tiles_dir = dir.join(TILES_DIR);
        std::fs::create_dir_all(&tiles_dir).map_err(|e| Error::io(&tiles_dir, e))?;
        let same_dir = match &self.tiles.store_dir {
            Some(d) => same_path(d, dir),
            None => false,
        };
        // The new generation is above every generation the directory has seen, so no file the
        // current manifest references is ever overwritten.
        let mut last = if same_dir { self.generation } else { 0 };
        if let Ok(m) = read_manifest(dir) {
            last = last.max(m.generation);
        }
        for entry in std::fs::read_dir(&tiles_dir).map_err(|e| Error::io(&tiles_dir, e))? {
            let entry = entry.map_err(|e| Error::io(&tiles_dir, e))?;
            if let Some(g) = entry.file_name().to_str().and_then(generation_of) {
                last = last.max(g);
            }
        }
        let generation = last + 1;

        let mut report = SaveReport { generation, tiles_written: 0, tiles_kept: 0, bytes_written: 0 };
        let mut committed = Vec::with_capacity(self.tiles.entries.len());
        for key in self.tile_keys() {
            let Some(entry) = self.tiles.entries.get(&key) else { continue };
            if let (true, false, Some(c)) = (same_dir, entry.dirty, &entry.committed) {
                committed.push((key, c.clone()));
                report.tiles_kept += 1;
                continue;
            }
            let bytes = match &entry.place {
                Place::Resident(tile) => tile.encode(key, &self.tiles.shape),
                Place::Spilled(path) => read_tile_file(path, key, &self.tiles.shape)?.1,
                Place::Stored => {
                    let path = self
                        .tiles
                        .stored_path(entry)
                        .ok_or_else(|| Error::Internal(format!("{key} is stored but has no file")))?;
                    read_tile_file(&path, key, &self.tiles.shape)?.1
                }
            };
            let file = tile_file_name(key, generation);
            write_atomic(&tiles_dir.join(&file), &bytes)?;
            report.tiles_written += 1;
            report.bytes_written += bytes.len() as u64;
            committed.push((key, CommittedTile { file, bytes: bytes.len() as u64, crc32: crc32fast::hash(&bytes) }));
        }
        sync_dir(&tiles_dir)?;

        let manifest = Manifest {
            format: MAP_FORMAT.into(),
            version: MAP_FORMAT_VERSION,
            generation,
            config: self.config.clone(),
            trajectory: self
                .trajectory
                .iter()
                .map(|p| {
                    let (t, q) = p.to_translation_quaternion();
                    [t[0], t[1], t[2], q[0], q[1], q[2], q[3]]
                })
                .collect(),
            tiles: committed
                .iter()
                .map(|(k, c)| ManifestTile { tx: k.tx, ty: k.ty, file: c.file.clone(), bytes: c.bytes, crc32: c.crc32 })
                .collect(),
        };
        let text = serde_json::to_string(&manifest)
            .map_err(|e| Error::Internal(format!("manifest serialisation: {e}")))?;
        write_atomic(&dir.join(MANIFEST_FILE), text.as_bytes())?;
        sync_dir(dir)?;

        // Committed: the directory now holds every tile.
        self.generation = generation;
        self.tiles.store_dir = Some(dir.to_path_buf());
        let referenced: HashSet<String> = committed.iter().map(|(_, c)| c.file.clone()).collect();
        for (key, c) in committed {
            if let Some(entry) = self.tiles.entries.get_mut(&key) {
                entry.dirty = false;
                entry.committed = Some(c);
                if let Place::Spilled(path) = &entry.place {
                    let _ = std::fs::remove_file(path);
                    entry.place = Place::Stored;
                }
            }
        }
        // Files of earlier generations and of interrupted saves.
        if let Ok(listing) = std::fs::read_dir(&tiles_dir) {
            for entry in listing.flatten() {
                let name = entry.file_name();
                let Some(name) = name.to_str() else { continue };
                if name.starts_with("tile_") && !referenced.contains(name) {
                    let _ = std::fs::remove_file(entry.path());
                }
            }
        }
        Ok(report)
    }

    /// Loads a map directory. Each tile is checked (size, CRC-32 against the manifest and its
    /// own trailer, header fields); a bad tile is reported in [`LoadedMap::problems`] by file
    /// name and reads as unobserved, or, with `options.strict`, fails the load with
    /// [`Error::MapStore`] naming the file. A missing or unreadable manifest is always an error.
    pub fn load(dir: &Path, options: LoadOptions) -> Result<LoadedMap> {
        let manifest = read_manifest(dir)?;
        let manifest_path = dir.join(MANIFEST_FILE);
        manifest.config.validate().map_err(|e| store_err(&manifest_path, format!("config: {e}")))?;
        let mut map = GlobalMap::new(manifest.config)?;
        map.generation = manifest.generation;
        for (i, t) in manifest.trajectory.iter().enumerate() {
            let pose = Pose::from_translation_quaternion([t[0], t[1], t[2]], [t[3], t[4], t[5], t[6]])
                .map_err(|e| store_err(&manifest_path, format!("trajectory[{i}]: {e}")))?;
            map.trajectory.push(pose);
        }
        map.tiles.set_budget(options.budget)?;
        map.tiles.store_dir = Some(dir.to_path_buf());
        let tiles_dir = dir.join(TILES_DIR);
        let mut problems = Vec::new();
        let mut seen = HashSet::new();
        for t in &manifest.tiles {
            let key = TileKey { tx: t.tx, ty: t.ty };
            let path = tiles_dir.join(&t.file);
            let checked = (|| {
                if t.file.contains(['/', '\\']) || t.file.starts_with('.') {
                    return Err(tile_problem(&manifest_path, key, format!("file: not a plain file name: {:?}", t.file)));
                }
                if !seen.insert(key) {
                    return Err(tile_problem(&manifest_path, key, "listed twice in the manifest"));
                }
                let (tile, bytes) = read_tile_file(&path, key, &map.tiles.shape)?;
                let crc = crc32fast::hash(&bytes);
                if crc != t.crc32 || bytes.len() as u64 != t.bytes {
                    return Err(tile_problem(
                        &path,
                        key,
                        format!(
                            "checksum: expected crc32 {:08x}, {} bytes (manifest), found {crc:08x}, {} bytes",
                            t.crc32,
                            t.bytes,
                            bytes.len()
                        ),
                    ));
                }
                Ok(tile)
            })();
            match checked {
                Ok(tile) => map.tiles.insert_loaded(
                    key,
                    Some(tile),
                    CommittedTile { file: t.file.clone(), bytes: t.bytes, crc32: t.crc32 },
                ),
                Err(e) if options.strict => return Err(e),
                Err(e) => problems.push(TileProblem {
                    key,
                    file: path,
                    what: match e {
                        Error::MapStore { what, .. } => what,
                        other => other.to_string(),
                    },
                }),
            }
        }
        Ok(LoadedMap { map, problems })
    }
}

fn same_path(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}
