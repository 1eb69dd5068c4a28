//! Global maps: create, integrate local maps with ego poses, query, save / load, PNG.
//!
//! Ownership: a map comes from [`l2m_global_map_create`] or [`l2m_global_map_load`] and is
//! released by [`l2m_global_map_free`]; it keeps no pointer to the local maps it integrated.
//! Threads: one thread at a time (it may move between threads, `GlobalMap` is `Send`).

use std::ffi::{c_char, CString};

use lidar2map::global_map::{
    GlobalMap, GlobalMapConfig, LoadOptions, LocalMapView, Storage, UNOBSERVED_LABEL,
};

use crate::args;
use crate::error::{l2m_status_t, FfiError};
use crate::local_map::l2m_local_map_t;
use crate::panic::{guard, guard_free};
use crate::pose::l2m_pose_t;

/// The label a global map reports for a cell no local map has covered.
pub const L2M_UNOBSERVED_LABEL: u8 = 255;

/// Most classes a global map holds (labels are bytes, 255 is `L2M_UNOBSERVED_LABEL`).
const MAX_CLASSES: usize = 254;

/// Options of [`l2m_global_map_create`]; start from [`l2m_global_map_options_default`].
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct l2m_global_map_options_t {
    /// World cell edge, metres (default 0.15).
    pub resolution_m: f64,
    /// Tile edge, cells (default 256).
    pub tile_cells: u32,
    /// Lower clamp of the per-class log-odds (default -2, OctoMap's).
    pub log_odds_min: f32,
    /// Upper clamp of the per-class log-odds (default +3.5, OctoMap's).
    pub log_odds_max: f32,
    /// Non-zero: store log-odds as 32-bit floats; zero (default): 16-bit.
    pub storage_f32: u32,
    /// Prior probability of each class (`class_count` floats, read during the call), or NULL
    /// for a uniform prior `1 / class_count`.
    pub prior_probabilities: *const f32,
    /// Sensor range, metres: cells farther than this from the ego origin are left unobserved
    /// by each local map (the student's far cells are its least reliable). 0 (default): the
    /// whole local map.
    pub max_range_m: f64,
}

/// The defaults: 0.15 m cells, 256-cell tiles, log-odds clamped to [-2, +3.5], 16-bit storage,
/// uniform prior, no range limit.
#[no_mangle]
pub extern "C" fn l2m_global_map_options_default() -> l2m_global_map_options_t {
    let d = GlobalMapConfig::new(Vec::new(), 0.15);
    l2m_global_map_options_t {
        resolution_m: d.resolution_m,
        tile_cells: d.tile_cells as u32,
        log_odds_min: d.log_odds_min,
        log_odds_max: d.log_odds_max,
        storage_f32: u32::from(d.storage == Storage::F32),
        prior_probabilities: std::ptr::null(),
        max_range_m: d.max_range_m.unwrap_or(0.0),
    }
}

/// What a global map holds (see [`l2m_global_map_info`]).
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct l2m_global_map_info_t {
    /// Number of classes.
    pub classes: usize,
    /// World cell edge, metres.
    pub resolution_m: f64,
    /// Tile edge, cells.
    pub tile_cells: usize,
    /// Number of tiles.
    pub tiles: usize,
    /// Number of local maps integrated (the length of the trajectory).
    pub integrated: usize,
    /// Non-zero when the map has tiles; then the bounds below are set.
    pub has_bounds: u32,
    /// World rectangle covered by the tiles, metres (min inclusive, max exclusive).
    pub x_min_m: f64,
    /// See `x_min_m`.
    pub y_min_m: f64,
    /// See `x_min_m`.
    pub x_max_m: f64,
    /// See `x_min_m`.
    pub y_max_m: f64,
}

