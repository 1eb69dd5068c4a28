// A C++17 client of lidar2map through the RAII wrapper: one nuScenes sweep, labels written out,
// the local map fused into a global map (queried, saved, loaded, drawn), errors as exceptions,
// move-only ownership.
//
// usage: infer MODEL.onnx ORT_LIBRARY POINTS.pcd.bin EGO_FROM_SENSOR.txt LABELS_OUT.bin MISSING_FILE
//   The global map goes to LABELS_OUT.bin.global_map/ and LABELS_OUT.bin.global_map.png.
// Exit status: 0 when every check passed.
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <iterator>
#include <string>
#include <type_traits>
#include <vector>

#include "lidar2map.hpp"

static_assert(!std::is_copy_constructible<lidar2map::Engine>::value, "Engine is move-only");
static_assert(std::is_nothrow_move_constructible<lidar2map::Engine>::value, "Engine moves");
static_assert(!std::is_copy_assignable<lidar2map::LocalMap>::value, "LocalMap is move-only");
static_assert(std::is_nothrow_move_assignable<lidar2map::LocalMap>::value, "LocalMap moves");
static_assert(!std::is_copy_constructible<lidar2map::GlobalMap>::value, "GlobalMap is move-only");
static_assert(!std::is_copy_assignable<lidar2map::GlobalMap>::value, "GlobalMap is move-only");
static_assert(std::is_nothrow_move_constructible<lidar2map::GlobalMap>::value, "GlobalMap moves");
static_assert(std::is_nothrow_move_assignable<lidar2map::GlobalMap>::value, "GlobalMap moves");

