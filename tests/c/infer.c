/* A C client of lidar2map: one nuScenes LIDAR_TOP sweep through the engine, read back the
 * local map, write its labels.
 *
 * usage: infer MODEL.onnx ORT_LIBRARY POINTS.pcd.bin EGO_FROM_SENSOR.txt LABELS_OUT.bin
 *   POINTS: nuScenes .pcd.bin (5 floats per point: x y z intensity ring), sensor frame.
 *   EGO_FROM_SENSOR: 16 numbers, the row-major lidar2ego matrix.
 * Exit status: 0 when every check passed. */
#include "support.h"

int main(int argc, char** argv) {
  l2m_engine_options_t options;
  l2m_engine_t* engine = NULL;
  l2m_engine_info_t info;
  l2m_local_map_t* map = NULL;
  l2m_local_map_info_t map_info;
  l2m_point_buffer_t points;
  double ego_from_sensor[16];
  unsigned char* raw;
  size_t raw_size, i, count = 0, written = 0, cells;
  const uint8_t* labels = NULL;
  const float* probabilities = NULL;
  uint8_t* labels_copy;
  const char* name = NULL;
  char expected_version[64];
  double worst_sum_error = 0.0;

  if (argc != 6) {
    fprintf(stderr, "usage: %s MODEL ORT_LIBRARY POINTS EGO_FROM_SENSOR LABELS_OUT\n", argv[0]);
    return 2;
  }
  snprintf(expected_version, sizeof expected_version, "%d.%d.%d", L2M_VERSION_MAJOR, L2M_VERSION_MINOR,
           L2M_VERSION_PATCH);
  printf("lidar2map %s (header %s)\n", l2m_version(), expected_version);
  EXPECT_TRUE(strcmp(l2m_version(), expected_version) == 0);

  options = l2m_engine_options_default();
  options.threads = 2;
  options.runtime_library = argv[2];
  EXPECT_STATUS(l2m_engine_create(argv[1], &options, &engine), L2M_OK, NULL);
  if (engine == NULL) return 1;
  EXPECT_STATUS(l2m_engine_info(engine, &info), L2M_OK, NULL);
  printf("grid %zu x %zu at %.2f m, %zu classes, %u sweeps, max %u points\n", info.grid.rows, info.grid.cols,
         (double)info.grid.resolution_m, info.classes, info.sweeps, info.max_points);
  printf("precision %s\n", info.precision == L2M_PRECISION_INT8   ? "int8"
                           : info.precision == L2M_PRECISION_FP16 ? "fp16"
                                                                  : "fp32");
  for (i = 0; i < info.classes; ++i) {
    EXPECT_STATUS(l2m_engine_class_name(engine, i, &name), L2M_OK, NULL);
    printf("class %zu: %s\n", i, name);
  }

  raw = read_file(argv[3], &raw_size);
  read_matrix(argv[4], ego_from_sensor);
  points = l2m_point_buffer_xyzi(raw, raw_size / 20, 20, 255.0f);
  printf("%zu points\n", points.count);
  EXPECT_STATUS(l2m_engine_infer(engine, &points, ego_from_sensor, &map), L2M_OK, NULL);

  /* Two sweeps: the keyframe at t = 10 s at the world origin, and the same points 50 ms
   * earlier with the vehicle 1 m further back; written to LABELS_OUT.sweeps. */
  {
    l2m_sweep_t sweeps[2];
    l2m_local_map_t* multi = NULL;
    const uint8_t* multi_labels = NULL;
    size_t multi_count = 0;
    char path[4096];
    int s;
    for (s = 0; s < 2; ++s) {
      memset(&sweeps[s], 0, sizeof sweeps[s]);
      sweeps[s].points = points;
      memcpy(sweeps[s].ego_from_sensor, ego_from_sensor, sizeof ego_from_sensor);
      sweeps[s].world_from_ego.rotation_wxyz[0] = 1.0;
      sweeps[s].world_from_ego.translation_m[0] = -1.0 * s;
      sweeps[s].timestamp_s = 10.0 - 0.05 * s;
    }
    EXPECT_STATUS(l2m_engine_infer_sweeps(engine, sweeps, 2, &multi), L2M_OK, NULL);
    EXPECT_STATUS(l2m_engine_infer_sweeps(engine, sweeps, 0, &multi), L2M_ERR_INVALID_ARGUMENT, "sweep_count");
    if (multi != NULL) {
      EXPECT_STATUS(l2m_local_map_labels(multi, &multi_labels, &multi_count), L2M_OK, NULL);
      snprintf(path, sizeof path, "%s.sweeps", argv[5]);
      write_file(path, multi_labels, multi_count);
      l2m_local_map_free(multi);
    }
  }
  free(raw); /* the maps do not borrow the points */
  l2m_engine_free(engine); /* nor the engine */
  if (map == NULL) return 1;

  EXPECT_STATUS(l2m_local_map_info(map, &map_info), L2M_OK, NULL);
  cells = map_info.grid.rows * map_info.grid.cols;
  EXPECT_TRUE(map_info.grid.rows == info.grid.rows && map_info.grid.cols == info.grid.cols);
  EXPECT_TRUE(map_info.classes == info.classes);
  printf("origin (%.2f, %.2f) m\n", (double)map_info.grid.x_min_m, (double)map_info.grid.y_min_m);
  EXPECT_STATUS(l2m_local_map_class_name(map, 0, &name), L2M_OK, NULL);
  EXPECT_TRUE(strcmp(name, "background") == 0);

  EXPECT_STATUS(l2m_local_map_labels(map, &labels, &count), L2M_OK, NULL);
  EXPECT_TRUE(count == cells);
  labels_copy = (uint8_t*)malloc(cells);
  EXPECT_STATUS(l2m_local_map_copy_labels(map, labels_copy, cells, &written), L2M_OK, NULL);
  EXPECT_TRUE(written == cells && memcmp(labels, labels_copy, cells) == 0);

  EXPECT_STATUS(l2m_local_map_probabilities(map, &probabilities, &count), L2M_OK, NULL);
  EXPECT_TRUE(count == map_info.classes * cells);
  for (i = 0; i < cells; ++i) {
    size_t c, best = 0;
    double sum = 0.0;
    for (c = 0; c < map_info.classes; ++c) {
      sum += probabilities[c * cells + i];
      if (probabilities[c * cells + i] > probabilities[best * cells + i]) best = c;
    }
    if (best != labels[i]) {
      printf("FAIL label of cell %zu is %u, argmax is %zu\n", i, labels[i], best);
      support_failures++;
      break;
    }
    if (sum - 1.0 > worst_sum_error || 1.0 - sum > worst_sum_error) worst_sum_error = sum > 1.0 ? sum - 1.0 : 1.0 - sum;
  }
  printf("worst |sum of probabilities - 1| = %g\n", worst_sum_error);
  EXPECT_TRUE(worst_sum_error < 1e-4);

  write_file(argv[5], labels_copy, cells);
  free(labels_copy);
  l2m_local_map_free(map);
  l2m_local_map_free(NULL);
  l2m_engine_free(NULL);
  printf("%s: %d failure(s)\n", argv[0], support_failures);
  return support_failures == 0 ? 0 : 1;
}
