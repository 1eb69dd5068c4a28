// A C++17 client of lidar2map through the RAII wrapper: one nuScenes sweep, labels written out,
// errors as exceptions, move-only ownership.
//
// usage: infer MODEL.onnx ORT_LIBRARY POINTS.pcd.bin EGO_FROM_SENSOR.txt LABELS_OUT.bin MISSING_FILE
// Exit status: 0 when every check passed.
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
    expect(names.size() == info.classes && names.at(0) == "background", "class names");

    const std::vector<unsigned char> raw = read_bytes(argv[3]);
    std::vector<double> ego_from_sensor;
    std::ifstream matrix(argv[4]);
    for (double v; matrix >> v;) ego_from_sensor.push_back(v);
    expect(ego_from_sensor.size() == 16, "16 matrix values");

    const l2m_point_buffer_t points = l2m_point_buffer_xyzi(raw.data(), raw.size() / 20, 20);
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
