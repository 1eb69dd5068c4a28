/* Two threads running inference at once on one engine must get what one thread gets.
 *
 * usage: threads MODEL.onnx ORT_LIBRARY POINTS.pcd.bin EGO_FROM_SENSOR.txt
 * Exit status: 0 when every result equals the single-thread one, bit for bit. */
#include <pthread.h>

#include "support.h"

#define THREADS 2
#define RUNS_PER_THREAD 3

typedef struct {
  const l2m_engine_t* engine;
  const l2m_point_buffer_t* points;
  const double* ego_from_sensor;
  const uint8_t* expected_labels;
  const float* expected_probabilities;
  size_t cells, values;
  int mismatches;
  l2m_status_t status;
} job_t;

/* Runs RUNS_PER_THREAD inferences and compares each with the expected result. */
static void* run(void* arg) {
  job_t* job = (job_t*)arg;
  int r;
  for (r = 0; r < RUNS_PER_THREAD; ++r) {
    l2m_local_map_t* map = NULL;
    const uint8_t* labels = NULL;
    const float* probabilities = NULL;
    size_t n = 0, m = 0;
    job->status = l2m_engine_infer(job->engine, job->points, job->ego_from_sensor, &map);
    if (job->status != L2M_OK) return NULL;
    if (l2m_local_map_labels(map, &labels, &n) != L2M_OK || l2m_local_map_probabilities(map, &probabilities, &m) != L2M_OK ||
        n != job->cells || m != job->values || memcmp(labels, job->expected_labels, n) != 0 ||
        memcmp(probabilities, job->expected_probabilities, m * sizeof(float)) != 0) {
      job->mismatches++;
    }
    l2m_local_map_free(map);
  }
  return NULL;
}

int main(int argc, char** argv) {
  l2m_engine_options_t options;
  l2m_engine_t* engine = NULL;
  l2m_engine_info_t info;
  l2m_local_map_t* reference = NULL;
  l2m_point_buffer_t points;
  double ego_from_sensor[16];
  unsigned char* raw;
  size_t raw_size, cells = 0, values = 0;
  const uint8_t* labels = NULL;
  const float* probabilities = NULL;
  pthread_t threads[THREADS];
  job_t jobs[THREADS];
  int t;

  if (argc != 5) {
    fprintf(stderr, "usage: %s MODEL ORT_LIBRARY POINTS EGO_FROM_SENSOR\n", argv[0]);
    return 2;
  }
  options = l2m_engine_options_default();
  options.threads = 1;
  options.sessions = THREADS; /* both threads run at once */
  options.runtime_library = argv[2];
  EXPECT_STATUS(l2m_engine_create(argv[1], &options, &engine), L2M_OK, NULL);
  if (engine == NULL) return 1;
  EXPECT_STATUS(l2m_engine_info(engine, &info), L2M_OK, NULL);
  EXPECT_TRUE(info.sessions == THREADS);

  raw = read_file(argv[3], &raw_size);
  read_matrix(argv[4], ego_from_sensor);
  points = l2m_point_buffer_xyzi(raw, raw_size / 20, 20, 255.0f);

  /* One thread first: the reference. */
  EXPECT_STATUS(l2m_engine_infer(engine, &points, ego_from_sensor, &reference), L2M_OK, NULL);
  if (reference == NULL) return 1;
  EXPECT_STATUS(l2m_local_map_labels(reference, &labels, &cells), L2M_OK, NULL);
  EXPECT_STATUS(l2m_local_map_probabilities(reference, &probabilities, &values), L2M_OK, NULL);

  for (t = 0; t < THREADS; ++t) {
    jobs[t].engine = engine;
    jobs[t].points = &points;
    jobs[t].ego_from_sensor = ego_from_sensor;
    jobs[t].expected_labels = labels;
    jobs[t].expected_probabilities = probabilities;
    jobs[t].cells = cells;
    jobs[t].values = values;
    jobs[t].mismatches = 0;
    jobs[t].status = L2M_OK;
    EXPECT_TRUE(pthread_create(&threads[t], NULL, run, &jobs[t]) == 0);
  }
  for (t = 0; t < THREADS; ++t) {
    pthread_join(threads[t], NULL);
    printf("thread %d: status %s, %d mismatching run(s) of %d\n", t, l2m_status_name((uint32_t)jobs[t].status),
           jobs[t].mismatches, RUNS_PER_THREAD);
    EXPECT_TRUE(jobs[t].status == L2M_OK && jobs[t].mismatches == 0);
  }

  l2m_local_map_free(reference);
  l2m_engine_free(engine);
  free(raw);
  printf("%s: %d failure(s)\n", argv[0], support_failures);
  return support_failures == 0 ? 0 : 1;
}
