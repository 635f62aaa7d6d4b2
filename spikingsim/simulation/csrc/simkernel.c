/* Fused integrate-and-fire kernel of spikingsim (see spikingsim/kernel.py for the model, the
 * random stream "rng version 2" and the calling convention).
 *
 * One pass per pixel: the crossings of the pixel's integrate-and-fire process are walked in
 * registers (first crossing at substep ceil(R / a), then one budget draw per cycle; the budgets
 * of a pixel's next 4-64 cycles are drawn together, see bcache_t), spikes are scattered into an
 * output tile zeroed just before, dark spikes are ORed in from the pixel's own stream. Work items (sample, pixel tile) are shared by blocking pthreads through one atomic
 * counter: no thread ever spins, so a busy machine slows the kernel, it does not stall it.
 */
#define _POSIX_C_SOURCE 200809L  /* clock_gettime under -std=c11 */
#include <math.h>
#include <pthread.h>
#if (defined(__x86_64__) || defined(__i386__)) && (defined(__GNUC__) || defined(__clang__))
#include <immintrin.h>
#endif
#include <stdatomic.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "simkernel.h"

#define SSK_GOLDEN 0x9E3779B97F4A7C15ULL
#define SSK_NEVER ((int64_t)1 << 62)
#define SSK_PI 3.14159265358979323846
#define SSK_ZIG_R 3.442619855896652  /* 128-layer ziggurat edge, solved so the top layer closes */

/* splitmix64 output function of state x (Steele, Lea & Flood 2014): the word after x. */
static inline uint64_t ssk_mix(uint64_t x) {
    x += SSK_GOLDEN;
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
    return x ^ (x >> 31);
}

/* Uniform in the open interval (0, 1) from the top 53 bits of a word. */
static inline double ssk_unif53(uint64_t w) { return ((double)(int64_t)(w >> 11) + 0.5) * 0x1p-53; }  /* signed: one cvtsi2sd */

/* Ziggurat tables: ssk_zx[i] is the right edge of layer i (ssk_zx[0] the width of the base strip
 * v / f(r), ssk_zx[128] = 0), ssk_zf[i] = exp(-ssk_zx[i]^2 / 2). */
static double ssk_zx[129], ssk_zf[129];

static void ssk_build_tables(void) {
    const double r = SSK_ZIG_R;
    const double fr = exp(-0.5 * r * r);
    const double v = r * fr + sqrt(SSK_PI / 2.0) * erfc(r / sqrt(2.0));
    ssk_zx[0] = v / fr;
    ssk_zx[1] = r;
    for (int i = 2; i < 128; i++) ssk_zx[i] = sqrt(-2.0 * log(v / ssk_zx[i - 1] + exp(-0.5 * ssk_zx[i - 1] * ssk_zx[i - 1])));
    ssk_zx[128] = 0.0;
    for (int i = 0; i < 129; i++) ssk_zf[i] = exp(-0.5 * ssk_zx[i] * ssk_zx[i]);
    ssk_zf[0] = fr;  /* the base strip's top is f(r) */
}

/* Draw source of one random event: see simkernel_impl.h. */
typedef struct { uint64_t w0; uint64_t j; } src_t;
/* A pixel's four cycle budgets from cycle c0 on, drawn together, and (static drive a > 0) the
 * substeps each needs from zero charge. */
#ifndef SSK_BLOCK
#define SSK_BLOCK 64  /* most budgets drawn at once (a multiple of 4; measured: 4 -> 64 saved 20 % at camera shape) */
#endif
typedef struct { double v[SSK_BLOCK]; double kd[SSK_BLOCK]; int64_t c0; int n; double a; } bcache_t;

static inline int64_t ssk_now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static pthread_once_t ssk_once = PTHREAD_ONCE_INIT;

#define KATTR
#define KSUF(x) x##_scalar
#include "simkernel_impl.h"
#undef KATTR
#undef KSUF

#if (defined(__x86_64__) || defined(__i386__)) && (defined(__GNUC__) || defined(__clang__))
#define SSK_HAVE_AVX2_BUILD 1
#define KATTR __attribute__((target("avx2")))
#define KSUF(x) x##_avx2
#define SSK_AVX2_INSTANCE 1

