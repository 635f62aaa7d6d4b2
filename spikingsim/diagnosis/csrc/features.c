/* Per-pixel ISI features of a spike window, for spikingsim/diagnosis/statistics.py pixel_features.
 *
 * A plain C11 library (no Python C-API) loaded with ctypes. It computes exactly what the numpy
 * reference in statistics.py (_sums_numpy) computes, with the same floating-point operations in
 * the same order -- a pixel's ISIs are summed in time order (integers: the sums of ISI, ISI^2 and
 * ISI^3 are exact), q_j = s_j * (1 / m)^j, built with -ffp-contract=off -- so both give identical
 * bits. Where the reference gathers every spike's (pixel, frame), this walks the window frame by
 * frame over blocks of BLOCK pixels whose state stays in L1, branch-free so that the compiler
 * vectorises it (an AVX2 clone is chosen at load time on CPUs that have it; adding 0.0 for a
 * frame without an ISI leaves a sum's bits unchanged). Two passes: the second counts the ISIs
 * shorter than half the pixel's mean ISI m = s1 / k, which the first gives. Windows of up to
 * I32_MAX_FRAMES frames (every diagnosis window) run both passes in 32-bit integer lanes, eight
 * pixels a step: the sums are whole numbers below 2^31 there, the same numbers the doubles hold
 * (2.0x faster on a 400-frame 160 x 240 window). Workers (pthreads, blocking joins: nothing
 * spins) take contiguous ranges of blocks.
 *
 * ssf_interval_moments: per-pixel sums of the m-cycle intervals for statistics.py interval_skew
 * (whole frames, exact). ssf_masked_counts: frame-wise spike counts over a mask.
 */
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define BLOCK 512  /* pixels per block (a multiple of 4): 7 state arrays of 4 KiB stay in L1 */

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define SSF_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define SSF_CLONES
#endif

/* Four pixels per step with GCC/clang vector extensions (AVX2 ymm, or SSE2 pairs). A comparison
 * gives lanes of all ones / all zeros; AND with a double's bits keeps it or gives +0.0. */
typedef double v4d __attribute__((vector_size(32)));
typedef int64_t v4l __attribute__((vector_size(32)));
typedef uint8_t v4b __attribute__((vector_size(4)));

static inline v4d ssf_load(const double *x) { v4d v; memcpy(&v, x, sizeof v); return v; }
static inline void ssf_store(double *x, v4d v) { memcpy(x, &v, sizeof v); }
static inline v4l ssf_spikes(const uint8_t *row) {  /* all-ones lanes where the byte is nonzero */
    v4b b;
    memcpy(&b, row, sizeof b);
    return __builtin_convertvector(b != 0, v4l);
}
static inline v4d ssf_keep(v4l mask, v4d x) { return (v4d)((v4l)x & mask); }
static inline v4d ssf_select(v4l mask, v4d a, v4d b) { return (v4d)(((v4l)a & mask) | ((v4l)b & ~mask)); }

/* Frames per sweep over a block's state: each 4-pixel state is loaded once, updated by FRAMES
 * frames in registers (the same operations in the same order as one frame at a time) and stored
 * once -- loads and stores of the state were most of the walk's work. */
#define FRAMES 4

/* Pass 1 over one block of np pixels (np % 4 == 0): n, k, s1, s2, s3 (sums of ISI^1,2,3: whole
 * frames, exact below 2^53), and first / last spike (frames as doubles, exact; -1 if none). */