/// A tiled world-frame semantic map fused from local maps (per-cell, per-class log-odds in
/// square tiles), created by [`l2m_global_map_create`] or [`l2m_global_map_load`] and freed by
/// [`l2m_global_map_free`].
///
/// Ownership: the map owns its tiles and class names (the strings from
/// [`l2m_global_map_class_name`] stay valid until it is freed); it keeps no pointer to the local
/// maps it integrated, which may be freed right after [`l2m_global_map_integrate`] returns.
///
/// Thread safety: not thread-safe. One thread at a time may call `l2m_global_map_*` functions
/// on one map (queries included); the map may move between threads. Serialize access yourself.
/// Different maps may be used by different threads at once.
#[allow(non_camel_case_types)]
#[derive(Debug)]
pub struct l2m_global_map_t {
    map: GlobalMap,
    class_names: Vec<CString>,
}

impl l2m_global_map_t {
    fn new(map: GlobalMap) -> Self {
        let class_names = args::c_strings(&map.config().class_names);
        l2m_global_map_t { map, class_names }
    }
}

/// Creates an empty global map for `class_count` classes named by `class_names` (the local maps'
/// class order, background first; e.g. from `l2m_engine_class_name`) with `options` (NULL for the
/// defaults). Free it with [`l2m_global_map_free`].
///
/// Errors: `L2M_ERR_NULL_POINTER` (`class_names`, one of its entries, `out_map`),
/// `L2M_ERR_INVALID_ARGUMENT` (`class_count` not in 1 to 254, a bad resolution, tile size,
/// clamp or prior, naming the field). `*out_map` is written on success only.
///
/// # Safety
/// `class_names` must point to `class_count` NUL-terminated strings; a non-NULL
/// `options->prior_probabilities` to `class_count` floats; `out_map` to writable storage.
#[no_mangle]
pub unsafe extern "C" fn l2m_global_map_create(
    class_names: *const *const c_char,
    class_count: usize,
    options: *const l2m_global_map_options_t,
    out_map: *mut *mut l2m_global_map_t,
) -> l2m_status_t {
    const F: &str = "l2m_global_map_create";
    guard(F, || {
        if class_names.is_null() {
            return Err(FfiError::null(F, "class_names"));
        }
        let out = args::out(out_map, F, "out_map")?;
        if !(1..=MAX_CLASSES).contains(&class_count) {
            return Err(FfiError::invalid(
                F,
                format!("class_count: expected 1 to {MAX_CLASSES} classes, found {class_count}"),
            ));
        }
        // SAFETY: NULL or a valid options struct per the contract.
        let o = match unsafe { options.as_ref() } {
            Some(o) => *o,
            None => l2m_global_map_options_default(),
        };
        // SAFETY: `class_count` string pointers per the contract.
        let pointers = unsafe { std::slice::from_raw_parts(class_names, class_count) };
        let mut names = Vec::with_capacity(class_count);
        for (i, p) in pointers.iter().enumerate() {
            if p.is_null() {
                return Err(FfiError::null(F, &format!("class_names[{i}]")));
            }
            // SAFETY: non-NULL and NUL-terminated per the contract.
            names.push(unsafe { std::ffi::CStr::from_ptr(*p) }.to_string_lossy().into_owned());
        }
        let mut config = GlobalMapConfig::new(names, o.resolution_m);
        config.tile_cells = o.tile_cells as usize;
        config.log_odds_min = o.log_odds_min;
        config.log_odds_max = o.log_odds_max;
        config.storage = if o.storage_f32 != 0 { Storage::F32 } else { Storage::F16 };
        // 0 is "no limit"; anything else (negative, NaN) is checked by the config.
        config.max_range_m = (o.max_range_m != 0.0).then_some(o.max_range_m);
        if !o.prior_probabilities.is_null() {
            // SAFETY: `class_count` floats per the contract.
            config.prior_probabilities =
                unsafe { std::slice::from_raw_parts(o.prior_probabilities, class_count) }.to_vec();
        }
        let map = GlobalMap::new(config)?;
        // SAFETY: non-NULL, writable per the contract.
        unsafe { out.write(Box::into_raw(Box::new(l2m_global_map_t::new(map)))) };
        Ok(())
    })
}

