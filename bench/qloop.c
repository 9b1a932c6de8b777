/* qloop.c: the Q-learning work of kernel._episodes as a plain C loop, the bench's speed anchor.
 *
 * Same tables (move int32[n_cells][4], door_of and button_of int64[n_cells], the state table
 * int32[n_cells][n_masks] with its stride), same step logic and the same order of checks as
 * prospective_repair/core/kernel.py; only the random numbers differ (xorshift64* here, or
 * PCG64 XSL-RR 128/64 with -DQLOOP_PCG64, the generator numpy and the kernel use).
 *
 * Usage: qloop TABLES_FILE MIN_SECONDS SEED
 * Runs repetitions (fresh Q, then one episode per start mask of the file) until MIN_SECONDS of
 * episode time have passed, and prints one JSON object: steps, seconds, reps and a checksum.
 * The bench writes TABLES_FILE (layout: see read_tables) and compiles this file with gcc -O2.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#define N_ACTIONS 4

#ifdef QLOOP_PCG64
typedef struct { __uint128_t state, inc; } rng_t;
static const __uint128_t PCG_MULT =
    ((__uint128_t)2549297995355413924ULL << 64) + 4865540595714422341ULL;

static inline uint64_t rng_next(rng_t *r) {
  r->state = r->state * PCG_MULT + r->inc;
  uint64_t v = (uint64_t)(r->state >> 64) ^ (uint64_t)r->state;
  unsigned rot = (unsigned)(r->state >> 122);
  return (v >> rot) | (v << ((-rot) & 63));
}

static void rng_seed(rng_t *r, uint64_t seed) {
  r->state = 0;
  r->inc = ((__uint128_t)seed << 1) | 1u;
  rng_next(r);
  r->state += ((__uint128_t)0x9e3779b97f4a7c15ULL << 64) + seed;
  rng_next(r);
}
#define RNG_NAME "pcg64"
#else
typedef struct { uint64_t s; } rng_t;

static inline uint64_t rng_next(rng_t *r) {
  uint64_t x = r->s;
  x ^= x >> 12;
  x ^= x << 25;
  x ^= x >> 27;
  r->s = x;
  return x * 0x2545F4914F6CDD1DULL;
}

static void rng_seed(rng_t *r, uint64_t seed) {
  r->s = seed * 0x9E3779B97F4A7C15ULL + 0x632BE59BD9B4E019ULL;
  if (r->s == 0) r->s = 1;
  rng_next(r);
}
#define RNG_NAME "xorshift64*"
#endif

/* A double in [0, 1) from the top 53 bits, as numpy's Generator.random() makes it. */
static inline double rng_random(rng_t *r) { return (double)(rng_next(r) >> 11) * 0x1.0p-53; }

typedef struct {
  int64_t n_cells, n_masks, stride, start, goal, step_cap, n_episodes, buttons_live;
  double alpha, gamma, epsilon, step_reward, goal_reward, q_init_scale;
  int32_t *move;
  int64_t *door_of, *button_of;
  int32_t *table;
  int64_t *start_masks;
} world_t;

static void *read_array(FILE *f, size_t n, size_t size, const char *what) {
  void *p = malloc(n * size);
  if (p == NULL || fread(p, size, n, f) != n) {
    fprintf(stderr, "qloop: cannot read %s\n", what);
    exit(2);
  }
  return p;
}

/* File layout (little-endian, as numpy writes it): 8 int64 (n_cells, n_masks, stride, start,
 * goal, step_cap, n_episodes, buttons_live), 6 float64 (alpha, gamma, epsilon, step_reward,
 * goal_reward, q_init_scale), then move, door_of, button_of, table, start_masks. */
static void read_tables(const char *path, world_t *w) {
  FILE *f = fopen(path, "rb");
  if (f == NULL) {
    fprintf(stderr, "qloop: cannot open %s\n", path);
    exit(2);
  }
  int64_t *h = read_array(f, 8, sizeof(int64_t), "header");
  double *p = read_array(f, 6, sizeof(double), "parameters");
  w->n_cells = h[0]; w->n_masks = h[1]; w->stride = h[2]; w->start = h[3];
  w->goal = h[4]; w->step_cap = h[5]; w->n_episodes = h[6]; w->buttons_live = h[7];
  w->alpha = p[0]; w->gamma = p[1]; w->epsilon = p[2];
  w->step_reward = p[3]; w->goal_reward = p[4]; w->q_init_scale = p[5];
  free(h);
  free(p);
  w->move = read_array(f, (size_t)(w->n_cells * N_ACTIONS), sizeof(int32_t), "move");
  w->door_of = read_array(f, (size_t)w->n_cells, sizeof(int64_t), "door_of");
  w->button_of = read_array(f, (size_t)w->n_cells, sizeof(int64_t), "button_of");
  w->table = read_array(f, (size_t)(w->n_cells * w->n_masks), sizeof(int32_t), "table");
  w->start_masks = read_array(f, (size_t)w->n_episodes, sizeof(int64_t), "start_masks");
  fclose(f);
}

