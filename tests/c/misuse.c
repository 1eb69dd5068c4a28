/* Calling lidar2map wrong from C: every misuse must give a status code and a message, never a
 * crash, and must leave out-parameters untouched.
 *
 * usage: misuse MODEL.onnx ORT_LIBRARY POINTS.pcd.bin NOT_ONNX_FILE MISSING_FILE
 * Exit status: 0 when every check passed. */
#include "support.h"

int main(int argc, char** argv) {
  l2m_engine_options_t options, bad;
  l2m_engine_t* engine = NULL;
  l2m_engine_t* sentinel_engine = (l2m_engine_t*)&options; /* any non-NULL address */
  l2m_engine_t* e = sentinel_engine;
  l2m_engine_info_t info;
  l2m_local_map_t* map = NULL;
  l2m_local_map_t* sentinel_map = (l2m_local_map_t*)&options;
  l2m_local_map_t* m = sentinel_map;
  l2m_local_map_info_t map_info;
  l2m_point_buffer_t points, p;
  unsigned char* raw;
  size_t raw_size, count = 12345, written = 12345, cells;
  const uint8_t* labels = NULL;
  const float* probabilities = NULL;
  const char* name = NULL;
  uint8_t small[4] = {7, 7, 7, 7};
  float small_f[4] = {7, 7, 7, 7};
  double not_rigid[16] = {2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};

  if (argc != 6) {
    fprintf(stderr, "usage: %s MODEL ORT_LIBRARY POINTS NOT_ONNX MISSING\n", argv[0]);
    return 2;
  }
  options = l2m_engine_options_default();
  options.threads = 1;
  options.runtime_library = argv[2];

  /* Engine creation. */
  EXPECT_STATUS(l2m_engine_create(NULL, &options, &e), L2M_ERR_NULL_POINTER, "model_path");
  EXPECT_STATUS(l2m_engine_create(argv[1], &options, NULL), L2M_ERR_NULL_POINTER, "out_engine");
  EXPECT_STATUS(l2m_engine_create("", &options, &e), L2M_ERR_INVALID_ARGUMENT, "empty path");
  EXPECT_STATUS(l2m_engine_create(argv[5], &options, &e), L2M_ERR_IO, argv[5]);
  EXPECT_STATUS(l2m_engine_create(argv[4], &options, &e), L2M_ERR_MODEL, argv[4]);
  bad = options;
  bad.provider = 99;
  EXPECT_STATUS(l2m_engine_create(argv[1], &bad, &e), L2M_ERR_INVALID_ARGUMENT, "provider");
  bad = options;
  bad.precision = 7;
  EXPECT_STATUS(l2m_engine_create(argv[1], &bad, &e), L2M_ERR_INVALID_ARGUMENT, "precision");
  bad = options;
  bad.precision = L2M_PRECISION_FP16;
  EXPECT_STATUS(l2m_engine_create(argv[1], &bad, &e), L2M_ERR_MODEL_MISMATCH, "precision");
  bad = options;
  bad.runtime_library = argv[5];
  EXPECT_STATUS(l2m_engine_create(argv[1], &bad, &e), L2M_ERR_RUNTIME_LIBRARY, NULL);
  EXPECT_TRUE(e == sentinel_engine); /* never written on failure */

  EXPECT_STATUS(l2m_engine_create(argv[1], &options, &engine), L2M_OK, NULL);
  if (engine == NULL) return 1;

  /* Engine queries. */
  EXPECT_STATUS(l2m_engine_info(NULL, &info), L2M_ERR_NULL_POINTER, "engine");
  EXPECT_STATUS(l2m_engine_info(engine, NULL), L2M_ERR_NULL_POINTER, "out_info");
  EXPECT_STATUS(l2m_engine_class_name(NULL, 0, &name), L2M_ERR_NULL_POINTER, "engine");
  EXPECT_STATUS(l2m_engine_class_name(engine, 0, NULL), L2M_ERR_NULL_POINTER, "out_name");
  EXPECT_STATUS(l2m_engine_class_name(engine, 99, &name), L2M_ERR_INVALID_ARGUMENT, "class_index 99");
  EXPECT_TRUE(name == NULL);

  /* Inference. */
  raw = read_file(argv[3], &raw_size);
  points = l2m_point_buffer_xyzi(raw, raw_size / 20, 20);
  EXPECT_STATUS(l2m_engine_infer(NULL, &points, NULL, &m), L2M_ERR_NULL_POINTER, "engine");
  EXPECT_STATUS(l2m_engine_infer(engine, NULL, NULL, &m), L2M_ERR_NULL_POINTER, "points");
  EXPECT_STATUS(l2m_engine_infer(engine, &points, NULL, NULL), L2M_ERR_NULL_POINTER, "out_map");
  p = points;
  p.data = NULL;
  EXPECT_STATUS(l2m_engine_infer(engine, &p, NULL, &m), L2M_ERR_NULL_POINTER, "points->data");
  p = points;
  p.count = 0;
  EXPECT_STATUS(l2m_engine_infer(engine, &p, NULL, &m), L2M_ERR_INVALID_ARGUMENT, "count is 0");
  p = points;
  p.stride_bytes = 0;
  EXPECT_STATUS(l2m_engine_infer(engine, &p, NULL, &m), L2M_ERR_INVALID_ARGUMENT, "stride_bytes is 0");
  p = points;
  p.stride_bytes = 12; /* intensity at 12..16 does not fit */
  EXPECT_STATUS(l2m_engine_infer(engine, &p, NULL, &m), L2M_ERR_INVALID_ARGUMENT, "intensity_offset");
  p = points;
  p.time_lag_offset = 20; /* beyond the 20-byte point */
  EXPECT_STATUS(l2m_engine_infer(engine, &p, NULL, &m), L2M_ERR_INVALID_ARGUMENT, "time_lag_offset");
  p = points;
  p.x_offset = (size_t)-2; /* offset + 4 overflows */
  EXPECT_STATUS(l2m_engine_infer(engine, &p, NULL, &m), L2M_ERR_INVALID_ARGUMENT, "x_offset");
  EXPECT_STATUS(l2m_engine_infer(engine, &points, not_rigid, &m), L2M_ERR_INVALID_ARGUMENT, "ego_from_sensor");
  EXPECT_TRUE(m == sentinel_map);

  EXPECT_STATUS(l2m_engine_infer(engine, &points, NULL, &map), L2M_OK, NULL);
  free(raw);
  if (map == NULL) return 1;

  /* Local map queries. */
  EXPECT_STATUS(l2m_local_map_info(NULL, &map_info), L2M_ERR_NULL_POINTER, "map");
  EXPECT_STATUS(l2m_local_map_info(map, NULL), L2M_ERR_NULL_POINTER, "out_info");
  EXPECT_STATUS(l2m_local_map_info(map, &map_info), L2M_OK, NULL);
  cells = map_info.grid.rows * map_info.grid.cols;
  EXPECT_STATUS(l2m_local_map_class_name(NULL, 0, &name), L2M_ERR_NULL_POINTER, "map");
  EXPECT_STATUS(l2m_local_map_class_name(map, 0, NULL), L2M_ERR_NULL_POINTER, "out_name");
  EXPECT_STATUS(l2m_local_map_class_name(map, map_info.classes, &name), L2M_ERR_INVALID_ARGUMENT, "class_index");
  EXPECT_STATUS(l2m_local_map_labels(NULL, &labels, &count), L2M_ERR_NULL_POINTER, "map");
  EXPECT_STATUS(l2m_local_map_labels(map, NULL, &count), L2M_ERR_NULL_POINTER, "out_labels");
  EXPECT_STATUS(l2m_local_map_labels(map, &labels, NULL), L2M_ERR_NULL_POINTER, "out_count");
  EXPECT_STATUS(l2m_local_map_probabilities(NULL, &probabilities, &count), L2M_ERR_NULL_POINTER, "map");
  EXPECT_STATUS(l2m_local_map_probabilities(map, NULL, &count), L2M_ERR_NULL_POINTER, "out_probabilities");
  EXPECT_STATUS(l2m_local_map_probabilities(map, &probabilities, NULL), L2M_ERR_NULL_POINTER, "out_count");
  EXPECT_TRUE(labels == NULL && probabilities == NULL && count == 12345);
  EXPECT_STATUS(l2m_local_map_copy_labels(NULL, small, 4, &written), L2M_ERR_NULL_POINTER, "map");
  EXPECT_STATUS(l2m_local_map_copy_labels(map, NULL, cells, &written), L2M_ERR_NULL_POINTER, "buffer");
  EXPECT_STATUS(l2m_local_map_copy_labels(map, small, 4, NULL), L2M_ERR_NULL_POINTER, "out_written");
  EXPECT_STATUS(l2m_local_map_copy_labels(map, small, 4, &written), L2M_ERR_BUFFER_TOO_SMALL, "needed");
  EXPECT_STATUS(l2m_local_map_copy_labels(map, small, 0, &written), L2M_ERR_BUFFER_TOO_SMALL, "capacity 0");
  EXPECT_STATUS(l2m_local_map_copy_probabilities(NULL, small_f, 4, &written), L2M_ERR_NULL_POINTER, "map");
  EXPECT_STATUS(l2m_local_map_copy_probabilities(map, NULL, cells, &written), L2M_ERR_NULL_POINTER, "buffer");
  EXPECT_STATUS(l2m_local_map_copy_probabilities(map, small_f, 4, NULL), L2M_ERR_NULL_POINTER, "out_written");
  EXPECT_STATUS(l2m_local_map_copy_probabilities(map, small_f, 4, &written), L2M_ERR_BUFFER_TOO_SMALL, "needed");
  EXPECT_TRUE(small[0] == 7 && small[3] == 7 && small_f[0] == 7.0f && written == 12345);

  /* Messages are per thread and stay until the next failure; names of codes. */
  EXPECT_STATUS(l2m_local_map_info(map, &map_info), L2M_OK, NULL);
  EXPECT_TRUE(strstr(l2m_last_error_message(), "capacity 4") != NULL);
  EXPECT_TRUE(strcmp(l2m_status_name(L2M_ERR_MODEL), "L2M_ERR_MODEL") == 0);
  EXPECT_TRUE(strcmp(l2m_status_name(12345), "L2M_ERR_UNKNOWN") == 0);

  /* Freeing NULL is a no-op. */
  l2m_local_map_free(NULL);
  l2m_engine_free(NULL);
  l2m_local_map_free(map);
  l2m_engine_free(engine);
  printf("%s: %d failure(s)\n", argv[0], support_failures);
  return support_failures == 0 ? 0 : 1;
}