/// Frees a global map (unsaved changes are lost). NULL is a no-op.
///
/// # Safety
/// `map` must be NULL or a global map not yet freed, not in use by another thread.
#[no_mangle]
pub unsafe extern "C" fn l2m_global_map_free(map: *mut l2m_global_map_t) {
    if map.is_null() {
        return;
    }
    guard_free("l2m_global_map_free", || {
        // SAFETY: a live pointer from Box::into_raw per the contract.
        drop(unsafe { Box::from_raw(map) })
    });
}

/// Warps `local` (ego frame) into the world with `world_from_ego` (x, y and yaw are used) and
/// fuses its probabilities into the map (per-cell, per-class log-odds), recording the pose.
///
/// `local` is only read during the call: it may be freed afterwards. On failure the map is
/// unchanged.
///
/// Errors: `L2M_ERR_NULL_POINTER`, `L2M_ERR_INVALID_ARGUMENT` (a class count that differs
/// from the map's, a non-finite translation, a zero or non-finite quaternion, a pose too far
/// from the origin).
///
/// # Safety
/// `map` must be a live global map used by no other thread; `local` a live local map;
/// `world_from_ego` must point to an `l2m_pose_t`.
#[no_mangle]
pub unsafe extern "C" fn l2m_global_map_integrate(
    map: *mut l2m_global_map_t,
    local: *const l2m_local_map_t,
    world_from_ego: *const l2m_pose_t,
) -> l2m_status_t {
    const F: &str = "l2m_global_map_integrate";
    guard(F, || {
        // SAFETY: per the contract.
        let g = unsafe { args::borrow_mut(map, F, "map") }?;
        // SAFETY: per the contract.
        let l = unsafe { args::borrow(local, F, "local") }?;
        // SAFETY: per the contract.
        let pose = unsafe { args::borrow(world_from_ego, F, "world_from_ego") }?;
        let pose = pose.to_pose().map_err(|e| FfiError::invalid(F, format!("world_from_ego: {e}")))?;
        g.map.integrate(LocalMapView::from(&l.map), &pose)?;
        Ok(())
    })
}

/// Writes the map's description (classes, resolution, tiles, number of local maps integrated,
/// bounds) to `*out_info`.
///
/// Errors: `L2M_ERR_NULL_POINTER`.
///
/// # Safety
/// `map` must be a live global map; `out_info` must point to writable storage.
#[no_mangle]
pub unsafe extern "C" fn l2m_global_map_info(
    map: *const l2m_global_map_t,
    out_info: *mut l2m_global_map_info_t,
) -> l2m_status_t {
    const F: &str = "l2m_global_map_info";
    guard(F, || {
        // SAFETY: per the contract.
        let g = unsafe { args::borrow(map, F, "map") }?;
        let out = args::out(out_info, F, "out_info")?;
        let c = g.map.config();
        let mut info = l2m_global_map_info_t {
            classes: c.classes(),
            resolution_m: c.resolution_m,
            tile_cells: c.tile_cells,
            tiles: g.map.tile_count(),
            integrated: g.map.trajectory().len(),
            ..Default::default()
        };
        if let Some(b) = g.map.bounds() {
            info.has_bounds = 1;
            (info.x_min_m, info.y_min_m, info.x_max_m, info.y_max_m) =
                (b.x_min_m, b.y_min_m, b.x_max_m, b.y_max_m);
        }
        // SAFETY: non-NULL, writable per the contract.
        unsafe { out.write(info) };
        Ok(())
    })
}

