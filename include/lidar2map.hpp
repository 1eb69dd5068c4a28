// lidar2map C++17 wrapper: header-only, move-only RAII classes over the C ABI in lidar2map.h.
//
// Errors are thrown as lidar2map::Error (status code + the library's message). Ownership and
// thread safety are those of the C objects (see lidar2map.h):
//  - Engine: thread-safe; infer() may be called from several threads on one Engine at once.
//  - LocalMap: immutable; may be read from several threads. Views (labels(), probabilities())
//    borrow from it and are valid while it lives.
//  - GlobalMap: one thread at a time (queries included); it may move between threads. It keeps
//    no reference to the LocalMaps it integrated.
// Every class owns its handle (std::unique_ptr with the matching l2m_*_free) and can be moved,
// not copied. A moved-from object holds no handle; using it throws Error(L2M_ERR_NULL_POINTER).
#ifndef LIDAR2MAP_HPP
#define LIDAR2MAP_HPP

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "lidar2map.h"

namespace lidar2map {

/// A failed call: the status code and the library's message.
class Error : public std::runtime_error {
 public:
  Error(l2m_status_t status, const std::string& message)
      : std::runtime_error(std::string(l2m_status_name(static_cast<uint32_t>(status))) + ": " + message),
        status_(status) {}

  /// The C status code (never L2M_OK).
  l2m_status_t status() const noexcept { return status_; }

 private:
  l2m_status_t status_;
};

namespace detail {

/// Throws Error with this thread's last message unless `status` is L2M_OK.
inline void check(l2m_status_t status) {
  if (status != L2M_OK) {
    throw Error(status, l2m_last_error_message());
  }
}

struct EngineDeleter {
  void operator()(l2m_engine_t* p) const noexcept { l2m_engine_free(p); }
};
struct LocalMapDeleter {
  void operator()(l2m_local_map_t* p) const noexcept { l2m_local_map_free(p); }
};
struct GlobalMapDeleter {
  void operator()(l2m_global_map_t* p) const noexcept { l2m_global_map_free(p); }
};

}  // namespace detail

/// The library's version string, e.g. "0.1.0".
inline std::string version() { return l2m_version(); }

/// A read-only view of `size()` elements borrowed from an object.
template <typename T>
class View {
 public:
  View(const T* data, std::size_t size) noexcept : data_(data), size_(size) {}
  const T* data() const noexcept { return data_; }
  std::size_t size() const noexcept { return size_; }
  const T* begin() const noexcept { return data_; }
  const T* end() const noexcept { return data_ + size_; }
  /// Element `i`; throws std::out_of_range past the end.
  const T& at(std::size_t i) const {
    if (i >= size_) throw std::out_of_range("lidar2map::View::at");
    return data_[i];
  }
  const T& operator[](std::size_t i) const noexcept { return data_[i]; }

 private:
  const T* data_;
  std::size_t size_;
};

/// Options of an Engine (see l2m_engine_options_t); chain the setters.
class EngineOptions {
 public:
  EngineOptions() : raw_(l2m_engine_options_default()) {}
  EngineOptions& threads(uint32_t n) { raw_.threads = n; return *this; }
  EngineOptions& sessions(uint32_t n) { raw_.sessions = n; return *this; }
  EngineOptions& provider(l2m_provider_t p) { raw_.provider = p; return *this; }
  EngineOptions& provider_fallback(bool on) { raw_.provider_fallback = on ? 1u : 0u; return *this; }
  EngineOptions& precision(l2m_precision_t p) { raw_.precision = p; return *this; }
  EngineOptions& runtime_library(std::string path) { runtime_library_ = std::move(path); return *this; }

  /// The C struct; valid while this object lives and is not modified.
  l2m_engine_options_t raw() const {
    l2m_engine_options_t r = raw_;
    r.runtime_library = runtime_library_.empty() ? nullptr : runtime_library_.c_str();
    return r;
  }

 private:
  l2m_engine_options_t raw_;
  std::string runtime_library_;
};

/// One frame's class probabilities and labels in the ego frame.
class LocalMap {
 public:
  /// Takes ownership of a handle from the C API (may be NULL: an empty LocalMap).
  explicit LocalMap(l2m_local_map_t* raw) noexcept : raw_(raw) {}

  /// Grid and class count.
  l2m_local_map_info_t info() const {
    l2m_local_map_info_t out;
    detail::check(l2m_local_map_info(raw_.get(), &out));
    return out;
  }

  /// Class names, class 0 first.
  std::vector<std::string> class_names() const {
    std::vector<std::string> names;
    const std::size_t n = info().classes;
    for (std::size_t i = 0; i < n; ++i) {
      const char* name = nullptr;
      detail::check(l2m_local_map_class_name(raw_.get(), i, &name));
      names.emplace_back(name);
    }
    return names;
  }

  /// Labels, rows * cols, row-major; borrowed from this map.
  View<uint8_t> labels() const {
    const uint8_t* p = nullptr;
    std::size_t n = 0;
    detail::check(l2m_local_map_labels(raw_.get(), &p, &n));
    return View<uint8_t>(p, n);
  }