/* kernel._episodes, line for line. Returns the number of agent steps; adds returns to *ret_sum. */
static int64_t episodes(const world_t *w, double *q, rng_t *rng, double *ret_sum) {
  const int64_t stride = w->stride, n_masks = w->n_masks;
  int64_t total_steps = 0;
  for (int64_t e = 0; e < w->n_episodes; e++) {
    int64_t mask = w->start_masks[e];
    int64_t cell = w->start;
    int64_t s = cell * stride + w->table[cell * n_masks + mask];
    double ret = 0.0;
    int64_t steps = 0;
    for (;;) {
      int a;
      if (rng_random(rng) < w->epsilon) {
        a = (int)(rng_random(rng) * N_ACTIONS);
      } else {
        const double *row = q + s * N_ACTIONS;
        double best = row[0];
        int n_ties = 1;
        a = 0;
        for (int b = 1; b < N_ACTIONS; b++) {
          double v = row[b];
          if (v > best) {
            best = v;
            a = b;
            n_ties = 1;
          } else if (v == best) {
            n_ties++;
          }
        }
        if (n_ties > 1) {
          int pick = (int)(rng_random(rng) * n_ties);
          for (int b = 0; b < N_ACTIONS; b++) {
            if (row[b] == best) {
              if (pick == 0) {
                a = b;
                break;
              }
              pick--;
            }
          }
        }
      }
      int64_t nxt = w->move[cell * N_ACTIONS + a];
      int64_t d = w->door_of[nxt];
      if (d >= 0 && ((mask >> d) & 1)) nxt = cell;
      if (nxt != cell && w->buttons_live) {
        int64_t btn = w->button_of[nxt];
        if (btn >= 0) mask ^= (int64_t)1 << btn;
      }
      cell = nxt;
      steps++;
      double r = w->step_reward;
      int at_goal = cell == w->goal;
      if (at_goal) r += w->goal_reward;
      int64_t s2 = cell * stride + w->table[cell * n_masks + mask];
      double target;
      if (at_goal) {
        target = r;
      } else {
        const double *row2 = q + s2 * N_ACTIONS;
        double m = row2[0];
        for (int b = 1; b < N_ACTIONS; b++)
          if (row2[b] > m) m = row2[b];
        target = r + w->gamma * m;
      }
      q[s * N_ACTIONS + a] += w->alpha * (target - q[s * N_ACTIONS + a]);
      ret += r;
      s = s2;
      if (at_goal || steps >= w->step_cap) break;
    }
    *ret_sum += ret;
    total_steps += steps;
  }
  return total_steps;
}

static double now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv) {
  if (argc != 4) {
    fprintf(stderr, "usage: qloop TABLES_FILE MIN_SECONDS SEED\n");
    return 2;
  }
  world_t w;
  read_tables(argv[1], &w);
  double min_seconds = atof(argv[2]);
  rng_t rng;
  rng_seed(&rng, strtoull(argv[3], NULL, 10));
  int64_t n_states = w.n_cells * w.stride;
  double *q = malloc((size_t)(n_states * N_ACTIONS) * sizeof(double));
  if (q == NULL) return 2;
  int64_t steps = 0, reps = 0;
  double seconds = 0.0, ret_sum = 0.0, checksum = 0.0;
  do {
    for (int64_t i = 0; i < n_states * N_ACTIONS; i++) q[i] = w.q_init_scale * rng_random(&rng);
    double t0 = now();
    steps += episodes(&w, q, &rng, &ret_sum);
    seconds += now() - t0;
    reps++;
    for (int64_t i = 0; i < n_states * N_ACTIONS; i += 97) checksum += q[i];
  } while (seconds < min_seconds);
  printf("{\"rng\": \"%s\", \"steps\": %lld, \"seconds\": %.6f, \"reps\": %lld, "
         "\"mean_return\": %.6f, \"checksum\": %.9g}\n",
         RNG_NAME, (long long)steps, seconds, (long long)reps,
         ret_sum / (double)(reps * w.n_episodes), checksum);
  return 0;
}