/// Stores in `*out_name` the name of class `class_index`, a NUL-terminated string owned by the
/// map and valid until [`l2m_global_map_free`].
///
/// Errors: `L2M_ERR_NULL_POINTER`, `L2M_ERR_INVALID_ARGUMENT` (`class_index` out of range).
///
/// # Safety
/// `map` must be a live global map; `out_name` must point to writable storage for a pointer.
#[no_mangle]
pub unsafe extern "C" fn l2m_global_map_class_name(
    map: *const l2m_global_map_t,
    class_index: usize,
    out_name: *mut *const c_char,
) -> l2m_status_t {
    const F: &str = "l2m_global_map_class_name";
    guard(F, || {
        // SAFETY: per the contract.
        let g = unsafe { args::borrow(map, F, "map") }?;
        let out = args::out(out_name, F, "out_name")?;
        let name = g.class_names.get(class_index).ok_or_else(|| {
            FfiError::invalid(
                F,
                format!("class_index {class_index}: the map has {} classes", g.class_names.len()),
            )
        })?;
        // SAFETY: non-NULL, writable per the contract.
        unsafe { out.write(name.as_ptr()) };
        Ok(())
    })
}

/// Queries the world cell holding (`x_in_world_m`, `y_in_world_m`): copies the posterior
/// probability of each class into `probabilities` (`capacity` floats, at least the class count;
/// they need not sum to 1), and stores the label (class of largest log-odds, or
/// `L2M_UNOBSERVED_LABEL`) and the number of local maps that covered the cell (saturating at
/// 65535). An unobserved cell reports exactly the prior probabilities.
///
/// Errors: `L2M_ERR_NULL_POINTER`, `L2M_ERR_BUFFER_TOO_SMALL` (writing nothing),
/// `L2M_ERR_INVALID_ARGUMENT` (a non-finite or far point). Outputs are written on success only.
///
/// # Safety
/// `map` must be a live global map used by no other thread; `probabilities` must point to
/// `capacity` writable floats; the other out-pointers to writable storage.
#[no_mangle]
pub unsafe extern "C" fn l2m_global_map_cell_at(
    map: *const l2m_global_map_t,
    x_in_world_m: f64,
    y_in_world_m: f64,
    probabilities: *mut f32,
    capacity: usize,
    out_label: *mut u8,
    out_observations: *mut u32,
) -> l2m_status_t {
    const F: &str = "l2m_global_map_cell_at";
    guard(F, || {
        // SAFETY: per the contract.
        let g = unsafe { args::borrow(map, F, "map") }?;
        let probs_out = args::out(probabilities, F, "probabilities")?;
        let label_out = args::out(out_label, F, "out_label")?;
        let obs_out = args::out(out_observations, F, "out_observations")?;
        let classes = g.map.classes();
        if capacity < classes {
            return Err(FfiError::new(
                l2m_status_t::L2M_ERR_BUFFER_TOO_SMALL,
                format!("{F}: capacity {capacity} is too small: {classes} probabilities needed"),
            ));
        }
        let cell = g.map.cell_at(x_in_world_m, y_in_world_m)?;
        let label = cell.label().unwrap_or(UNOBSERVED_LABEL);
        // SAFETY: `capacity >= classes` writable floats and writable outs per the contract.
        unsafe {
            std::ptr::copy_nonoverlapping(
                cell.probabilities.as_ptr(),
                probs_out,
                cell.probabilities.len().min(classes),
            );
            label_out.write(label);
            obs_out.write(u32::from(cell.observations));
        }
        Ok(())
    })
}

/// Stores the label at a world point in `*out_label`: the class of largest log-odds, or
/// `L2M_UNOBSERVED_LABEL` where no local map has covered the cell.
///
/// Errors: `L2M_ERR_NULL_POINTER`, `L2M_ERR_INVALID_ARGUMENT` (a non-finite or far point).
///
/// # Safety
/// `map` must be a live global map used by no other thread; `out_label` must be writable.
#[no_mangle]
pub unsafe extern "C" fn l2m_global_map_label_at(
    map: *const l2m_global_map_t,
    x_in_world_m: f64,
    y_in_world_m: f64,
    out_label: *mut u8,
) -> l2m_status_t {
    const F: &str = "l2m_global_map_label_at";
    guard(F, || {
        // SAFETY: per the contract.
        let g = unsafe { args::borrow(map, F, "map") }?;
        let out = args::out(out_label, F, "out_label")?;
        let label = g.map.label_at(x_in_world_m, y_in_world_m)?.unwrap_or(UNOBSERVED_LABEL);
        // SAFETY: non-NULL, writable per the contract.
        unsafe { out.write(label) };
        Ok(())
    })
}