  /// Probabilities, classes * rows * cols, class-major; borrowed from this map.
  View<float> probabilities() const {
    const float* p = nullptr;
    std::size_t n = 0;
    detail::check(l2m_local_map_probabilities(raw_.get(), &p, &n));
    return View<float>(p, n);
  }

  /// A copy of the labels.
  std::vector<uint8_t> copy_labels() const {
    std::vector<uint8_t> out(labels().size());
    std::size_t written = 0;
    detail::check(l2m_local_map_copy_labels(raw_.get(), out.data(), out.size(), &written));
    out.resize(written);
    return out;
  }

  /// The C handle, still owned by this object.
  const l2m_local_map_t* get() const noexcept { return raw_.get(); }
  /// Gives up ownership of the C handle.
  l2m_local_map_t* release() noexcept { return raw_.release(); }

 private:
  std::unique_ptr<l2m_local_map_t, detail::LocalMapDeleter> raw_;
};

/// A loaded model. Thread-safe: infer() may run on several threads at once.
class Engine {
 public:
  /// Loads `model_path`; throws Error on failure.
  explicit Engine(const std::string& model_path, const EngineOptions& options = EngineOptions()) {
    const l2m_engine_options_t raw = options.raw();
    l2m_engine_t* e = nullptr;
    detail::check(l2m_engine_create(model_path.c_str(), &raw, &e));
    raw_.reset(e);
  }

  /// The model's grid, classes, sweeps, precision, provider and sessions.
  l2m_engine_info_t info() const {
    l2m_engine_info_t out;
    detail::check(l2m_engine_info(raw_.get(), &out));
    return out;
  }

  /// Class names, class 0 first.
  std::vector<std::string> class_names() const {
    std::vector<std::string> names;
    const std::size_t n = info().classes;
    for (std::size_t i = 0; i < n; ++i) {
      const char* name = nullptr;
      detail::check(l2m_engine_class_name(raw_.get(), i, &name));
      names.emplace_back(name);
    }
    return names;
  }

  /// One frame from a borrowed point buffer; `ego_from_sensor` is a row-major 4x4 rigid
  /// transform (16 doubles) or nullptr for points already in the ego frame.
  LocalMap infer(const l2m_point_buffer_t& points, const double* ego_from_sensor = nullptr) const {
    l2m_local_map_t* m = nullptr;
    detail::check(l2m_engine_infer(raw_.get(), &points, ego_from_sensor, &m));
    return LocalMap(m);
  }

  /// The C handle, still owned by this object.
  const l2m_engine_t* get() const noexcept { return raw_.get(); }

 private:
  std::unique_ptr<l2m_engine_t, detail::EngineDeleter> raw_;
};

/// A planar pose world_from_ego: position (metres) and heading (radians, counter-clockwise
/// about z), i.e. the quaternion (cos(yaw / 2), 0, 0, sin(yaw / 2)).
inline l2m_pose_t pose_xy_yaw(double x_m, double y_m, double yaw_rad) noexcept {
  l2m_pose_t p{};
  p.translation_m[0] = x_m;
  p.translation_m[1] = y_m;
  p.rotation_wxyz[0] = std::cos(0.5 * yaw_rad);
  p.rotation_wxyz[3] = std::sin(0.5 * yaw_rad);
  return p;
}

/// Options of a GlobalMap (see l2m_global_map_options_t); chain the setters.
class GlobalMapOptions {
 public:
  GlobalMapOptions() : raw_(l2m_global_map_options_default()) {}
  GlobalMapOptions& resolution_m(double r) { raw_.resolution_m = r; return *this; }
  GlobalMapOptions& tile_cells(uint32_t n) { raw_.tile_cells = n; return *this; }
  GlobalMapOptions& log_odds_range(float min, float max) {
    raw_.log_odds_min = min;
    raw_.log_odds_max = max;
    return *this;
  }
  GlobalMapOptions& storage_f32(bool on) { raw_.storage_f32 = on ? 1u : 0u; return *this; }
  /// Cells farther than this from the ego origin stay unobserved; 0 (the default): no limit.
  GlobalMapOptions& max_range_m(double r) { raw_.max_range_m = r; return *this; }
  /// One prior probability per class; empty (the default): uniform.
  GlobalMapOptions& prior_probabilities(std::vector<float> p) { prior_ = std::move(p); return *this; }

  /// The C struct; valid while this object lives and is not modified.
  l2m_global_map_options_t raw() const {
    l2m_global_map_options_t r = raw_;
    r.prior_probabilities = prior_.empty() ? nullptr : prior_.data();
    return r;
  }
  /// The prior given (empty: uniform).
  const std::vector<float>& prior() const noexcept { return prior_; }

