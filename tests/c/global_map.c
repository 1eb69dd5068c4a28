/* A C client of the global map: one nuScenes LIDAR_TOP sweep through the engine, its local map
 * fused into a global map at two ego poses, queried against the local map, saved, loaded back
 * and drawn.
 *
 * The first pose moves the local grid onto world cells (same resolution, no turn, cell centres
 * on cell centres), so the global map must say at every world point what the local map says
 * at the inverse-transformed ego point; the second pose is turned and moved.
 *
 * usage: global_map MODEL.onnx ORT_LIBRARY POINTS.pcd.bin EGO_FROM_SENSOR.txt WORKDIR
 *   WORKDIR: an existing directory; the map is saved to WORKDIR/map, drawn to WORKDIR/map.png.
 * Prints the resolution ("global map resolution R m"), the poses ("pose A tx ty tz qw qx qy qz")
 * and one line per query point ("query X Y label L obs N P0 P1 ...") for tests/tests/c_abi.rs
 * to compare with the Rust SDK.
 * Exit status: 0 when every check passed. */
#include <math.h>

#include "support.h"

#define MAX_CLASSES 256
#define MAX_QUERIES 64
#define MARGIN 0.002f /* top-1 minus top-2 probability: f16 log-odds keep such labels apart */

/* A planar pose world_from_ego: position (m) and heading (rad). */
typedef struct {
  double x, y, yaw;
} bev_t;

typedef struct {
  double x, y;
  uint8_t label;
  uint32_t observations;
  float probabilities[MAX_CLASSES];
} query_t;

static l2m_pose_t pose_of(bev_t b, double z) {
  l2m_pose_t p;
  memset(&p, 0, sizeof p);
  p.translation_m[0] = b.x;
  p.translation_m[1] = b.y;
  p.translation_m[2] = z; /* dropped by the warp: the local map is a map of the ground */
  p.rotation_wxyz[0] = cos(0.5 * b.yaw);
  p.rotation_wxyz[3] = sin(0.5 * b.yaw);
  return p;
}

static void print_pose(const char* name, const l2m_pose_t* p) {
  printf("pose %s %.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", name, p->translation_m[0], p->translation_m[1],
         p->translation_m[2], p->rotation_wxyz[0], p->rotation_wxyz[1], p->rotation_wxyz[2], p->rotation_wxyz[3]);
}

/* world = R(yaw) ego + t */
static void to_world(bev_t b, double xe, double ye, double* xw, double* yw) {
  *xw = b.x + cos(b.yaw) * xe - sin(b.yaw) * ye;
  *yw = b.y + sin(b.yaw) * xe + cos(b.yaw) * ye;
}

/* ego = R(yaw)^T (world - t) */
static void to_ego(bev_t b, double xw, double yw, double* xe, double* ye) {
  double dx = xw - b.x, dy = yw - b.y;
  *xe = cos(b.yaw) * dx + sin(b.yaw) * dy;
  *ye = -sin(b.yaw) * dx + cos(b.yaw) * dy;
}

/* 1: the ego point lies inside the grid by `margin` metres; 0: outside by `margin`; -1: near
 * the edge (not decidable with certainty). */
static int inside(const l2m_grid_t* g, double xe, double ye, double margin) {
  if (xe >= g->x_min_m + margin && xe <= g->x_max_m - margin && ye >= g->y_min_m + margin &&
      ye <= g->y_max_m - margin) {
    return 1;
  }
  if (xe < g->x_min_m - margin || xe > g->x_max_m + margin || ye < g->y_min_m - margin ||
      ye > g->y_max_m + margin) {
    return 0;
  }
  return -1;
}

/* The local label at an ego point, or -1 outside the grid. */
static int local_label_at(const l2m_grid_t* g, const uint8_t* labels, double xe, double ye) {
  double c = floor((xe - g->x_min_m) / g->resolution_m), r = floor((ye - g->y_min_m) / g->resolution_m);
  if (c < 0 || r < 0 || c >= (double)g->cols || r >= (double)g->rows) return -1;
  return labels[(size_t)r * g->cols + (size_t)c];
}

/* sigmoid(clamp(logit(p), min, max)): a cell's posterior after one observation p. */
static double one_observation(double p, double min, double max) {
  double eps = 1e-6, l;
  p = p < eps ? eps : p > 1.0 - eps ? 1.0 - eps : p;
  l = log(p / (1.0 - p));
  l = l < min ? min : l > max ? max : l;
  return 1.0 / (1.0 + exp(-l));
}