SSF_CLONES
static void ssf_pass1(const uint8_t *win, int64_t T, int64_t np, int64_t t_stride, double *n, double *k,
                      double *s1, double *s2, double *s3, double *first, double *last) {
    const v4d one = {1.0, 1.0, 1.0, 1.0}, zero = {0.0, 0.0, 0.0, 0.0};
    for (int64_t p = 0; p < np; ++p) {
        n[p] = k[p] = s1[p] = s2[p] = s3[p] = 0.0;
        first[p] = last[p] = -1.0;
    }
    for (int64_t t0 = 0; t0 < T; t0 += FRAMES) {
        const int64_t nf = T - t0 < FRAMES ? T - t0 : FRAMES;
        for (int64_t p = 0; p < np; p += 4) {
            v4d vk = ssf_load(k + p), vs1 = ssf_load(s1 + p), vs2 = ssf_load(s2 + p), vs3 = ssf_load(s3 + p);
            v4d vn = ssf_load(n + p), vf = ssf_load(first + p), l = ssf_load(last + p);
            for (int64_t f = 0; f < nf; ++f) {
                const int64_t t = t0 + f;
                const v4d td = {(double)t, (double)t, (double)t, (double)t};
                const v4l spike = ssf_spikes(win + t * t_stride + p);
                const v4l seen = l >= zero;
                const v4l interval = spike & seen;
                const v4d isi = td - l, isi2 = isi * isi;
                vk = vk + ssf_keep(interval, one);
                vs1 = vs1 + ssf_keep(interval, isi);
                vs2 = vs2 + ssf_keep(interval, isi2);
                vs3 = vs3 + ssf_keep(interval, isi2 * isi);
                vn = vn + ssf_keep(spike, one);
                vf = ssf_select(spike & ~seen, td, vf);
                l = ssf_select(spike, td, l);
            }
            ssf_store(k + p, vk);
            ssf_store(s1 + p, vs1);
            ssf_store(s2 + p, vs2);
            ssf_store(s3 + p, vs3);
            ssf_store(n + p, vn);
            ssf_store(first + p, vf);
            ssf_store(last + p, l);
        }
    }
}

/* Pass 2 over one block: the ISIs shorter than 0.5 m, m = s1 / k (NaN where k = 0: such a pixel
 * never has an interval, and AND with a zero mask gives +0.0). */
SSF_CLONES
static void ssf_pass2(const uint8_t *win, int64_t T, int64_t np, int64_t t_stride, const double *m,
                      double *prev, double *shrt) {
    const v4d one = {1.0, 1.0, 1.0, 1.0}, zero = {0.0, 0.0, 0.0, 0.0}, half = {0.5, 0.5, 0.5, 0.5};
    for (int64_t p = 0; p < np; ++p) {
        shrt[p] = 0.0;
        prev[p] = -1.0;
    }
    for (int64_t t0 = 0; t0 < T; t0 += FRAMES) {
        const int64_t nf = T - t0 < FRAMES ? T - t0 : FRAMES;
        for (int64_t p = 0; p < np; p += 4) {
            const v4d hm = half * ssf_load(m + p);
            v4d vsh = ssf_load(shrt + p), l = ssf_load(prev + p);
            for (int64_t f = 0; f < nf; ++f) {
                const int64_t t = t0 + f;
                const v4d td = {(double)t, (double)t, (double)t, (double)t};
                const v4l spike = ssf_spikes(win + t * t_stride + p);
                const v4l interval = spike & (l >= zero);
                vsh = vsh + ssf_keep(interval & ((td - l) < hm), one);
                l = ssf_select(spike, td, l);
            }
            ssf_store(shrt + p, vsh);
            ssf_store(prev + p, l);
        }
    }
}

/* The same two passes in 32-bit integer lanes, eight pixels per step (twice the doubles' four):
 * every quantity is a whole number of frames, so the sums are the same numbers as the doubles'
 * and convert to them exactly -- as long as none exceeds 2^31: s3 <= (sum of a pixel's ISIs)^3
 * <= T^3, so this runs for windows of T <= I32_MAX_FRAMES frames (the doubles beyond). Pass 2's
 * test ISI < 0.5 m is 2 ISI < m, i.e. 2 ISI < ceil(m) for a whole ISI (thr = ceil(m), 0 where
 * the pixel has no interval). */
