/* Calling lidar2map wrong from C: every misuse must give a status code and a message, never a
 * crash, and must leave out-parameters untouched.
 *
 * usage: misuse MODEL.onnx ORT_LIBRARY POINTS.pcd.bin NOT_ONNX_FILE MISSING_FILE WORKDIR
 *   WORKDIR: an existing, empty directory for global maps saved, corrupted and loaded.
 * Exit status: 0 when every check passed. */
#include <math.h>

#include "support.h"

/* Flips bytes in the middle of the first tile file listed in DIR/manifest.json; writes the
 * tile's path to `out_path`. Returns 0 when no tile is listed. */
static int corrupt_first_tile(const char* dir, char* out_path, size_t out_size) {
  char manifest_path[4096];
  size_t size = 0, n;
  unsigned char* manifest;
  unsigned char* tile;
  const char* key = "\"file\":\"";
  char* start;
  char* end;
  snprintf(manifest_path, sizeof manifest_path, "%s/manifest.json", dir);
  manifest = read_file(manifest_path, &size);
  manifest = (unsigned char*)realloc(manifest, size + 1);
  if (manifest == NULL) return 0;
  manifest[size] = '\0';
  start = strstr((char*)manifest, key);
  end = start ? strchr(start + strlen(key), '"') : NULL;
  if (start == NULL || end == NULL) {
    free(manifest);
    return 0;
  }
  start += strlen(key);
  *end = '\0';
  snprintf(out_path, out_size, "%s/tiles/%s", dir, start);
  free(manifest);
  tile = read_file(out_path, &size);
  for (n = size / 2; n < size / 2 + 8 && n < size; ++n) tile[n] ^= 0xa5;
  write_file(out_path, tile, size);
  free(tile);
  return 1;
}

