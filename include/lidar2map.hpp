// lidar2map C++17 wrapper: header-only, move-only RAII classes over the C ABI in lidar2map.h.
//
// Errors are thrown as lidar2map::Error (status code + the library's message). Ownership and
// thread safety are those of the C objects (see lidar2map.h):
//  - Engine: thread-safe; infer() may be called from several threads on one Engine at once.
//  - LocalMap: immutable; may be read from several threads. Views (labels(), probabilities())
//    borrow from it and are valid while it lives.
//  - GlobalMap (when the library has it): one thread at a time.
// Every class owns its handle (std::unique_ptr with the matching l2m_*_free) and can be moved,
// not copied. A moved-from object holds no handle; using it throws Error(L2M_ERR_NULL_POINTER).
#ifndef LIDAR2MAP_HPP
#define LIDAR2MAP_HPP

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

}  // namespace lidar2map

#endif  // LIDAR2MAP_HPP