#define I32_MAX_FRAMES 1290  /* 1290^3 < 2^31 - 1 < 1291^3 */
typedef int32_t v8i __attribute__((vector_size(32)));
typedef int8_t v8c __attribute__((vector_size(8)));

static inline v8i ssf_ld8(const int32_t *x) { v8i v; memcpy(&v, x, sizeof v); return v; }
static inline void ssf_st8(int32_t *x, v8i v) { memcpy(x, &v, sizeof v); }
static inline v8i ssf_spikes8(const uint8_t *row) {  /* -1 lanes where the byte is nonzero, else 0 */
    v8c b;
    memcpy(&b, row, sizeof b);
    return __builtin_convertvector(b != 0, v8i);
}
static inline v8i ssf_sel8(v8i mask, v8i a, v8i b) { return (a & mask) | (b & ~mask); }

SSF_CLONES
static void ssf_pass1_i32(const uint8_t *win, int64_t T, int64_t np, int64_t t_stride, int32_t *n, int32_t *k,
                          int32_t *s1, int32_t *s2, int32_t *s3, int32_t *first, int32_t *last) {
    for (int64_t p = 0; p < np; ++p) {
        n[p] = k[p] = s1[p] = s2[p] = s3[p] = 0;
        first[p] = last[p] = -1;
    }
    const v8i zero = {0, 0, 0, 0, 0, 0, 0, 0};
    for (int64_t t0 = 0; t0 < T; t0 += FRAMES) {
        const int64_t nf = T - t0 < FRAMES ? T - t0 : FRAMES;
        for (int64_t p = 0; p < np; p += 8) {
            v8i vk = ssf_ld8(k + p), vs1 = ssf_ld8(s1 + p), vs2 = ssf_ld8(s2 + p), vs3 = ssf_ld8(s3 + p);
            v8i vn = ssf_ld8(n + p), vf = ssf_ld8(first + p), l = ssf_ld8(last + p);
            for (int64_t f = 0; f < nf; ++f) {
                const int32_t t = (int32_t)(t0 + f);
                const v8i tv = {t, t, t, t, t, t, t, t};
                const v8i spike = ssf_spikes8(win + (t0 + f) * t_stride + p);
                const v8i seen = l >= zero;
                const v8i interval = spike & seen;
                const v8i isi = tv - l, isi2 = isi * isi;  /* isi <= T: isi^3 <= T^3 < 2^31 */
                vk -= interval;  /* interval lanes are -1 */
                vs1 += isi & interval;
                vs2 += isi2 & interval;
                vs3 += (isi2 * isi) & interval;
                vn -= spike;
                vf = ssf_sel8(spike & ~seen, tv, vf);
                l = ssf_sel8(spike, tv, l);
            }
            ssf_st8(k + p, vk);
            ssf_st8(s1 + p, vs1);
            ssf_st8(s2 + p, vs2);
            ssf_st8(s3 + p, vs3);
            ssf_st8(n + p, vn);
            ssf_st8(first + p, vf);
            ssf_st8(last + p, l);
        }
    }
}

SSF_CLONES
static void ssf_pass2_i32(const uint8_t *win, int64_t T, int64_t np, int64_t t_stride, const int32_t *thr,
                          int32_t *prev, int32_t *shrt) {
    for (int64_t p = 0; p < np; ++p) {
        shrt[p] = 0;
        prev[p] = -1;
    }
    const v8i zero = {0, 0, 0, 0, 0, 0, 0, 0};
    for (int64_t t0 = 0; t0 < T; t0 += FRAMES) {
        const int64_t nf = T - t0 < FRAMES ? T - t0 : FRAMES;
        for (int64_t p = 0; p < np; p += 8) {
            const v8i th = ssf_ld8(thr + p);
            v8i vsh = ssf_ld8(shrt + p), l = ssf_ld8(prev + p);
            for (int64_t f = 0; f < nf; ++f) {
                const int32_t t = (int32_t)(t0 + f);
                const v8i tv = {t, t, t, t, t, t, t, t};
                const v8i spike = ssf_spikes8(win + (t0 + f) * t_stride + p);
                const v8i isi = tv - l;
                vsh -= spike & (l >= zero) & ((isi + isi) < th);
                l = ssf_sel8(spike, tv, l);
            }
            ssf_st8(shrt + p, vsh);
            ssf_st8(prev + p, l);
        }
    }
}