/// Saves the map into the directory `dir` (created if missing) as a new generation, atomically
/// (a crash leaves the previous generation readable).
///
/// Errors: `L2M_ERR_NULL_POINTER`, `L2M_ERR_INVALID_ARGUMENT` (an empty path), `L2M_ERR_IO`
/// (naming the file), `L2M_ERR_MAP_STORE` (a tile file the map was loaded from is no longer
/// sound).
///
/// # Safety
/// `map` must be a live global map used by no other thread; `dir` a NUL-terminated path.
#[no_mangle]
pub unsafe extern "C" fn l2m_global_map_save(map: *mut l2m_global_map_t, dir: *const c_char) -> l2m_status_t {
    const F: &str = "l2m_global_map_save";
    guard(F, || {
        // SAFETY: per the contract.
        let g = unsafe { args::borrow_mut(map, F, "map") }?;
        // SAFETY: per the contract.
        let dir = unsafe { args::path(dir, F, "dir") }?;
        g.map.save(&dir)?;
        Ok(())
    })
}

/// Loads a map saved by [`l2m_global_map_save`] from `dir` and stores it in `*out_map`, which
/// the caller frees with [`l2m_global_map_free`]. Every tile is checked (size, CRC-32, header).
/// With `strict` non-zero, any bad tile fails the load (`L2M_ERR_MAP_STORE`, or `L2M_ERR_IO` for
/// a missing tile file, naming the file);
/// otherwise bad tiles are left out (they read as unobserved) and their number is stored in
/// `*out_bad_tiles` (0 for a sound directory, always 0 with `strict`).
///
/// Errors: `L2M_ERR_NULL_POINTER`, `L2M_ERR_INVALID_ARGUMENT` (an empty path), `L2M_ERR_IO` (no
/// readable manifest, naming it; with `strict`, a missing tile file), `L2M_ERR_MAP_STORE` (a bad
/// manifest or, with `strict`, a bad tile, naming the file). Outputs are written on success only.
///
/// # Safety
/// `dir` must be a NUL-terminated path; the out-pointers must point to writable storage.
#[no_mangle]
pub unsafe extern "C" fn l2m_global_map_load(
    dir: *const c_char,
    strict: u32,
    out_map: *mut *mut l2m_global_map_t,
    out_bad_tiles: *mut usize,
) -> l2m_status_t {
    const F: &str = "l2m_global_map_load";
    guard(F, || {
        // SAFETY: per the contract.
        let dir = unsafe { args::path(dir, F, "dir") }?;
        let out = args::out(out_map, F, "out_map")?;
        let bad = args::out(out_bad_tiles, F, "out_bad_tiles")?;
        let loaded = GlobalMap::load(&dir, LoadOptions { strict: strict != 0, ..Default::default() })?;
        let problems = loaded.problems.len();
        // SAFETY: non-NULL, writable per the contract.
        unsafe {
            out.write(Box::into_raw(Box::new(l2m_global_map_t::new(loaded.map))));
            bad.write(problems);
        }
        Ok(())
    })
}

/// Writes the whole map as a PNG picture to `path`: labels coloured per class (black where
/// unobserved), north up, the trajectory in white, a legend strip.
///
/// Errors: `L2M_ERR_NULL_POINTER`, `L2M_ERR_INVALID_ARGUMENT` (an empty map, an empty path),
/// `L2M_ERR_IO` (naming the file).
///
/// # Safety
/// `map` must be a live global map used by no other thread; `path` a NUL-terminated path.
#[no_mangle]
pub unsafe extern "C" fn l2m_global_map_write_png(
    map: *const l2m_global_map_t,
    path: *const c_char,
) -> l2m_status_t {
    const F: &str = "l2m_global_map_write_png";
    guard(F, || {
        // SAFETY: per the contract.
        let g = unsafe { args::borrow(map, F, "map") }?;
        // SAFETY: per the contract.
        let path = unsafe { args::path(path, F, "path") }?;
        g.map.render_png(&path)?;
        Ok(())
    })
}