 private:
  l2m_global_map_options_t raw_;
  std::vector<float> prior_;
};

/// The state of one world cell (see l2m_global_map_cell_at).
struct GlobalCell {
  /// Posterior probability per class (the prior where unobserved).
  std::vector<float> probabilities;
  /// Class of largest log-odds, or L2M_UNOBSERVED_LABEL.
  uint8_t label = L2M_UNOBSERVED_LABEL;
  /// Local maps that covered the cell.
  uint32_t observations = 0;
  bool observed() const noexcept { return observations > 0; }
};

/// A tiled world-frame semantic map fused from local maps. Not thread-safe: one thread at a
/// time (queries included); it may be moved between threads.
class GlobalMap {
 public:
  /// Takes ownership of a handle from the C API (may be NULL: an empty GlobalMap).
  explicit GlobalMap(l2m_global_map_t* raw) noexcept : raw_(raw) {}

  /// Creates an empty map for these classes (the local maps' class order, e.g.
  /// Engine::class_names()); throws Error on failure (no classes, bad options).
  explicit GlobalMap(const std::vector<std::string>& class_names,
                     const GlobalMapOptions& options = GlobalMapOptions()) {
    std::vector<const char*> names;
    names.reserve(class_names.size());
    for (const std::string& n : class_names) names.push_back(n.c_str());
    if (!options.prior().empty() && options.prior().size() != class_names.size()) {
      throw Error(L2M_ERR_INVALID_ARGUMENT, "lidar2map::GlobalMap: prior_probabilities: expected " +
                                                std::to_string(class_names.size()) + " values, found " +
                                                std::to_string(options.prior().size()));
    }
    const l2m_global_map_options_t raw = options.raw();
    const char* none = nullptr;  // no classes: a valid array of 0 names (the library says why)
    l2m_global_map_t* m = nullptr;
    detail::check(l2m_global_map_create(names.empty() ? &none : names.data(), names.size(), &raw, &m));
    raw_.reset(m);
  }

  /// Loads a map saved by save(). With `strict`, a bad tile throws (L2M_ERR_MAP_STORE naming the
  /// file); otherwise bad tiles read as unobserved and their number goes to `*bad_tiles`.
  static GlobalMap load(const std::string& dir, bool strict = true, std::size_t* bad_tiles = nullptr) {
    l2m_global_map_t* m = nullptr;
    std::size_t bad = 0;
    detail::check(l2m_global_map_load(dir.c_str(), strict ? 1u : 0u, &m, &bad));
    if (bad_tiles != nullptr) *bad_tiles = bad;
    return GlobalMap(m);
  }

  /// Warps `local` into the world with `world_from_ego` (x, y, yaw) and fuses it.
  void integrate(const LocalMap& local, const l2m_pose_t& world_from_ego) {
    detail::check(l2m_global_map_integrate(raw_.get(), local.get(), &world_from_ego));
  }

  /// Classes, resolution, tiles, local maps integrated, bounds.
  l2m_global_map_info_t info() const {
    l2m_global_map_info_t out;
    detail::check(l2m_global_map_info(raw_.get(), &out));
    return out;
  }

  /// Class names, class 0 first.
  std::vector<std::string> class_names() const {
    std::vector<std::string> names;
    const std::size_t n = info().classes;
    for (std::size_t i = 0; i < n; ++i) {
      const char* name = nullptr;
      detail::check(l2m_global_map_class_name(raw_.get(), i, &name));
      names.emplace_back(name);
    }
    return names;
  }

  /// The cell holding a world point (metres).
  GlobalCell cell_at(double x_in_world_m, double y_in_world_m) const {
    GlobalCell cell;
    cell.probabilities.resize(info().classes);
    detail::check(l2m_global_map_cell_at(raw_.get(), x_in_world_m, y_in_world_m, cell.probabilities.data(),
                                         cell.probabilities.size(), &cell.label, &cell.observations));
    return cell;
  }

  /// The label at a world point, L2M_UNOBSERVED_LABEL where no local map covered it.
  uint8_t label_at(double x_in_world_m, double y_in_world_m) const {
    uint8_t label = L2M_UNOBSERVED_LABEL;
    detail::check(l2m_global_map_label_at(raw_.get(), x_in_world_m, y_in_world_m, &label));
    return label;
  }

  /// Saves into `dir` (created if missing) as a new generation, atomically.
  void save(const std::string& dir) { detail::check(l2m_global_map_save(raw_.get(), dir.c_str())); }

  /// Writes the map as a PNG picture.
  void write_png(const std::string& path) const {
    detail::check(l2m_global_map_write_png(raw_.get(), path.c_str()));
  }

  /// The C handle, still owned by this object.
  l2m_global_map_t* get() noexcept { return raw_.get(); }
  /// The C handle, still owned by this object.
  const l2m_global_map_t* get() const noexcept { return raw_.get(); }
  /// Gives up ownership of the C handle.
  l2m_global_map_t* release() noexcept { return raw_.release(); }

 private:
  std::unique_ptr<l2m_global_map_t, detail::GlobalMapDeleter> raw_;
};

}  // namespace lidar2map

#endif  // LIDAR2MAP_HPP