/* Overwrites DIR/manifest.json with text that is not a manifest. */
static void corrupt_manifest(const char* dir) {
  char path[4096];
  static const char text[] = "{\"format\": \"something else\"}";
  snprintf(path, sizeof path, "%s/manifest.json", dir);
  write_file(path, text, sizeof text - 1);
}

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

  if (argc != 7) {
    fprintf(stderr, "usage: %s MODEL ORT_LIBRARY POINTS NOT_ONNX MISSING WORKDIR\n", argv[0]);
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
  points = l2m_point_buffer_xyzi(raw, raw_size / 20, 20, 255.0f);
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
  p.intensity_full_scale = 0.0f; /* a description that forgot it */
  EXPECT_STATUS(l2m_engine_infer(engine, &p, NULL, &m), L2M_ERR_INVALID_ARGUMENT, "intensity_full_scale");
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

  /* Global maps. */
  {
    const char* names[4] = {NULL, NULL, NULL, NULL};
    const char* with_null[4] = {"background", "divider", NULL, "boundary"};
    char many_names[255][8];
    const char* many[255];
    l2m_global_map_t* gm = NULL;
    l2m_global_map_t* gm3 = NULL;
    l2m_global_map_t* sentinel_gm = (l2m_global_map_t*)&options;
    l2m_global_map_t* g = sentinel_gm;
    l2m_global_map_options_t go = l2m_global_map_options_default(), gbad;
    l2m_global_map_info_t ginfo, partial_info;
    l2m_pose_t pose, bad_pose;
    float prior[4] = {0.4f, 0.2f, 0.2f, 0.2f};
    float bad_prior[4] = {0.0f, 0.5f, 0.25f, 0.25f};
    float probs[4] = {7, 7, 7, 7};
    uint8_t label = 7;
    uint32_t obs = 7;
    size_t bad_tiles = 12345, k;
    char dir[4096], copy_dir[4096], bad_dir[4096], png[4096], tile_path[4096], missing_dir[4096];
    const char* gname = NULL;

    snprintf(dir, sizeof dir, "%s/map", argv[6]);
    snprintf(copy_dir, sizeof copy_dir, "%s/map-corrupted-tile", argv[6]);
    snprintf(bad_dir, sizeof bad_dir, "%s/map-bad-manifest", argv[6]);
    snprintf(png, sizeof png, "%s/map.png", argv[6]);
    snprintf(missing_dir, sizeof missing_dir, "%s/no-such-map", argv[6]);
    for (k = 0; k < 4; ++k) EXPECT_STATUS(l2m_local_map_class_name(map, k, &names[k]), L2M_OK, NULL);
    for (k = 0; k < 255; ++k) {
      snprintf(many_names[k], sizeof many_names[k], "c%zu", k);
      many[k] = many_names[k];
    }
    EXPECT_TRUE(go.resolution_m == 0.15 && go.tile_cells == 256 && go.storage_f32 == 0 &&
                go.prior_probabilities == NULL && go.log_odds_min < go.log_odds_max && go.max_range_m == 0.0);

    /* Creation: every pointer, every bad option; *out_map is never written on failure. */
    EXPECT_STATUS(l2m_global_map_create(NULL, 4, NULL, &g), L2M_ERR_NULL_POINTER, "class_names");
    EXPECT_STATUS(l2m_global_map_create(names, 4, NULL, NULL), L2M_ERR_NULL_POINTER, "out_map");
    EXPECT_STATUS(l2m_global_map_create(with_null, 4, NULL, &g), L2M_ERR_NULL_POINTER, "class_names[2]");
    EXPECT_STATUS(l2m_global_map_create(names, 0, NULL, &g), L2M_ERR_INVALID_ARGUMENT, "class_count");
    EXPECT_STATUS(l2m_global_map_create(many, 255, NULL, &g), L2M_ERR_INVALID_ARGUMENT, "class_count");
    gbad = go;
    gbad.resolution_m = 0.0;
    EXPECT_STATUS(l2m_global_map_create(names, 4, &gbad, &g), L2M_ERR_INVALID_ARGUMENT, "resolution_m");
    gbad.resolution_m = nan("");
    EXPECT_STATUS(l2m_global_map_create(names, 4, &gbad, &g), L2M_ERR_INVALID_ARGUMENT, "resolution_m");
    gbad.resolution_m = -0.15;
    EXPECT_STATUS(l2m_global_map_create(names, 4, &gbad, &g), L2M_ERR_INVALID_ARGUMENT, "resolution_m");
    gbad = go;
    gbad.tile_cells = 1;
    EXPECT_STATUS(l2m_global_map_create(names, 4, &gbad, &g), L2M_ERR_INVALID_ARGUMENT, "tile_cells");
    gbad.tile_cells = 100000;
    EXPECT_STATUS(l2m_global_map_create(names, 4, &gbad, &g), L2M_ERR_INVALID_ARGUMENT, "tile_cells");
    gbad = go;
    gbad.log_odds_min = 4.0f;
    EXPECT_STATUS(l2m_global_map_create(names, 4, &gbad, &g), L2M_ERR_INVALID_ARGUMENT, "log_odds_min");
    gbad = go;
    gbad.max_range_m = -1.0;
    EXPECT_STATUS(l2m_global_map_create(names, 4, &gbad, &g), L2M_ERR_INVALID_ARGUMENT, "max_range_m");
    gbad.max_range_m = nan("");
    EXPECT_STATUS(l2m_global_map_create(names, 4, &gbad, &g), L2M_ERR_INVALID_ARGUMENT, "max_range_m");
    gbad = go;
    gbad.prior_probabilities = bad_prior;
    EXPECT_STATUS(l2m_global_map_create(names, 4, &gbad, &g), L2M_ERR_INVALID_ARGUMENT, "prior_probabilities[0]");
    EXPECT_TRUE(g == sentinel_gm);

    go.prior_probabilities = prior;
    go.storage_f32 = 1;
    EXPECT_STATUS(l2m_global_map_create(names, 4, &go, &gm), L2M_OK, NULL);
    EXPECT_STATUS(l2m_global_map_create(names, 3, NULL, &gm3), L2M_OK, NULL);
    if (gm == NULL || gm3 == NULL) return 1;

    /* Integration. */
    memset(&pose, 0, sizeof pose);
    pose.translation_m[0] = 100.0;
    pose.rotation_wxyz[0] = 1.0;
    EXPECT_STATUS(l2m_global_map_integrate(NULL, map, &pose), L2M_ERR_NULL_POINTER, "map");
    EXPECT_STATUS(l2m_global_map_integrate(gm, NULL, &pose), L2M_ERR_NULL_POINTER, "local");
    EXPECT_STATUS(l2m_global_map_integrate(gm, map, NULL), L2M_ERR_NULL_POINTER, "world_from_ego");
    bad_pose = pose;
    bad_pose.translation_m[1] = nan("");
    EXPECT_STATUS(l2m_global_map_integrate(gm, map, &bad_pose), L2M_ERR_INVALID_ARGUMENT, "world_from_ego");
    bad_pose = pose;
    bad_pose.rotation_wxyz[0] = nan("");
    EXPECT_STATUS(l2m_global_map_integrate(gm, map, &bad_pose), L2M_ERR_INVALID_ARGUMENT, "world_from_ego");
    bad_pose = pose;
    bad_pose.rotation_wxyz[0] = 0.0; /* the zero quaternion */
    EXPECT_STATUS(l2m_global_map_integrate(gm, map, &bad_pose), L2M_ERR_INVALID_ARGUMENT, "world_from_ego");
    bad_pose = pose;
    bad_pose.translation_m[0] = 1e15;
    EXPECT_STATUS(l2m_global_map_integrate(gm, map, &bad_pose), L2M_ERR_INVALID_ARGUMENT, NULL);
    EXPECT_STATUS(l2m_global_map_integrate(gm3, map, &pose), L2M_ERR_INVALID_ARGUMENT, "classes");
    EXPECT_STATUS(l2m_global_map_info(gm, &ginfo), L2M_OK, NULL);
    EXPECT_TRUE(ginfo.integrated == 0 && ginfo.tiles == 0); /* failures left the map unchanged */

    /* An empty map: nothing to draw; unobserved cells report the prior given. */
    EXPECT_STATUS(l2m_global_map_write_png(gm, png), L2M_ERR_INVALID_ARGUMENT, "no tiles");
    EXPECT_STATUS(l2m_global_map_cell_at(gm, 0.0, 0.0, probs, 4, &label, &obs), L2M_OK, NULL);
    EXPECT_TRUE(label == L2M_UNOBSERVED_LABEL && obs == 0 && probs[0] == prior[0] && probs[3] == prior[3]);
    EXPECT_STATUS(l2m_global_map_integrate(gm, map, &pose), L2M_OK, NULL);

    /* Queries. */
    EXPECT_STATUS(l2m_global_map_info(NULL, &ginfo), L2M_ERR_NULL_POINTER, "map");
    EXPECT_STATUS(l2m_global_map_info(gm, NULL), L2M_ERR_NULL_POINTER, "out_info");
    EXPECT_STATUS(l2m_global_map_class_name(NULL, 0, &gname), L2M_ERR_NULL_POINTER, "map");
    EXPECT_STATUS(l2m_global_map_class_name(gm, 0, NULL), L2M_ERR_NULL_POINTER, "out_name");
    EXPECT_STATUS(l2m_global_map_class_name(gm, 4, &gname), L2M_ERR_INVALID_ARGUMENT, "class_index 4");
    EXPECT_TRUE(gname == NULL);
    label = 7;
    obs = 7;
    probs[0] = 7.0f;
    EXPECT_STATUS(l2m_global_map_cell_at(NULL, 100.0, 0.0, probs, 4, &label, &obs), L2M_ERR_NULL_POINTER, "map");
    EXPECT_STATUS(l2m_global_map_cell_at(gm, 100.0, 0.0, NULL, 4, &label, &obs), L2M_ERR_NULL_POINTER,
                  "probabilities");
    EXPECT_STATUS(l2m_global_map_cell_at(gm, 100.0, 0.0, probs, 4, NULL, &obs), L2M_ERR_NULL_POINTER, "out_label");
    EXPECT_STATUS(l2m_global_map_cell_at(gm, 100.0, 0.0, probs, 4, &label, NULL), L2M_ERR_NULL_POINTER,
                  "out_observations");
    EXPECT_STATUS(l2m_global_map_cell_at(gm, 100.0, 0.0, probs, 3, &label, &obs), L2M_ERR_BUFFER_TOO_SMALL,
                  "4 probabilities needed");
    EXPECT_STATUS(l2m_global_map_cell_at(gm, nan(""), 0.0, probs, 4, &label, &obs), L2M_ERR_INVALID_ARGUMENT,
                  "not finite");
    EXPECT_STATUS(l2m_global_map_cell_at(gm, 0.0, INFINITY, probs, 4, &label, &obs), L2M_ERR_INVALID_ARGUMENT,
                  "not finite");
    EXPECT_STATUS(l2m_global_map_label_at(NULL, 100.0, 0.0, &label), L2M_ERR_NULL_POINTER, "map");
    EXPECT_STATUS(l2m_global_map_label_at(gm, 100.0, 0.0, NULL), L2M_ERR_NULL_POINTER, "out_label");
    EXPECT_STATUS(l2m_global_map_label_at(gm, nan(""), 0.0, &label), L2M_ERR_INVALID_ARGUMENT, "not finite");
    EXPECT_TRUE(label == 7 && obs == 7 && probs[0] == 7.0f); /* never written on failure */
    EXPECT_STATUS(l2m_global_map_cell_at(gm, 100.0, 0.0, probs, 4, &label, &obs), L2M_OK, NULL);
    EXPECT_TRUE(obs == 1 && label < 4);

    /* Saving and drawing. */
    EXPECT_STATUS(l2m_global_map_save(NULL, dir), L2M_ERR_NULL_POINTER, "map");
    EXPECT_STATUS(l2m_global_map_save(gm, NULL), L2M_ERR_NULL_POINTER, "dir");
    EXPECT_STATUS(l2m_global_map_save(gm, ""), L2M_ERR_INVALID_ARGUMENT, "empty path");
    EXPECT_STATUS(l2m_global_map_save(gm, argv[4]), L2M_ERR_IO, argv[4]); /* a file, not a directory */
    EXPECT_STATUS(l2m_global_map_write_png(NULL, png), L2M_ERR_NULL_POINTER, "map");
    EXPECT_STATUS(l2m_global_map_write_png(gm, NULL), L2M_ERR_NULL_POINTER, "path");
    EXPECT_STATUS(l2m_global_map_write_png(gm, ""), L2M_ERR_INVALID_ARGUMENT, "empty path");
    snprintf(tile_path, sizeof tile_path, "%s/no/such/dir/map.png", argv[6]);
    EXPECT_STATUS(l2m_global_map_write_png(gm, tile_path), L2M_ERR_IO, "map.png");
    EXPECT_STATUS(l2m_global_map_save(gm, dir), L2M_OK, NULL);
    EXPECT_STATUS(l2m_global_map_save(gm, copy_dir), L2M_OK, NULL);
    EXPECT_STATUS(l2m_global_map_save(gm, bad_dir), L2M_OK, NULL);

    /* Loading: bad arguments, a missing directory, a corrupted tile, a corrupted manifest. */
    g = sentinel_gm;
    EXPECT_STATUS(l2m_global_map_load(NULL, 1, &g, &bad_tiles), L2M_ERR_NULL_POINTER, "dir");
    EXPECT_STATUS(l2m_global_map_load(dir, 1, NULL, &bad_tiles), L2M_ERR_NULL_POINTER, "out_map");
    EXPECT_STATUS(l2m_global_map_load(dir, 1, &g, NULL), L2M_ERR_NULL_POINTER, "out_bad_tiles");
    EXPECT_STATUS(l2m_global_map_load("", 1, &g, &bad_tiles), L2M_ERR_INVALID_ARGUMENT, "empty path");
    EXPECT_STATUS(l2m_global_map_load(missing_dir, 1, &g, &bad_tiles), L2M_ERR_IO, missing_dir);
    EXPECT_STATUS(l2m_global_map_load(missing_dir, 0, &g, &bad_tiles), L2M_ERR_IO, "manifest.json");
    EXPECT_TRUE(corrupt_first_tile(copy_dir, tile_path, sizeof tile_path));
    printf("     corrupted %s\n", tile_path);
    EXPECT_STATUS(l2m_global_map_load(copy_dir, 1, &g, &bad_tiles), L2M_ERR_MAP_STORE, tile_path);
    corrupt_manifest(bad_dir);
    EXPECT_STATUS(l2m_global_map_load(bad_dir, 0, &g, &bad_tiles), L2M_ERR_MAP_STORE, "manifest.json");
    EXPECT_TRUE(g == sentinel_gm && bad_tiles == 12345);

    /* Not strict: the bad tile is left out and counted, the rest loads. */
    EXPECT_STATUS(l2m_global_map_info(gm, &ginfo), L2M_OK, NULL);
    g = NULL;
    EXPECT_STATUS(l2m_global_map_load(copy_dir, 0, &g, &bad_tiles), L2M_OK, NULL);
    memset(&partial_info, 0, sizeof partial_info);
    EXPECT_STATUS(l2m_global_map_info(g, &partial_info), L2M_OK, NULL);
    printf("     %zu bad tile(s); %zu of %zu tiles loaded\n", bad_tiles, partial_info.tiles, ginfo.tiles);
    EXPECT_TRUE(bad_tiles == 1 && partial_info.tiles + 1 == ginfo.tiles && partial_info.integrated == 1);
    l2m_global_map_free(g);
    g = NULL;
    EXPECT_STATUS(l2m_global_map_load(dir, 1, &g, &bad_tiles), L2M_OK, NULL);
    EXPECT_TRUE(bad_tiles == 0);
    l2m_global_map_free(g);

    l2m_global_map_free(gm3);
    l2m_global_map_free(gm);
    l2m_global_map_free(NULL);
  }

  /* Freeing NULL is a no-op. */
  l2m_local_map_free(NULL);
  l2m_engine_free(NULL);
  l2m_local_map_free(map);
  l2m_engine_free(engine);
  printf("%s: %d failure(s)\n", argv[0], support_failures);
  return support_failures == 0 ? 0 : 1;
}
