//! Local maps: the result of one frame, read by size, grid, class names, probabilities, labels.

use std::ffi::{c_char, CString};

use lidar2map::local_map::LocalMap;

use crate::args;
use crate::engine::l2m_grid_t;
use crate::error::{l2m_status_t, FfiError};
use crate::panic::{guard, guard_free};

/// Class probabilities and labels of one frame in the ego frame, produced by
/// `l2m_engine_infer` and freed by [`l2m_local_map_free`]. Immutable: any number of threads may
/// read one local map at once.
#[allow(non_camel_case_types)]
#[derive(Debug)]
pub struct l2m_local_map_t {
    pub(crate) map: LocalMap,
    class_names: Vec<CString>,
}

impl l2m_local_map_t {
    /// Wraps a map for C.
    pub(crate) fn new(map: LocalMap) -> Self {
        let class_names = args::c_strings(map.class_names());
        l2m_local_map_t { map, class_names }
    }
}

/// Size and placement of a local map (see [`l2m_local_map_info`]).
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct l2m_local_map_info_t {
    /// The grid: rows, cols, resolution, and the origin (x_min_m, y_min_m): the ego-frame
    /// corner of cell (row 0, col 0).
    pub grid: l2m_grid_t,
    /// Number of classes.
    pub classes: usize,
}

/// Writes the map's grid and class count to `*out_info`.
///
/// # Safety
/// `map` must be a live local map; `out_info` must point to writable storage.
#[no_mangle]
pub unsafe extern "C" fn l2m_local_map_info(
    map: *const l2m_local_map_t,
    out_info: *mut l2m_local_map_info_t,
) -> l2m_status_t {
    const F: &str = "l2m_local_map_info";
    guard(F, || {
        // SAFETY: per the contract.
        let m = unsafe { args::borrow(map, F, "map") }?;
        let out = args::out(out_info, F, "out_info")?;
        let info = l2m_local_map_info_t { grid: m.map.grid().into(), classes: m.map.classes() };
        // SAFETY: non-NULL, writable per the contract.
        unsafe { out.write(info) };
        Ok(())
    })
}

/// Stores in `*out_name` the name of class `class_index`, a NUL-terminated string owned by the
/// map and valid until [`l2m_local_map_free`].
///
/// # Safety
/// `map` must be a live local map; `out_name` must point to writable storage for a pointer.
#[no_mangle]
pub unsafe extern "C" fn l2m_local_map_class_name(
    map: *const l2m_local_map_t,
    class_index: usize,
    out_name: *mut *const c_char,
) -> l2m_status_t {
    const F: &str = "l2m_local_map_class_name";
    guard(F, || {
        // SAFETY: per the contract.
        let m = unsafe { args::borrow(map, F, "map") }?;
        let out = args::out(out_name, F, "out_name")?;
        let name = m.class_names.get(class_index).ok_or_else(|| {
            FfiError::invalid(
                F,
                format!("class_index {class_index}: the map has {} classes", m.class_names.len()),
            )
        })?;
        // SAFETY: non-NULL, writable per the contract.
        unsafe { out.write(name.as_ptr()) };
        Ok(())
    })
}

/// Borrows the labels (argmax class per cell), `rows * cols` bytes in row-major order (index
/// `row * cols + col`): `*out_labels` points into the map and stays valid, unchanged, until
/// [`l2m_local_map_free`]; `*out_count` is the number of labels.
///
/// # Safety
/// `map` must be a live local map; the out-pointers must point to writable storage.
#[no_mangle]
pub unsafe extern "C" fn l2m_local_map_labels(
    map: *const l2m_local_map_t,
    out_labels: *mut *const u8,
    out_count: *mut usize,
) -> l2m_status_t {
    const F: &str = "l2m_local_map_labels";
    guard(F, || {
        // SAFETY: per the contract.
        let m = unsafe { args::borrow(map, F, "map") }?;
        let out = args::out(out_labels, F, "out_labels")?;
        let count = args::out(out_count, F, "out_count")?;
        let labels = m.map.labels();
        // SAFETY: non-NULL, writable per the contract.
        unsafe {
            out.write(labels.as_ptr());
            count.write(labels.len());
        }
        Ok(())
    })
}