/* splitmix64 on four lanes: AVX2 has no 64-bit multiply, so x * C = lo*lo + (hi*lo + lo*hi) << 32 */
static inline KATTR __m256i ssk_mul64c(__m256i a, uint64_t b) {
    __m256i bl = _mm256_set1_epi64x((long long)b), bh = _mm256_set1_epi64x((long long)(b >> 32));
    __m256i lo = _mm256_mul_epu32(a, bl);
    __m256i cross = _mm256_add_epi64(_mm256_mul_epu32(_mm256_srli_epi64(a, 32), bl), _mm256_mul_epu32(a, bh));
    return _mm256_add_epi64(lo, _mm256_slli_epi64(cross, 32));
}

static inline KATTR __m256i ssk_mix4(__m256i x) {
    x = _mm256_add_epi64(x, _mm256_set1_epi64x((long long)SSK_GOLDEN));
    x = ssk_mul64c(_mm256_xor_si256(x, _mm256_srli_epi64(x, 30)), 0xBF58476D1CE4E5B9ULL);
    x = ssk_mul64c(_mm256_xor_si256(x, _mm256_srli_epi64(x, 27)), 0x94D049BB133111EBULL);
    return _mm256_xor_si256(x, _mm256_srli_epi64(x, 31));
}

/* integers below 2^52 to double, exactly: 2^52 + n has n as its mantissa */
static inline KATTR __m256d ssk_u52_to_pd(__m256i n) {
    const __m256d two52 = _mm256_set1_pd(0x1p52);
    return _mm256_sub_pd(_mm256_castsi256_pd(_mm256_or_si256(n, _mm256_castpd_si256(two52))), two52);
}

/* ssk_unif53 on four lanes, the same bits: w >> 11 (< 2^53) to double exactly in two halves,
 * then the same + 0.5 and * 2^-53 */
static inline KATTR __m256d ssk_unif53_4(__m256i w) {
    const __m256i x = _mm256_srli_epi64(w, 11);
    const __m256d hi = _mm256_mul_pd(ssk_u52_to_pd(_mm256_srli_epi64(x, 32)), _mm256_set1_pd(0x1p32));
    const __m256d lo = ssk_u52_to_pd(_mm256_and_si256(x, _mm256_set1_epi64x(0xFFFFFFFFLL)));
    return _mm256_mul_pd(_mm256_add_pd(_mm256_add_pd(hi, lo), _mm256_set1_pd(0.5)), _mm256_set1_pd(0x1p-53));
}

#include "simkernel_impl.h"
#undef KATTR
#undef KSUF
#undef SSK_AVX2_INSTANCE
#else
#define SSK_HAVE_AVX2_BUILD 0
#endif

/* ---- dispatch ----------------------------------------------------------------------------- */

int ssk_cpu_has_avx2(void) {
#if SSK_HAVE_AVX2_BUILD
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx2") ? 1 : 0;
#else
    return 0;
#endif
}

typedef void (*item_fn)(const ssk_params *, int64_t, int64_t, int64_t, int64_t *);

/* isa: 0 best available, 1 scalar, 2 AVX2. Returns 1 or 2 (the one used), or -1. */
static int ssk_pick(int isa) {
    if (isa == 1) return 1;
    if (isa == 2) return ssk_cpu_has_avx2() ? 2 : -1;
    if (isa == 0) return ssk_cpu_has_avx2() ? 2 : 1;
    return -1;
}

static item_fn ssk_item_fn(int which) {
#if SSK_HAVE_AVX2_BUILD
    if (which == 2) return item_avx2;
#endif
    (void)which;
    return item_scalar;
}

typedef struct {
    const ssk_params *prm;
    item_fn fn;
    atomic_llong next;
    atomic_llong zero_ns, walk_ns;  /* summed over threads when prm->timing is set */
    int64_t n_items, n_tiles;
} ssk_job;

static void *ssk_worker(void *arg) {
    ssk_job *job = (ssk_job *)arg;
    int64_t acc[2] = {0, 0};
    int64_t *timed = job->prm->timing ? acc : NULL;
    for (;;) {
        long long it = atomic_fetch_add(&job->next, 1);
        if (it >= job->n_items) break;
        int64_t b = it / job->n_tiles, tile = it % job->n_tiles;
        int64_t p0 = tile * job->prm->tile;
        int64_t p1 = p0 + job->prm->tile;
        if (p1 > job->prm->P) p1 = job->prm->P;
        job->fn(job->prm, b, p0, p1, timed);
    }
    if (timed) {
        atomic_fetch_add(&job->zero_ns, acc[0]);
        atomic_fetch_add(&job->walk_ns, acc[1]);
    }
    return NULL;
}

/* Simulate prm->T frames. Returns the ISA used (1 scalar, 2 AVX2) or a negative error:
 * -1 the requested ISA is not available, -2 bad parameters, -3 threads could not start. */