/// Keeps the C constant in step with the SDK's.
const _: () = assert!(L2M_UNOBSERVED_LABEL == UNOBSERVED_LABEL);

/// "May move between threads" (the header's promise) needs `Send`.
const _: fn() = || {
    fn send<T: Send>() {}
    send::<l2m_global_map_t>();
};

#[cfg(test)]
mod tests {
    use std::ffi::CStr;
    use std::ptr::{null, null_mut};

    use lidar2map::local_map::LocalMap;
    use lidar2map::GridSpec;

    use super::*;
    use crate::error::l2m_last_error_message;

    fn last() -> String {
        unsafe { CStr::from_ptr(l2m_last_error_message()) }.to_string_lossy().into_owned()
    }

    /// A 4-class local map on a 1 m grid where the class is the column's quarter of the grid.
    fn local_map() -> l2m_local_map_t {
        let grid = GridSpec { resolution_m: 1.0, ..GridSpec::MAP_SETTING };
        let (rows, cols) = (grid.rows(), grid.cols());
        let mut logits = vec![0f32; 4 * rows * cols];
        for r in 0..rows {
            for c in 0..cols {
                logits[(c * 4 / cols * rows + r) * cols + c] = 5.0;
            }
        }
        let names = ["background", "divider", "ped_crossing", "boundary"].map(String::from).to_vec();
        l2m_local_map_t::new(LocalMap::from_logits(grid, names, &logits).unwrap())
    }