typedef struct {
    const uint8_t *win;
    int64_t T, P, t_stride, b0, b1;  /* this worker's blocks [b0, b1) */
    double *dst[8];                   /* n, k, s1, s2, shrt, q1, q2, q3 */
    int64_t *first, *last;
    int rc;
} ssf_job;

/* The blocks [b0, b1) of one job, each a whole number of 8-pixel steps (the last block of the
 * window, if its width is not, runs on a zero-padded copy of its columns). */
static void *ssf_work(void *arg) {
    ssf_job *j = arg;
    const int64_t T = j->T, P = j->P;
    const int whole = T <= I32_MAX_FRAMES;  /* the 32-bit integer passes */
    double *st = malloc(13 * BLOCK * sizeof(double));  /* 10 outputs + s3 + m + prev */
    int32_t *it = malloc(10 * BLOCK * sizeof(int32_t));  /* their integer state */
    uint8_t *pad = NULL;
    if (!st || !it) {
        free(st);
        free(it);
        j->rc = -1;
        return NULL;
    }
    double *out[10];
    for (int i = 0; i < 10; ++i) out[i] = st + i * BLOCK;
    double *s3 = st + 10 * BLOCK, *m = st + 11 * BLOCK, *prev = st + 12 * BLOCK;
    /* integer n, k, s1, s2, s3, first, last, then prev, shrt, thr */
    int32_t *iv[10];
    for (int i = 0; i < 10; ++i) iv[i] = it + i * BLOCK;
    for (int64_t blk = j->b0; blk < j->b1; ++blk) {
        const int64_t p0 = blk * BLOCK, np = P - p0 < BLOCK ? P - p0 : BLOCK;
        const uint8_t *w = j->win + p0;
        int64_t stride = j->t_stride, np8 = np;
        if (np % 8) {
            np8 = (np + 7) / 8 * 8;
            pad = calloc((size_t)(T > 0 ? T : 1) * (size_t)np8, 1);
            if (!pad) {
                j->rc = -1;
                break;
            }
            for (int64_t t = 0; t < T; ++t) memcpy(pad + t * np8, j->win + t * j->t_stride + p0, (size_t)np);
            w = pad;
            stride = np8;
        }
        if (whole) {
            ssf_pass1_i32(w, T, np8, stride, iv[0], iv[1], iv[2], iv[3], iv[4], iv[5], iv[6]);
            for (int64_t p = 0; p < np8; ++p) {  /* exact: whole numbers below 2^31 */
                out[0][p] = (double)iv[0][p];
                out[1][p] = (double)iv[1][p];
                out[2][p] = (double)iv[2][p];
                out[3][p] = (double)iv[3][p];
                s3[p] = (double)iv[4][p];
                out[8][p] = (double)iv[5][p];
                out[9][p] = (double)iv[6][p];
            }
        } else {
            ssf_pass1(w, T, np8, stride, out[0], out[1], out[2], out[3], s3, out[8], out[9]);
        }
        for (int64_t p = 0; p < np8; ++p) {  /* q_j = s_j * (1 / m)^j, the sums of (ISI / m)^j */
            m[p] = out[2][p] / out[1][p];
            const double im = 1.0 / m[p];
            out[5][p] = out[2][p] * im;
            out[6][p] = out[3][p] * (im * im);
            out[7][p] = s3[p] * (im * im * im);
        }
        if (whole) {
            for (int64_t p = 0; p < np8; ++p) {  /* thr = ceil(m); m = s1 / k >= 1 */
                const int32_t fl = iv[1][p] > 0 ? (int32_t)m[p] : 0;
                iv[9][p] = iv[1][p] > 0 ? fl + ((double)fl < m[p]) : 0;
            }
            ssf_pass2_i32(w, T, np8, stride, iv[9], iv[7], iv[8]);
            for (int64_t p = 0; p < np8; ++p) out[4][p] = (double)iv[8][p];
        } else {
            ssf_pass2(w, T, np8, stride, m, prev, out[4]);
        }
        for (int i = 0; i < 8; ++i) memcpy(j->dst[i] + p0, out[i], (size_t)np * sizeof(double));
        for (int64_t p = 0; p < np; ++p) {
            j->first[p0 + p] = (int64_t)out[8][p];
            j->last[p0 + p] = (int64_t)out[9][p];
        }
        free(pad);
        pad = NULL;
    }
    free(st);
    free(it);
    free(pad);
    return NULL;
}