/// Borrows the probabilities, `classes * rows * cols` floats, class-major (index
/// `(class * rows + row) * cols + col`); valid, unchanged, until [`l2m_local_map_free`].
///
/// # Safety
/// `map` must be a live local map; the out-pointers must point to writable storage.
#[no_mangle]
pub unsafe extern "C" fn l2m_local_map_probabilities(
    map: *const l2m_local_map_t,
    out_probabilities: *mut *const f32,
    out_count: *mut usize,
) -> l2m_status_t {
    const F: &str = "l2m_local_map_probabilities";
    guard(F, || {
        // SAFETY: per the contract.
        let m = unsafe { args::borrow(map, F, "map") }?;
        let out = args::out(out_probabilities, F, "out_probabilities")?;
        let count = args::out(out_count, F, "out_count")?;
        let p = m.map.probabilities();
        // SAFETY: non-NULL, writable per the contract.
        unsafe {
            out.write(p.as_ptr());
            count.write(p.len());
        }
        Ok(())
    })
}

/// Copies `src` into the caller's `buffer` of `capacity` elements, or fails with
/// `L2M_ERR_BUFFER_TOO_SMALL` naming the size needed.
///
/// # Safety
/// `buffer` must be NULL or point to `capacity` writable elements.
unsafe fn copy_out<T: Copy>(
    src: &[T],
    buffer: *mut T,
    capacity: usize,
    out_written: *mut usize,
    f: &str,
) -> crate::error::FfiResult {
    let buffer = args::out(buffer, f, "buffer")?;
    let written = args::out(out_written, f, "out_written")?;
    if capacity < src.len() {
        return Err(FfiError::new(
            l2m_status_t::L2M_ERR_BUFFER_TOO_SMALL,
            format!("{f}: capacity {capacity} is too small: {} elements needed", src.len()),
        ));
    }
    // SAFETY: `buffer` holds at least `capacity >= src.len()` writable elements; it cannot
    // overlap the map's own storage, which the caller never receives as writable.
    unsafe {
        std::ptr::copy_nonoverlapping(src.as_ptr(), buffer, src.len());
        written.write(src.len());
    }
    Ok(())
}

/// Copies the labels (as [`l2m_local_map_labels`]) into `buffer` of `capacity` bytes and stores
/// the number copied in `*out_written`. Fails with `L2M_ERR_BUFFER_TOO_SMALL` (writing nothing)
/// when `capacity < rows * cols`.
///
/// # Safety
/// `map` must be a live local map; `buffer` must point to `capacity` writable bytes;
/// `out_written` must point to writable storage.
#[no_mangle]
pub unsafe extern "C" fn l2m_local_map_copy_labels(
    map: *const l2m_local_map_t,
    buffer: *mut u8,
    capacity: usize,
    out_written: *mut usize,
) -> l2m_status_t {
    const F: &str = "l2m_local_map_copy_labels";
    guard(F, || {
        // SAFETY: per the contract.
        let m = unsafe { args::borrow(map, F, "map") }?;
        // SAFETY: per the contract.
        unsafe { copy_out(m.map.labels(), buffer, capacity, out_written, F) }
    })
}

/// Copies the probabilities (as [`l2m_local_map_probabilities`]) into `buffer` of `capacity`
/// floats; `L2M_ERR_BUFFER_TOO_SMALL` (writing nothing) when `capacity < classes * rows * cols`.
///
/// # Safety
/// `map` must be a live local map; `buffer` must point to `capacity` writable floats;
/// `out_written` must point to writable storage.
#[no_mangle]
pub unsafe extern "C" fn l2m_local_map_copy_probabilities(
    map: *const l2m_local_map_t,
    buffer: *mut f32,
    capacity: usize,
    out_written: *mut usize,
) -> l2m_status_t {
    const F: &str = "l2m_local_map_copy_probabilities";
    guard(F, || {
        // SAFETY: per the contract.
        let m = unsafe { args::borrow(map, F, "map") }?;
        // SAFETY: per the contract.
        unsafe { copy_out(m.map.probabilities(), buffer, capacity, out_written, F) }
    })
}

/// Frees a local map. NULL is a no-op. Pointers borrowed from it become invalid.
///
/// # Safety
/// `map` must be NULL or a local map not yet freed.
#[no_mangle]
pub unsafe extern "C" fn l2m_local_map_free(map: *mut l2m_local_map_t) {
    if map.is_null() {
        return;
    }
    guard_free("l2m_local_map_free", || {
        // SAFETY: a live pointer from Box::into_raw per the contract.
        drop(unsafe { Box::from_raw(map) })
    });
}