    #[test]
    fn create_integrate_query_and_misuse() {
        let names = [c"background", c"divider", c"ped_crossing", c"boundary"].map(|s| s.as_ptr());
        let sentinel = std::ptr::dangling_mut::<l2m_global_map_t>();
        let mut map = sentinel;
        unsafe {
            let s = l2m_global_map_create(names.as_ptr(), 0, null(), &mut map);
            assert_eq!(s, l2m_status_t::L2M_ERR_INVALID_ARGUMENT);
            assert!(last().contains("class_count"), "{}", last());
            let mut o = l2m_global_map_options_default();
            o.resolution_m = 0.0;
            let s = l2m_global_map_create(names.as_ptr(), 4, &o, &mut map);
            assert_eq!(s, l2m_status_t::L2M_ERR_INVALID_ARGUMENT);
            assert!(last().contains("resolution_m"), "{}", last());
            let s = l2m_global_map_create(null(), 4, null(), &mut map);
            assert_eq!(s, l2m_status_t::L2M_ERR_NULL_POINTER);
            assert_eq!(map, sentinel);

            assert_eq!(l2m_global_map_create(names.as_ptr(), 4, null(), &mut map), l2m_status_t::L2M_OK);
            let local = local_map();
            let mut pose =
                l2m_pose_t { translation_m: [100.0, -20.0, 3.0], rotation_wxyz: [1.0, 0.0, 0.0, 0.0] };
            assert_eq!(l2m_global_map_integrate(map, &local, &pose), l2m_status_t::L2M_OK);
            pose.translation_m[0] = f64::NAN;
            assert_eq!(l2m_global_map_integrate(map, &local, &pose), l2m_status_t::L2M_ERR_INVALID_ARGUMENT);
            assert!(last().contains("world_from_ego"), "{}", last());
            let mut info = l2m_global_map_info_t::default();
            assert_eq!(l2m_global_map_info(map, &mut info), l2m_status_t::L2M_OK);
            assert_eq!((info.classes, info.integrated, info.has_bounds), (4, 1, 1));
            assert!(info.tiles > 0 && info.x_min_m <= 70.0 && info.x_max_m >= 130.0, "{info:?}");

            // Ego x = -29.5 (first quarter of the columns) and +29.5 (last): classes 0 and 3.
            let (mut label, mut obs, mut p) = (7u8, 7u32, [0f32; 4]);
            assert_eq!(l2m_global_map_label_at(map, 70.5, -20.0, &mut label), l2m_status_t::L2M_OK);
            assert_eq!(label, 0);
            let s = l2m_global_map_cell_at(map, 129.5, -20.0, p.as_mut_ptr(), 4, &mut label, &mut obs);
            assert_eq!(s, l2m_status_t::L2M_OK);
            assert_eq!((label, obs), (3, 1));
            assert!(p[3] > 0.9 && p[0] < 0.15, "{p:?}"); // clamped to sigmoid(3.5), sigmoid(-2)
            let s = l2m_global_map_cell_at(map, 5000.0, 0.0, p.as_mut_ptr(), 4, &mut label, &mut obs);
            assert_eq!(s, l2m_status_t::L2M_OK);
            assert_eq!((label, obs, p), (L2M_UNOBSERVED_LABEL, 0, [0.25; 4]));
            let s = l2m_global_map_cell_at(map, 0.0, 0.0, p.as_mut_ptr(), 3, &mut label, &mut obs);
            assert_eq!(s, l2m_status_t::L2M_ERR_BUFFER_TOO_SMALL);
            assert_eq!(
                l2m_global_map_label_at(map, f64::NAN, 0.0, &mut label),
                l2m_status_t::L2M_ERR_INVALID_ARGUMENT
            );
            assert_eq!(label, L2M_UNOBSERVED_LABEL);
            let mut name = null();
            assert_eq!(l2m_global_map_class_name(map, 2, &mut name), l2m_status_t::L2M_OK);
            assert_eq!(CStr::from_ptr(name).to_str().unwrap(), "ped_crossing");
            assert_eq!(l2m_global_map_class_name(map, 4, &mut name), l2m_status_t::L2M_ERR_INVALID_ARGUMENT);

            // Save, load, equal.
            let tmp = tempfile::tempdir().unwrap();
            let dir = std::ffi::CString::new(tmp.path().join("map").to_str().unwrap()).unwrap();
            assert_eq!(l2m_global_map_save(map, dir.as_ptr()), l2m_status_t::L2M_OK);
            let (mut loaded, mut bad) = (null_mut(), 9usize);
            assert_eq!(l2m_global_map_load(dir.as_ptr(), 1, &mut loaded, &mut bad), l2m_status_t::L2M_OK);
            let mut info2 = l2m_global_map_info_t::default();
            assert_eq!(l2m_global_map_info(loaded, &mut info2), l2m_status_t::L2M_OK);
            assert_eq!((info2, bad), (info, 0));
            let (mut q, mut label2, mut obs2) = ([0f32; 4], 0u8, 0u32);
            let s = l2m_global_map_cell_at(map, 129.5, -20.0, p.as_mut_ptr(), 4, &mut label, &mut obs);
            assert_eq!(s, l2m_status_t::L2M_OK);
            let s = l2m_global_map_cell_at(loaded, 129.5, -20.0, q.as_mut_ptr(), 4, &mut label2, &mut obs2);
            assert_eq!(s, l2m_status_t::L2M_OK);
            assert_eq!((p, label, obs), (q, label2, obs2));
            let png = std::ffi::CString::new(tmp.path().join("map.png").to_str().unwrap()).unwrap();
            assert_eq!(l2m_global_map_write_png(loaded, png.as_ptr()), l2m_status_t::L2M_OK);
            assert!(std::fs::read(tmp.path().join("map.png")).unwrap().starts_with(b"\x89PNG\r\n\x1a\n"));
            l2m_global_map_free(loaded);
            l2m_global_map_free(map);
            l2m_global_map_free(null_mut());
        }
    }
}