/* win: frame t of the window is win + t * t_stride, P bytes (nonzero = spike), T frames.
 * Outputs, [P] each: n (spikes), k (ISIs), s1, s2 (sums of ISI and ISI^2, frames), shrt (ISIs
 * < 0.5 m), q1, q2, q3 (sums of (ISI / m)^1,2,3), first, last (frame of the pixel's first and last
 * spike, -1 if none). threads: workers over contiguous ranges of pixel blocks (each pixel is
 * computed by one worker alone, so the result does not depend on it). Returns 0, or -1 when
 * memory or a thread cannot be had. */
int ssf_pixel_features(const uint8_t *win, int64_t T, int64_t P, int64_t t_stride,
                       double *n, double *k, double *s1, double *s2, double *shrt,
                       double *q1, double *q2, double *q3, int64_t *first, int64_t *last, int threads) {
    enum { MAX_THREADS = 64 };
    const int64_t blocks = (P + BLOCK - 1) / BLOCK;
    int nt = threads < 1 ? 1 : (threads > MAX_THREADS ? MAX_THREADS : threads);
    if (nt > blocks) nt = blocks > 0 ? (int)blocks : 1;
    ssf_job jobs[MAX_THREADS];
    pthread_t tid[MAX_THREADS];
    int started[MAX_THREADS] = {0};
    for (int i = 0; i < nt; ++i) {
        jobs[i] = (ssf_job){win, T, P, t_stride, blocks * i / nt, blocks * (i + 1) / nt,
                            {n, k, s1, s2, shrt, q1, q2, q3}, first, last, 0};
    }
    for (int i = 1; i < nt; ++i) started[i] = pthread_create(&tid[i], NULL, ssf_work, &jobs[i]) == 0;
    ssf_work(&jobs[0]);
    int rc = jobs[0].rc;
    for (int i = 1; i < nt; ++i) {
        if (started[i]) {
            pthread_join(tid[i], NULL);
            rc |= jobs[i].rc;
        } else {
            ssf_work(&jobs[i]);  /* no thread to be had: this one does it */
            rc |= jobs[i].rc;
        }
    }
    return rc ? -1 : 0;
}

/* Frame-wise spike count over the pixels of a mask: out[t] = #{p : win[t][p] != 0 and mask[p]}
 * (mask: P bytes, 0 or 1). Integer counts: exact in any order. */
SSF_CLONES
void ssf_masked_counts(const uint8_t *win, int64_t T, int64_t P, int64_t t_stride, const uint8_t *mask,
                       int64_t *out) {
    for (int64_t t = 0; t < T; ++t) {
        const uint8_t *row = win + t * t_stride;
        int64_t c = 0;
        for (int64_t p0 = 0; p0 < P; p0 += 65535) {  /* 16-bit partial sums: 16 lanes per AVX2 add */
            const int64_t p1 = P - p0 < 65535 ? P : p0 + 65535;
            uint16_t c16 = 0;
            for (int64_t p = p0; p < p1; ++p) c16 += (uint16_t)((row[p] != 0) & mask[p]);
            c += c16;
        }
        out[t] = c;
    }
}

