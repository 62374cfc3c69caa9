/* This machine's float32 arithmetic peak, measured: independent vector multiplies and adds
 * (not fused: Rust never contracts a * b + c, so the slot kernel's peak is one operation per
 * lane per issue slot, not an FMA's two) at 128, 256 and 512 bits, on T threads.
 *
 *   gcc -O2 -march=native -ffp-contract=off -pthread bench/fp_peak.c -o /tmp/fp_peak
 *   /tmp/fp_peak [THREADS] [SECONDS]      prints JSON: lane-ops/s per width
 *
 * Used by bench/opcount.py to turn the step's operation count into a percentage of peak. */
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#define ACC 12 /* independent chains, in registers: more than latency x ports */

#define STEP(x) x = x * m; x = x + a;
#define KERNEL(NAME, BYTES)                                                        \
  typedef float NAME##_v __attribute__((vector_size(BYTES)));                    \
  static double NAME(long iters) {                                               \
    NAME##_v m, a, x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11;             \
    for (int l = 0; l < (int)(BYTES / 4); l++) {                                 \
      m[l] = 0.999999f; a[l] = 1e-7f;                                            \
      x0[l] = x1[l] = x2[l] = x3[l] = x4[l] = x5[l] = (float)l;                  \
      x6[l] = x7[l] = x8[l] = x9[l] = x10[l] = x11[l] = (float)(l + 1);          \
    }                                                                            \
    for (long it = 0; it < iters; it++) {                                        \
      STEP(x0) STEP(x1) STEP(x2) STEP(x3) STEP(x4) STEP(x5)                      \
      STEP(x6) STEP(x7) STEP(x8) STEP(x9) STEP(x10) STEP(x11)                    \
    }                                                                            \
    NAME##_v s = x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7 + x8 + x9 + x10 + x11;     \
    return (double)s[0];                                                         \
  }

KERNEL(w128, 16)
KERNEL(w256, 32)
#ifdef __AVX512F__
KERNEL(w512, 64)
#endif

typedef double (*kern)(long);
struct job { kern k; long iters; double sink; };

static void *run(void *p) {
  struct job *j = p;
  j->sink = j->k(j->iters);
  return NULL;
}

static double now(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}

/* lane-ops per second of kernel k (lanes per vector) on `threads` threads */
static double rate(kern k, int lanes, int threads, double seconds) {
  long iters = 1000;
  for (;;) {
    pthread_t th[64];
    struct job jobs[64];
    double t0 = now();
    for (int t = 0; t < threads; t++) {
      jobs[t] = (struct job){k, iters, 0};
      pthread_create(&th[t], NULL, run, &jobs[t]);
    }
    for (int t = 0; t < threads; t++) pthread_join(th[t], NULL);
    double dt = now() - t0;
    if (dt > seconds) return (double)iters * ACC * 2 * lanes * threads / dt;
    iters *= 2;
  }
}

int main(int argc, char **argv) {
  int threads = argc > 1 ? atoi(argv[1]) : 1;
  double seconds = argc > 2 ? atof(argv[2]) : 0.5;
  if (threads < 1 || threads > 64) { fprintf(stderr, "THREADS must be 1..64\n"); return 2; }
  printf("{\"threads\": %d, \"lane_ops_per_s\": {\"128\": %.4e, \"256\": %.4e", threads,
         rate(w128, 4, threads, seconds), rate(w256, 8, threads, seconds));
#ifdef __AVX512F__
  printf(", \"512\": %.4e", rate(w512, 16, threads, seconds));
#endif
  printf("}}\n");
  return 0;
}