static int query(const l2m_global_map_t* map, double x, double y, query_t* q) {
  l2m_status_t s;
  memset(q, 0, sizeof *q);
  q->x = x;
  q->y = y;
  s = l2m_global_map_cell_at(map, x, y, q->probabilities, MAX_CLASSES, &q->label, &q->observations);
  if (s != L2M_OK) check_status(s, L2M_OK, NULL, "l2m_global_map_cell_at(query)");
  return s == L2M_OK;
}

static void print_query(const query_t* q, size_t classes) {
  size_t k;
  printf("query %.17g %.17g label %u obs %u", q->x, q->y, (unsigned)q->label, (unsigned)q->observations);
  for (k = 0; k < classes; ++k) printf(" %.9g", (double)q->probabilities[k]);
  printf("\n");
}

int main(int argc, char** argv) {
  l2m_engine_options_t options;
  l2m_engine_t* engine = NULL;
  l2m_engine_info_t engine_info;
  l2m_local_map_t* local = NULL;
  l2m_local_map_info_t li;
  l2m_global_map_t* map = NULL;
  l2m_global_map_t* loaded = NULL;
  l2m_global_map_t* near_map = NULL; /* the same map with a 10 m sensor range */
  l2m_global_map_info_t info, info_loaded;
  l2m_global_map_options_t gopt = l2m_global_map_options_default();
  l2m_point_buffer_t points;
  l2m_pose_t pose_a, pose_b;
  const char* names[MAX_CLASSES];
  const uint8_t* labels = NULL;
  const float* probabilities = NULL;
  double ego_from_sensor[16];
  unsigned char* raw;
  size_t raw_size, count = 0, i, r, c, classes, bad_tiles = 99, n_queries = 0;
  int checked_per_class[MAX_CLASSES] = {0};
  int label_checks = 0, label_failures = 0, near_ties = 0, observed_by[3] = {0, 0, 0};
  double worst_probability_error = 0.0;
  query_t queries[MAX_QUERIES];
  char map_dir[4096], png_path[4096];
  bev_t a, b;

  if (argc != 6) {
    fprintf(stderr, "usage: %s MODEL ORT_LIBRARY POINTS EGO_FROM_SENSOR WORKDIR\n", argv[0]);
    return 2;
  }
  snprintf(map_dir, sizeof map_dir, "%s/map", argv[5]);
  snprintf(png_path, sizeof png_path, "%s/map.png", argv[5]);

  /* One frame through the engine. */
  options = l2m_engine_options_default();
  options.threads = 2;
  options.runtime_library = argv[2];
  EXPECT_STATUS(l2m_engine_create(argv[1], &options, &engine), L2M_OK, NULL);
  if (engine == NULL) return 1;
  EXPECT_STATUS(l2m_engine_info(engine, &engine_info), L2M_OK, NULL);
  classes = engine_info.classes;
  if (classes == 0 || classes > MAX_CLASSES) return 1;
  for (i = 0; i < classes; ++i) {
    EXPECT_STATUS(l2m_engine_class_name(engine, i, &names[i]), L2M_OK, NULL);
  }
  raw = read_file(argv[3], &raw_size);
  read_matrix(argv[4], ego_from_sensor);
  points = l2m_point_buffer_xyzi(raw, raw_size / 20, 20, 255.0f);
  EXPECT_STATUS(l2m_engine_infer(engine, &points, ego_from_sensor, &local), L2M_OK, NULL);
  free(raw);
  if (local == NULL) return 1;
  EXPECT_STATUS(l2m_local_map_info(local, &li), L2M_OK, NULL);
  EXPECT_STATUS(l2m_local_map_labels(local, &labels, &count), L2M_OK, NULL);
  EXPECT_STATUS(l2m_local_map_probabilities(local, &probabilities, &count), L2M_OK, NULL);

  /* Pose A: the local grid on world cells, 1000 x 3000 cells from the world origin (the local
   * origin x_min, y_min is a cell corner); pose B: 6 m on, 2 m left, turned by 0.5 rad. */
  a.x = 1000.0 * li.grid.resolution_m - li.grid.x_min_m;
  a.y = 3000.0 * li.grid.resolution_m - li.grid.y_min_m;
  a.yaw = 0.0;
  b.x = a.x + 6.0;
  b.y = a.y + 2.0;
  b.yaw = 0.5;

  /* A global map with the engine's classes (the names are copied: the engine may go), on
   * world cells of the local map's size. */
  gopt.resolution_m = li.grid.resolution_m;
  printf("global map resolution %.17g m\n", gopt.resolution_m);
  EXPECT_STATUS(l2m_global_map_create(names, classes, &gopt, &map), L2M_OK, NULL);
  {
    /* Created while the engine (which owns the class names) lives. */
    l2m_global_map_options_t ranged = gopt;
    ranged.max_range_m = 10.0;
    EXPECT_STATUS(l2m_global_map_create(names, classes, &ranged, &near_map), L2M_OK, NULL);
  }
  if (map == NULL) return 1;
  {
    int class_names_are_the_engines = 1;
    for (i = 0; i < classes; ++i) {
      const char* name = NULL;
      class_names_are_the_engines &=
          l2m_global_map_class_name(map, i, &name) == L2M_OK && strcmp(name, names[i]) == 0;
    }
    EXPECT_TRUE(class_names_are_the_engines);
  }
  l2m_engine_free(engine);
  EXPECT_STATUS(l2m_global_map_info(map, &info), L2M_OK, NULL);
  EXPECT_TRUE(info.classes == classes && info.tiles == 0 && info.integrated == 0 && info.has_bounds == 0);
  EXPECT_TRUE(info.resolution_m == gopt.resolution_m && info.tile_cells == 256);
  {
    uint8_t label = 0;
    EXPECT_STATUS(l2m_global_map_label_at(map, a.x, a.y, &label), L2M_OK, NULL);
    EXPECT_TRUE(label == L2M_UNOBSERVED_LABEL); /* nothing integrated yet */
  }

  /* First integration: the label at the world image of a local cell is the local label. */
  pose_a = pose_of(a, 1.5);
  print_pose("A", &pose_a);
  EXPECT_STATUS(l2m_global_map_integrate(map, local, &pose_a), L2M_OK, NULL);
  EXPECT_STATUS(l2m_global_map_info(map, &info), L2M_OK, NULL);
  printf("after A: %zu tiles, %zu integrated, bounds x %.2f .. %.2f, y %.2f .. %.2f m\n", info.tiles,
         info.integrated, info.x_min_m, info.x_max_m, info.y_min_m, info.y_max_m);
  EXPECT_TRUE(info.integrated == 1 && info.tiles > 0 && info.has_bounds == 1);
  {
    const double corners[4][2] = {{li.grid.x_min_m, li.grid.y_min_m},
                                  {li.grid.x_max_m, li.grid.y_min_m},
                                  {li.grid.x_min_m, li.grid.y_max_m},
                                  {li.grid.x_max_m, li.grid.y_max_m}};
    int k, bounds_hold_the_footprint = 1;
    for (k = 0; k < 4; ++k) {
      double xw, yw;
      to_world(a, corners[k][0], corners[k][1], &xw, &yw);
      bounds_hold_the_footprint &= xw >= info.x_min_m && xw <= info.x_max_m && yw >= info.y_min_m && yw <= info.y_max_m;
    }
    EXPECT_TRUE(bounds_hold_the_footprint);
  }
  for (r = 0; r < li.grid.rows; ++r) {
    for (c = 0; c < li.grid.cols; ++c) {
      const size_t cells = li.grid.rows * li.grid.cols, cell = r * li.grid.cols + c;
      const uint8_t local_label = labels[cell];
      uint8_t label = 0, cell_label = 0;
      uint32_t obs = 0;
      float p[MAX_CLASSES];
      float second = 0.0f;
      double xw, yw, xe, ye, error = 0.0;
      size_t k;
      int ok;
      /* The world point of the local cell's centre, and back into the ego frame. */
      to_world(a, li.grid.x_min_m + ((double)c + 0.5) * li.grid.resolution_m,
               li.grid.y_min_m + ((double)r + 0.5) * li.grid.resolution_m, &xw, &yw);
      to_ego(a, xw, yw, &xe, &ye);
      for (k = 0; k < classes; ++k) {
        float v = probabilities[k * cells + cell];
        if (k != local_label && v > second) second = v;
      }
      if (probabilities[local_label * cells + cell] - second < MARGIN) {
        near_ties++; /* f16 storage may round two near-equal classes together */
        continue;
      }
      label_checks++;
      checked_per_class[local_label]++;
      ok = l2m_global_map_label_at(map, xw, yw, &label) == L2M_OK &&
           l2m_global_map_cell_at(map, xw, yw, p, MAX_CLASSES, &cell_label, &obs) == L2M_OK;
      for (k = 0; ok && k < classes; ++k) {
        double d = fabs((double)p[k] - one_observation(probabilities[k * cells + cell], gopt.log_odds_min,
                                                       gopt.log_odds_max));
        if (d > error) error = d;
      }
      if (error > worst_probability_error) worst_probability_error = error;
      ok = ok && local_label_at(&li.grid, labels, xe, ye) == local_label && label == local_label &&
           cell_label == local_label && obs == 1 && error < 1e-3;
      if (!ok && label_failures++ < 10) {
        printf("FAIL world (%.3f, %.3f) = ego (%.3f, %.3f), local cell (%zu, %zu) label %u: global label %u, "
               "cell label %u, %u observation(s), probability error %g: %s\n",
               xw, yw, xe, ye, r, c, (unsigned)local_label, (unsigned)label, (unsigned)cell_label, (unsigned)obs,
               error, l2m_last_error_message());
      }
    }
  }
  support_failures += label_failures;
  printf("first integration: the global label is the local one at %d of %d cells (%d near-ties skipped), "
         "probabilities within %.2g of one observation\n",
         label_checks - label_failures, label_checks, near_ties, worst_probability_error);
  printf("label checks: %d, %d failure(s); per class:", label_checks, label_failures);
  for (i = 0; i < classes; ++i) printf(" %d", checked_per_class[i]);
  printf("\n");
  EXPECT_TRUE(label_checks >= (int)(li.grid.rows * li.grid.cols / 2));

  /* Unobserved: far away, and just behind the local map (inside a tile or not). */
  {
    query_t q;
    double xw, yw;
    int exactly_the_uniform_prior = 1;
    if (query(map, -5000.0, 7000.0, &q)) {
      for (i = 0; i < classes; ++i) exactly_the_uniform_prior &= q.probabilities[i] == 1.0f / (float)classes;
      EXPECT_TRUE(q.label == L2M_UNOBSERVED_LABEL && q.observations == 0);
      EXPECT_TRUE(exactly_the_uniform_prior);
    }
    to_world(a, li.grid.x_min_m - 3.0, 0.0, &xw, &yw);
    if (query(map, xw, yw, &q)) {
      exactly_the_uniform_prior = 1;
      for (i = 0; i < classes; ++i) exactly_the_uniform_prior &= q.probabilities[i] == 1.0f / (float)classes;
      EXPECT_TRUE(q.label == L2M_UNOBSERVED_LABEL && q.observations == 0 && exactly_the_uniform_prior);
    }
  }

  /* A sensor range: with max_range_m = 10 the same frame observes a cell 5 m ahead, but not
     one 10.5 m ahead or beside, which the unlimited map did observe. */
  {
    query_t q, q_all;
    double xw, yw;
    if (near_map == NULL) return 1;
    EXPECT_STATUS(l2m_global_map_integrate(near_map, local, &pose_a), L2M_OK, NULL);
    to_world(a, 5.0, 0.3, &xw, &yw);
    if (query(near_map, xw, yw, &q)) EXPECT_TRUE(q.observations == 1 && q.label != L2M_UNOBSERVED_LABEL);
    to_world(a, 10.5, 0.3, &xw, &yw);
    if (query(near_map, xw, yw, &q) && query(map, xw, yw, &q_all)) {
      EXPECT_TRUE(q.observations == 0 && q.label == L2M_UNOBSERVED_LABEL && q_all.observations == 1);
    }
    to_world(a, 0.3, -10.5, &xw, &yw);
    if (query(near_map, xw, yw, &q) && query(map, xw, yw, &q_all)) {
      EXPECT_TRUE(q.observations == 0 && q_all.observations == 1);
    }
    printf("max_range_m 10: observed at 5 m, unobserved at 10.5 m ahead and beside\n");
    l2m_global_map_free(near_map);
  }

  /* Second integration, 6 m on and turned: cells in both footprints have two observations. */
  pose_b = pose_of(b, 1.5);
  print_pose("B", &pose_b);
  EXPECT_STATUS(l2m_global_map_integrate(map, local, &pose_b), L2M_OK, NULL);
  l2m_local_map_free(local); /* the global map keeps no pointer to it */
  EXPECT_STATUS(l2m_global_map_info(map, &info), L2M_OK, NULL);
  printf("after B: %zu tiles, %zu integrated\n", info.tiles, info.integrated);
  EXPECT_TRUE(info.integrated == 2);
  {
    int ix, iy, mismatches = 0;
    for (ix = -3; ix <= 3; ++ix) {
      for (iy = -2; iy <= 2; ++iy) {
        double xe = 12.0 * ix + 0.37, ye = 9.0 * iy - 0.21, xw, yw, xa, ya, xb, yb;
        query_t* q = &queries[n_queries];
        int in_a, in_b;
        to_world(a, xe, ye, &xw, &yw);
        if (!query(map, xw, yw, q)) continue;
        n_queries++;
        to_ego(a, xw, yw, &xa, &ya);
        to_ego(b, xw, yw, &xb, &yb);
        in_a = inside(&li.grid, xa, ya, 0.5);
        in_b = inside(&li.grid, xb, yb, 0.5);
        if (in_a >= 0 && in_b >= 0) {
          if ((int)q->observations != in_a + in_b) {
            printf("FAIL (%.3f, %.3f): %u observation(s), expected %d\n", xw, yw, (unsigned)q->observations,
                   in_a + in_b);
            mismatches++;
          }
          observed_by[in_a + in_b]++;
        }
        if ((q->observations == 0) != (q->label == L2M_UNOBSERVED_LABEL)) mismatches++;
      }
    }
    query(map, -5000.0, 7000.0, &queries[n_queries++]);
    printf("observation counts checked at %d + %d + %d points (0, 1, 2 local maps), %d mismatch(es)\n",
           observed_by[0], observed_by[1], observed_by[2], mismatches);
    support_failures += mismatches;
    EXPECT_TRUE(observed_by[0] > 0 && observed_by[1] > 0 && observed_by[2] > 0);
  }
  for (i = 0; i < n_queries; ++i) print_query(&queries[i], classes);

  /* Save, load back: the same map. */
  EXPECT_STATUS(l2m_global_map_save(map, map_dir), L2M_OK, NULL);
  EXPECT_STATUS(l2m_global_map_load(map_dir, 1, &loaded, &bad_tiles), L2M_OK, NULL);
  if (loaded == NULL) return 1;
  EXPECT_TRUE(bad_tiles == 0);
  EXPECT_STATUS(l2m_global_map_info(loaded, &info_loaded), L2M_OK, NULL);
  printf("loaded: %zu tiles, %zu integrated, %zu classes\n", info_loaded.tiles, info_loaded.integrated,
         info_loaded.classes);
  EXPECT_TRUE(info_loaded.tiles == info.tiles && info_loaded.integrated == 2 && info_loaded.classes == classes);
  EXPECT_TRUE(info_loaded.resolution_m == info.resolution_m && info_loaded.tile_cells == info.tile_cells);
  EXPECT_TRUE(info_loaded.has_bounds == 1 && info_loaded.x_min_m == info.x_min_m &&
              info_loaded.x_max_m == info.x_max_m && info_loaded.y_min_m == info.y_min_m &&
              info_loaded.y_max_m == info.y_max_m);
  {
    int queries_equal = 1, class_names_equal = 1;
    for (i = 0; i < n_queries; ++i) {
      query_t q;
      if (!query(loaded, queries[i].x, queries[i].y, &q)) continue;
      queries_equal &= q.label == queries[i].label && q.observations == queries[i].observations &&
              memcmp(q.probabilities, queries[i].probabilities, classes * sizeof(float)) == 0;
    }
    printf("%zu queries compared before / after save and load\n", n_queries);
    EXPECT_TRUE(queries_equal);
    for (i = 0; i < classes; ++i) {
      const char* name = NULL;
      const char* saved = NULL;
      class_names_equal &= l2m_global_map_class_name(loaded, i, &name) == L2M_OK &&
                           l2m_global_map_class_name(map, i, &saved) == L2M_OK && strcmp(name, saved) == 0;
    }
    EXPECT_TRUE(class_names_equal);
  }

  /* A picture of the loaded map. */
  EXPECT_STATUS(l2m_global_map_write_png(loaded, png_path), L2M_OK, NULL);
  {
    size_t size = 0;
    unsigned char* png = read_file(png_path, &size);
    static const unsigned char signature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
    printf("png %s: %zu bytes\n", png_path, size);
    EXPECT_TRUE(size > 8 && memcmp(png, signature, 8) == 0);
    free(png);
  }

  l2m_global_map_free(loaded);
  l2m_global_map_free(map);
  l2m_global_map_free(NULL);
  printf("%s: %d failure(s)\n", argv[0], support_failures);
  return support_failures == 0 ? 0 : 1;
}
