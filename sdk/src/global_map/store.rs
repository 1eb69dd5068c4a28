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
        return Err(store_err(
            &path,
            format!("format: expected {MAP_FORMAT:?}, found {:?}", manifest.format),
        ));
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
    /// Saves the map into `dir` (created if missing) as a new generation.
    ///
    /// Layout: `manifest.json` (format, version, generation, settings, trajectory, and per
    /// tile its file, size and CRC-32) and `tiles/tile_{tx}_{ty}_g{generation}.l2t`. The save
    /// is atomic: changed tiles go to new files of the new generation (temporary name, fsync,
    /// rename), then the manifest (the same way), then the directory is fsynced; only then are
    /// files no longer referenced removed. A process killed at any moment leaves a directory
    /// that loads to the last complete save. Tiles unchanged since the last save into the same
    /// directory keep their files.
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
            committed.push((
                key,
                CommittedTile { file, bytes: bytes.len() as u64, crc32: crc32fast::hash(&bytes) },
            ));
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
                .map(|(k, c)| ManifestTile {
                    tx: k.tx,
                    ty: k.ty,
                    file: c.file.clone(),
                    bytes: c.bytes,
                    crc32: c.crc32,
                })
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
                    return Err(tile_problem(
                        &manifest_path,
                        key,
                        format!("file: not a plain file name: {:?}", t.file),
                    ));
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

#[cfg(test)]
mod tests {
    use std::io::BufRead;
    use std::process::{Command, Stdio};
    use std::time::{Duration, Instant};

    use super::super::test_support::{assert_same_map, integrate_frames, Rng};
    use super::super::{GlobalMapConfig, Storage};
    use super::*;

    fn small_tiles(storage: Storage) -> GlobalMapConfig {
        GlobalMapConfig { storage, tile_cells: 64, ..GlobalMapConfig::map_setting() }
    }

    fn tile_files(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir.join(TILES_DIR))
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn save_and_load_round_trip_and_incremental_saves() {
        for storage in [Storage::F16, Storage::F32] {
            let tmp = tempfile::tempdir().unwrap();
            let dir = tmp.path().join("map");
            let mut map = GlobalMap::new(small_tiles(storage)).unwrap();
            integrate_frames(&mut map, 0..4);
            let first = map.save(&dir).unwrap();
            assert_eq!((first.generation, first.tiles_written, first.tiles_kept), (1, map.tile_count(), 0));
            let loaded = GlobalMap::load(&dir, LoadOptions::default()).unwrap();
            assert!(loaded.problems.is_empty(), "{:?}", loaded.problems);
            assert_same_map(&map, &loaded.map);
            assert_eq!(loaded.map.generation(), 1);

            // Only what changed is written again; superseded files are removed.
            integrate_frames(&mut map, 4..5);
            let second = map.save(&dir).unwrap();
            assert_eq!(second.generation, 2);
            assert!(second.tiles_kept > 0 && second.tiles_written > 0, "{second:?}");
            assert_eq!(second.tiles_kept + second.tiles_written, map.tile_count());
            assert_eq!(tile_files(&dir).len(), map.tile_count());
            let mut loaded = GlobalMap::load(&dir, LoadOptions::default()).unwrap().map;
            assert_same_map(&map, &loaded);
            // A loaded map continues where the saved one stopped.
            integrate_frames(&mut map, 5..6);
            integrate_frames(&mut loaded, 5..6);
            assert_same_map(&map, &loaded);
            assert_eq!(loaded.save(&dir).unwrap().generation, 3);
        }
    }

    #[test]
    fn a_corrupted_tile_is_reported_by_name_and_the_others_load() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("map");
        let mut map = GlobalMap::new(small_tiles(Storage::F16)).unwrap();
        integrate_frames(&mut map, 0..3);
        map.save(&dir).unwrap();
        let names = tile_files(&dir);
        assert!(names.len() > 5);
        let victim = dir.join(TILES_DIR).join(&names[3]);
        let mut bytes = std::fs::read(&victim).unwrap();
        for b in &mut bytes[1000..1008] {
            *b ^= 0xa5;
        }
        std::fs::write(&victim, &bytes).unwrap();

        let loaded = GlobalMap::load(&dir, LoadOptions::default()).unwrap();
        assert_eq!(loaded.problems.len(), 1, "{:?}", loaded.problems);
        let problem = &loaded.problems[0];
        assert_eq!(problem.file, victim);
        assert!(problem.what.contains("checksum"), "{problem}");
        assert!(problem.to_string().contains(&names[3]), "{problem}");
        assert_eq!(loaded.map.tile_count(), map.tile_count() - 1);
        for key in map.tile_keys() {
            if key != problem.key {
                assert!(loaded.map.tile_for_tests(key) == map.tile_for_tests(key), "{key}");
            }
        }
        // The bad tile reads as unobserved.
        let n = 64.0 * 0.15;
        let centre = ((problem.key.tx as f64 + 0.5) * n, (problem.key.ty as f64 + 0.5) * n);
        assert_eq!(loaded.map.cell_at(centre.0, centre.1).unwrap().observations, 0);

        let err = GlobalMap::load(&dir, LoadOptions { strict: true, ..Default::default() }).unwrap_err();
        assert_eq!(err.code(), crate::ErrorCode::MapStore);
        assert!(err.to_string().contains(&names[3]), "{err}");