namespace {

int failures = 0;

void expect(bool ok, const char* what) {
  std::cout << (ok ? "ok   " : "FAIL ") << what << "\n";
  if (!ok) ++failures;
}

std::vector<unsigned char> read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::vector<unsigned char>(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

/// Runs `f`, expecting a lidar2map::Error with `status` whose message contains `needle`.
template <typename F>
void expect_error(F&& f, l2m_status_t status, const std::string& needle, const char* what) {
  try {
    f();
    expect(false, what);
  } catch (const lidar2map::Error& e) {
    std::cout << "caught: " << e.what() << "\n";
    expect(e.status() == status && std::string(e.what()).find(needle) != std::string::npos, what);
  }
}

/// The global map through the wrapper, checked against the local map it was fed.
void global_map(const lidar2map::LocalMap& local, const std::vector<std::string>& names, const std::string& base) {
  const l2m_local_map_info_t li = local.info();
  const l2m_grid_t& g = li.grid;
  const lidar2map::View<uint8_t> labels = local.labels();
  const lidar2map::View<float> p = local.probabilities();
  const std::size_t cells = g.rows * g.cols;
  const double x0 = 250.0, y0 = -80.0, yaw = -1.1;  // world_from_ego
  const double c = std::cos(yaw), s = std::sin(yaw);

  lidar2map::GlobalMap created(names);
  lidar2map::GlobalMap map = std::move(created);  // ownership moves; `created` is empty
  expect_error([&] { (void)created.info(); }, L2M_ERR_NULL_POINTER, "map", "a moved-from GlobalMap throws");
  expect(map.class_names() == names, "the global map's class names are the engine's");
  map.integrate(local, lidar2map::pose_xy_yaw(x0, y0, yaw));
  l2m_global_map_info_t info = map.info();
  expect(info.integrated == 1 && info.tiles > 0 && info.classes == names.size(), "one local map integrated");

  // Cells whose 3 x 3 neighbourhood has one label, clearly: the world image has that label.
  int checked = 0, agreed = 0;
  for (std::size_t r = 1; r + 1 < g.rows; r += 7) {
    for (std::size_t col = 1; col + 1 < g.cols; col += 5) {
      const uint8_t label = labels[r * g.cols + col];
      bool clear = true;
      for (std::size_t dr = 0; dr < 3 && clear; ++dr) {
        for (std::size_t dc = 0; dc < 3 && clear; ++dc) {
          const std::size_t cell = (r + dr - 1) * g.cols + (col + dc - 1);
          for (std::size_t k = 0; k < li.classes; ++k) {
            if (k != label && p[label * cells + cell] - p[k * cells + cell] < 0.02f) clear = false;
          }
        }
      }
      if (!clear) continue;
      const double xe = g.x_min_m + (col + 0.5) * g.resolution_m, ye = g.y_min_m + (r + 0.5) * g.resolution_m;
      const double xw = x0 + c * xe - s * ye, yw = y0 + s * xe + c * ye;
      const lidar2map::GlobalCell cell = map.cell_at(xw, yw);
      ++checked;
      if (map.label_at(xw, yw) == label && cell.label == label && cell.observations == 1) ++agreed;
    }
  }
  std::cout << "global labels equal to the local ones at " << agreed << " of " << checked << " points\n";
  expect(checked > 0 && agreed == checked, "global labels at world images of local cells");

  const lidar2map::GlobalCell far = map.cell_at(-9000.0, 4000.0);
  expect(!far.observed() && far.label == L2M_UNOBSERVED_LABEL && far.probabilities.size() == names.size() &&
             far.probabilities[0] == 1.0f / static_cast<float>(names.size()),
         "a far cell is unobserved with the prior");

  map.integrate(local, lidar2map::pose_xy_yaw(x0 + 3.0, y0 - 2.0, yaw + 0.4));
  info = map.info();
  expect(info.integrated == 2, "two local maps integrated");
  const lidar2map::GlobalCell twice = map.cell_at(x0, y0);  // the ego origin of the first pose
  expect(twice.observations == 2 && twice.label < names.size(), "the first ego origin is seen twice");

  const std::string dir = base + ".global_map";
  map.save(dir);
  std::size_t bad = 99;
  const lidar2map::GlobalMap loaded = lidar2map::GlobalMap::load(dir, true, &bad);
  const l2m_global_map_info_t info_loaded = loaded.info();
  expect(bad == 0 && info_loaded.tiles == info.tiles && info_loaded.integrated == 2, "saved and loaded");
  const lidar2map::GlobalCell again = loaded.cell_at(x0, y0);
  expect(again.probabilities == twice.probabilities && again.label == twice.label &&
             again.observations == twice.observations,
         "a cell equal before and after save and load");

  const std::string png = base + ".global_map.png";
  loaded.write_png(png);
  const std::vector<unsigned char> bytes = read_bytes(png);
  const unsigned char signature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  expect(bytes.size() > 8 && std::equal(signature, signature + 8, bytes.begin()), "a PNG file written");

  expect_error([] { lidar2map::GlobalMap none(std::vector<std::string>{}); }, L2M_ERR_INVALID_ARGUMENT,
               "class_count", "no classes throws L2M_ERR_INVALID_ARGUMENT");
  expect_error([&] { lidar2map::GlobalMap m(names, lidar2map::GlobalMapOptions().resolution_m(0.0)); },
               L2M_ERR_INVALID_ARGUMENT, "resolution_m", "resolution 0 throws L2M_ERR_INVALID_ARGUMENT");
  expect_error([&] { lidar2map::GlobalMap m(names, lidar2map::GlobalMapOptions().prior_probabilities({0.5f})); },
               L2M_ERR_INVALID_ARGUMENT, "prior_probabilities", "a short prior throws");
  expect_error([&] { map.integrate(local, lidar2map::pose_xy_yaw(std::nan(""), 0.0, 0.0)); },
               L2M_ERR_INVALID_ARGUMENT, "world_from_ego", "a NaN pose throws L2M_ERR_INVALID_ARGUMENT");
  expect_error([&] { (void)lidar2map::GlobalMap::load(dir + "/no-such-map"); }, L2M_ERR_IO, "no-such-map",
               "loading a missing map throws L2M_ERR_IO naming it");
  expect(map.info().integrated == 2, "failed calls left the map unchanged");
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 7) {
    std::cerr << "usage: " << argv[0] << " MODEL ORT_LIBRARY POINTS EGO_FROM_SENSOR LABELS_OUT MISSING\n";
    return 2;
  }
  try {
    std::cout << "lidar2map " << lidar2map::version() << "\n";
    const auto options = lidar2map::EngineOptions().threads(2).runtime_library(argv[2]);

    // A missing model is an exception carrying the status and the message.
    try {
      lidar2map::Engine missing(argv[6], options);
      expect(false, "a missing model throws");
    } catch (const lidar2map::Error& e) {
      std::cout << "caught: " << e.what() << "\n";
      expect(e.status() == L2M_ERR_IO, "a missing model throws L2M_ERR_IO");
      expect(std::string(e.what()).find(argv[6]) != std::string::npos, "the message names the file");
    }

    lidar2map::Engine first(argv[1], options);
    lidar2map::Engine engine = std::move(first);  // ownership moves; `first` is empty
    const l2m_engine_info_t info = engine.info();
    const std::vector<std::string> names = engine.class_names();
    std::cout << "precision " << (info.precision == L2M_PRECISION_INT8 ? "int8" : "float") << "\n";
    expect(names.size() == info.classes && names.at(0) == "background", "class names");

    const std::vector<unsigned char> raw = read_bytes(argv[3]);
    std::vector<double> ego_from_sensor;
    std::ifstream matrix(argv[4]);
    for (double v; matrix >> v;) ego_from_sensor.push_back(v);
    expect(ego_from_sensor.size() == 16, "16 matrix values");

    const l2m_point_buffer_t points = l2m_point_buffer_xyzi(raw.data(), raw.size() / 20, 20, 255.0f);
    lidar2map::LocalMap map = engine.infer(points, ego_from_sensor.data());
    const l2m_local_map_info_t map_info = map.info();
    const std::size_t cells = map_info.grid.rows * map_info.grid.cols;
    const lidar2map::View<uint8_t> labels = map.labels();
    expect(labels.size() == cells, "one label per cell");
    expect(map.probabilities().size() == cells * map_info.classes, "probabilities per class and cell");
    const std::vector<uint8_t> copy = map.copy_labels();
    expect(std::vector<uint8_t>(labels.begin(), labels.end()) == copy, "copied labels equal borrowed ones");
    expect(map.class_names() == names, "the map's class names are the engine's");

    lidar2map::LocalMap moved(std::move(map));
    try {
      (void)map.info();  // NOLINT: moved-from on purpose
      expect(false, "a moved-from map throws");
    } catch (const lidar2map::Error& e) {
      expect(e.status() == L2M_ERR_NULL_POINTER, "a moved-from map throws L2M_ERR_NULL_POINTER");
    }

    global_map(moved, names, argv[5]);

    std::ofstream out(argv[5], std::ios::binary);
    out.write(reinterpret_cast<const char*>(copy.data()), static_cast<std::streamsize>(copy.size()));
    expect(static_cast<bool>(out), "labels written");
  } catch (const std::exception& e) {
    std::cout << "FAIL unexpected exception: " << e.what() << "\n";
    return 1;
  }
  std::cout << argv[0] << ": " << failures << " failure(s)\n";
  return failures == 0 ? 0 : 1;
}