/* Per-pixel sums of statistics.py interval_skew: for each pixel p with lag m = lag[p] > 0, its
 * m-cycle intervals D = t_{k+m} - t_k (frames, overlapping): c (their number), S1, S2, S3 (sums of
 * D, D^2, D^3: whole frames, exact below 2^53 -- so any order gives the same bits as the numpy
 * reference _interval_moments_numpy). One walk over the window in blocks of BLOCK pixels; each
 * pixel keeps its last 16 spike frames in a ring (max_lag <= 16). win as in ssf_pixel_features;
 * lag [P] (0: the pixel's spikes are not read); out [4, P] (c, S1, S2, S3), zeroed here.
 * Returns 0, or -1 for max_lag > 16 or when memory cannot be had. */
int ssf_interval_moments(const uint8_t *win, int64_t T, int64_t P, int64_t t_stride, const int64_t *lag,
                         int64_t max_lag, double *out) {
    enum { RING = 16 };
    if (max_lag > RING) return -1;
    int32_t *ring = malloc((size_t)BLOCK * RING * sizeof(int32_t));
    int64_t *n = malloc((size_t)BLOCK * sizeof(int64_t));
    uint64_t *read = malloc((size_t)(BLOCK / 8) * sizeof(uint64_t));  /* 0x80 in the bytes of lag > 0 */
    if (!ring || !n || !read) {
        free(ring);
        free(n);
        free(read);
        return -1;
    }
    double *c = out, *s1 = out + P, *s2 = out + 2 * P, *s3 = out + 3 * P;
    for (int64_t p = 0; p < 4 * P; ++p) out[p] = 0.0;
    for (int64_t p0 = 0; p0 < P; p0 += BLOCK) {
        const int64_t np = P - p0 < BLOCK ? P - p0 : BLOCK;
        for (int64_t j = 0; j < np; ++j) n[j] = 0;
        for (int64_t j0 = 0; j0 < np; j0 += 8) {
            uint64_t r = 0;
            for (int64_t i = 0; i < 8 && j0 + i < np; ++i) r |= (uint64_t)(lag[p0 + j0 + i] > 0) << (8 * i + 7);
            read[j0 / 8] = r;
        }
        for (int64_t t = 0; t < T; ++t) {
            const uint8_t *row = win + t * t_stride + p0;
            /* the frame's spikes of the pixels read (lag > 0) by a bit scan of 8-byte words (one bit
             * per nonzero byte), in pixel order: a branch per spike, not a mispredicted one per pixel */
            for (int64_t j0 = 0; j0 < np; j0 += 8) {
                uint64_t w = 0;
                memcpy(&w, row + j0, (size_t)(np - j0 < 8 ? np - j0 : 8));
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
                w = __builtin_bswap64(w);  /* byte j0 + i in bits 8i..8i+7, as on little-endian */
#endif
                w = (((w & 0x7f7f7f7f7f7f7f7fULL) + 0x7f7f7f7f7f7f7f7fULL) | w) & read[j0 / 8];
                while (w) {
                    const int64_t j = j0 + (__builtin_ctzll(w) >> 3);  /* byte i of the word: bits 8i..8i+7 */
                    w &= w - 1;
                    const int64_t m = lag[p0 + j];
                    int32_t *r = ring + j * RING;
                    if (n[j] >= m) {
                        const double d = (double)(t - r[(n[j] - m) & (RING - 1)]);
                        c[p0 + j] += 1.0;
                        s1[p0 + j] += d;
                        s2[p0 + j] += d * d;
                        s3[p0 + j] += d * d * d;
                    }
                    r[n[j] & (RING - 1)] = (int32_t)t;
                    n[j] += 1;
                }
            }
        }
    }
    free(ring);
    free(n);
    free(read);
    return 0;
}