        // A truncated tile and an unknown version.
        std::fs::write(&victim, &bytes[..bytes.len() / 2]).unwrap();
        let loaded = GlobalMap::load(&dir, LoadOptions::default()).unwrap();
        assert!(loaded.problems[0].what.contains("file size"), "{}", loaded.problems[0]);
        let manifest = std::fs::read_to_string(dir.join(MANIFEST_FILE)).unwrap();
        std::fs::write(dir.join(MANIFEST_FILE), manifest.replace("\"version\":1,", "\"version\":99,"))
            .unwrap();
        let err = GlobalMap::load(&dir, LoadOptions::default()).unwrap_err();
        assert!(err.to_string().contains("version: expected 1 (this SDK), found 99"), "{err}");
        std::fs::remove_file(dir.join(MANIFEST_FILE)).unwrap();
        assert!(GlobalMap::load(&dir, LoadOptions::default()).is_err());
    }

    const CHILD_DIR_ENV: &str = "LIDAR2MAP_CRASH_CHILD_DIR";
    const CHILD_PROGRESS_ENV: &str = "LIDAR2MAP_CRASH_CHILD_PROGRESS";
    const CHILD_TEST: &str = "global_map::store::tests::crash_child_saves_in_a_loop";

    fn crash_config() -> GlobalMapConfig {
        small_tiles(Storage::F32)
    }

    /// The child process of [`killed_mid_save_loads_to_the_last_complete_state`]: continues
    /// the map in `$LIDAR2MAP_CRASH_CHILD_DIR` (strictly loaded) one frame at a time, saving
    /// after each and appending the saved generation to `$LIDAR2MAP_CRASH_CHILD_PROGRESS`,
    /// until killed.
    #[test]
    #[ignore = "run only as the child process of killed_mid_save_loads_to_the_last_complete_state"]
    fn crash_child_saves_in_a_loop() {
        let (Some(dir), Some(progress)) =
            (std::env::var_os(CHILD_DIR_ENV), std::env::var_os(CHILD_PROGRESS_ENV))
        else {
            panic!("{CHILD_TEST} runs only as a child process, with {CHILD_DIR_ENV} and {CHILD_PROGRESS_ENV} set");
        };
        let dir = PathBuf::from(dir);
        let mut map = if dir.join(MANIFEST_FILE).exists() {
            GlobalMap::load(&dir, LoadOptions { strict: true, ..Default::default() }).unwrap().map
        } else {
            GlobalMap::new(crash_config()).unwrap()
        };
        loop {
            let k = map.trajectory().len();
            integrate_frames(&mut map, k..k + 1);
            let report = map.save(&dir).unwrap();
            let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&progress).unwrap();
            writeln!(f, "{}", report.generation).unwrap();
        }
    }

    fn last_reported(progress: &Path) -> Option<u64> {
        let f = File::open(progress).ok()?;
        std::io::BufReader::new(f).lines().map_while(|l| l.ok()).filter_map(|l| l.parse().ok()).last()
    }

    #[test]
    fn killed_mid_save_loads_to_the_last_complete_state() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("map");
        let progress = tmp.path().join("progress.txt");
        let exe = std::env::current_exe().unwrap();
        let seed =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64;
        let mut rng = Rng(seed);
        let (mut kills_mid_save, mut reference) = (0, GlobalMap::new(crash_config()).unwrap());
        for round in 0..8 {
            let before = last_reported(&progress).unwrap_or(0);
            let mut child = Command::new(&exe)
                .args([CHILD_TEST, "--exact", "--ignored", "--nocapture", "--test-threads=1"])
                .env(CHILD_DIR_ENV, &dir)
                .env(CHILD_PROGRESS_ENV, &progress)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap();
            // Let it complete one more save, then kill it (SIGKILL) at a random moment.
            let t = Instant::now();
            while last_reported(&progress).unwrap_or(0) <= before {
                assert!(t.elapsed() < Duration::from_secs(120), "round {round}: the child saved nothing");
                assert!(child.try_wait().unwrap().is_none(), "round {round}: the child exited");
                std::thread::sleep(Duration::from_millis(2));
            }
            std::thread::sleep(Duration::from_micros(rng.next_u64() % 150_000));
            child.kill().unwrap();
            child.wait().unwrap();
            let reported = last_reported(&progress).unwrap();

            // Debris of an interrupted save: temporary files or tiles the manifest does not list.
            let manifest = read_manifest(&dir).unwrap();
            let listed: HashSet<String> = manifest.tiles.iter().map(|t| t.file.clone()).collect();
            let debris =
                tile_files(&dir).iter().any(|f| !listed.contains(f)) || dir.join("manifest.tmp").exists();
            kills_mid_save += debris as usize;

            // The directory loads, strictly, to a complete state: at least the last reported
            // save, with exactly the content of the frames it lists.
            let loaded =
                GlobalMap::load(&dir, LoadOptions { strict: true, ..Default::default() }).unwrap().map;
            assert!(
                loaded.generation() >= reported,
                "round {round}: generation {} < {reported}",
                loaded.generation()
            );
            let frames = loaded.trajectory().len();
            let done = reference.trajectory().len();
            integrate_frames(&mut reference, done..frames);
            assert_same_map(&reference, &loaded);
        }
        println!("{kills_mid_save} of 8 kills interrupted a save");
        assert!(kills_mid_save >= 1, "no kill landed inside a save");
    }
}
