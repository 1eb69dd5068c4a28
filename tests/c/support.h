/* Helpers shared by the C test programs: checks that report and count failures, and file I/O. */
#ifndef L2M_TEST_SUPPORT_H
#define L2M_TEST_SUPPORT_H

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "lidar2map.h"

static int support_failures = 0;

/* Checks that `got` equals `expected`; for an error status also that the last-error message is
 * non-empty and contains `needle` (NULL: any message). Prints one line; counts failures. */
static inline void check_status(l2m_status_t got, l2m_status_t expected, const char* needle, const char* text) {
  const char* msg = l2m_last_error_message();
  int ok = got == expected;
  if (ok && expected != L2M_OK) {
    ok = msg != NULL && msg[0] != '\0' && (needle == NULL || strstr(msg, needle) != NULL);
  }
  printf("%s %s -> %s%s%s\n", ok ? "ok  " : "FAIL", text, l2m_status_name((uint32_t)got), got != L2M_OK ? ": " : "",
         got != L2M_OK ? msg : "");
  if (!ok) {
    printf("     expected %s with a message containing \"%s\"\n", l2m_status_name((uint32_t)expected),
           needle ? needle : "");
    support_failures++;
  }
}

/* Runs `call` and checks its status (see check_status). */
#define EXPECT_STATUS(call, expected, needle) check_status((call), (expected), (needle), #call)

/* Expects a condition. */
#define EXPECT_TRUE(cond)                                   \
  do {                                                      \
    int ok_ = (cond) ? 1 : 0;                               \
    printf("%s %s\n", ok_ ? "ok  " : "FAIL", #cond);        \
    if (!ok_) support_failures++;                           \
  } while (0)

/* Reads a whole file into a malloc'd buffer; exits on failure. */
static inline unsigned char* read_file(const char* path, size_t* out_size) {
  FILE* f = fopen(path, "rb");
  long size;
  unsigned char* data;
  if (f == NULL) {
    fprintf(stderr, "cannot open %s\n", path);
    exit(2);
  }
  fseek(f, 0, SEEK_END);
  size = ftell(f);
  fseek(f, 0, SEEK_SET);
  data = (unsigned char*)malloc(size > 0 ? (size_t)size : 1u);
  if (data == NULL || fread(data, 1, (size_t)size, f) != (size_t)size) {
    fprintf(stderr, "cannot read %s\n", path);
    exit(2);
  }
  fclose(f);
  *out_size = (size_t)size;
  return data;
}

/* Reads 16 whitespace-separated doubles (a row-major 4x4 matrix); exits on failure. */
static inline void read_matrix(const char* path, double out[16]) {
  FILE* f = fopen(path, "r");
  int i;
  if (f == NULL) {
    fprintf(stderr, "cannot open %s\n", path);
    exit(2);
  }
  for (i = 0; i < 16; ++i) {
    if (fscanf(f, "%lf", &out[i]) != 1) {
      fprintf(stderr, "%s: expected 16 numbers\n", path);
      exit(2);
    }
  }
  fclose(f);
}

/* Writes `size` bytes to `path`; exits on failure. */
static inline void write_file(const char* path, const void* data, size_t size) {
  FILE* f = fopen(path, "wb");
  if (f == NULL || fwrite(data, 1, size, f) != size) {
    fprintf(stderr, "cannot write %s\n", path);
    exit(2);
  }
  fclose(f);
}

#endif