static void ssk_set_gamma(ssk_params *prm) {
    double alpha = prm->photons < 1.0 ? 1.0 : prm->photons;
    prm->gamma_d = alpha - 1.0 / 3.0;
    prm->gamma_c = 1.0 / sqrt(9.0 * prm->gamma_d);
}

int ssk_run(ssk_params *prm, int nthreads, int isa) {
    const int64_t t_enter = prm->timing ? ssk_now_ns() : 0;
    pthread_once(&ssk_once, ssk_build_tables);
    ssk_set_gamma(prm);
    int which = ssk_pick(isa);
    if (which < 0) return -1;
    if (prm->B < 1 || prm->P < 1 || prm->T < 1 || prm->K < 1 || prm->tile < 64 || prm->tile % 64 != 0 ||
        prm->mode < 0 || prm->mode > 3)
        return -2;
    /* a one-shot call (no state arrays) must start the stream; dark-spike state goes with it */
    if ((!prm->S || !prm->q || !prm->cyc) && (prm->S || prm->q || prm->cyc || !prm->init))
        return -2;
    if (prm->n_dark > 0 && !prm->dnext != !prm->S)
        return -2;
    if (prm->lum && (!prm->u || (prm->mode != 0 && prm->mode != 2)))
        return -2;
    for (int64_t j = 0; j < prm->n_dark; j++)  /* the gap table is 1, 2, ... (dark_pixel relies on it) */
        if (prm->dark_k[j] != j + 1) return -2;
    ssk_job job;
    job.prm = prm;
    job.fn = ssk_item_fn(which);
    atomic_init(&job.next, 0);
    atomic_init(&job.zero_ns, 0);
    atomic_init(&job.walk_ns, 0);
    job.n_tiles = (prm->P + prm->tile - 1) / prm->tile;
    job.n_items = prm->B * job.n_tiles;
    if (nthreads > job.n_items) nthreads = (int)job.n_items;
    if (nthreads < 1) nthreads = 1;
    pthread_t th[256];
    if (nthreads > 256) nthreads = 256;
    int started = 0;
    for (int k = 1; k < nthreads; k++) {
        if (pthread_create(&th[started], NULL, ssk_worker, &job) != 0) break;
        started++;
    }
    const int64_t t_started = prm->timing ? ssk_now_ns() : 0;
    ssk_worker(&job);  /* the calling thread works too, then waits (blocking join) */
    const int64_t t_done = prm->timing ? ssk_now_ns() : 0;
    for (int k = 0; k < started; k++) pthread_join(th[k], NULL);
    if (prm->timing) {
        const int64_t t_exit = ssk_now_ns();
        prm->timing[0] = t_exit - t_enter;
        prm->timing[1] = t_started - t_enter;
        prm->timing[2] = atomic_load(&job.zero_ns);
        prm->timing[3] = atomic_load(&job.walk_ns);
        prm->timing[4] = t_exit - t_done;
    }
    return which;
}

/* Budgets of cycles c0 .. c0 + n - 1 of the cycle stream sc (tests, benchmarks). */
int ssk_budgets(ssk_params *prm, uint64_t sc, int64_t c0, int64_t n, double *out, int isa) {
    pthread_once(&ssk_once, ssk_build_tables);
    ssk_set_gamma(prm);
    int which = ssk_pick(isa);
    if (which < 0) return -1;
#if SSK_HAVE_AVX2_BUILD
    if (which == 2) { budgets_avx2(prm, sc, c0, n, out); return which; }
#endif
    budgets_scalar(prm, sc, c0, n, out);
    return which;
}

/* Ziggurat normals of events 0 .. n - 1 of stream s (tests). */
int ssk_normals(uint64_t stream, int64_t n, double *out, int isa) {
    pthread_once(&ssk_once, ssk_build_tables);
    int which = ssk_pick(isa);
    if (which < 0) return -1;
#if SSK_HAVE_AVX2_BUILD
    if (which == 2) { normals_avx2(stream, n, out); return which; }
#endif
    normals_scalar(stream, n, out);
    return which;
}

/* The ziggurat tables (tests compare them with the pure-Python reference). */
void ssk_zig_tables(double *zx, double *zf) {
    pthread_once(&ssk_once, ssk_build_tables);
    memcpy(zx, ssk_zx, sizeof ssk_zx);
    memcpy(zf, ssk_zf, sizeof ssk_zf);
}

/* splitmix64 output of x, exported so the Python side checks it computes the same words. */
uint64_t ssk_splitmix64(uint64_t x) { return ssk_mix(x); }
