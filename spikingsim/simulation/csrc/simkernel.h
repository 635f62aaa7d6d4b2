/* Fused integrate-and-fire kernel of spikingsim: shared declarations.
 *
 * Plain C11 + pthreads; no Python or torch headers. Loaded with ctypes by spikingsim/kernel.py,
 * which documents the random stream (rng version 2) and the meaning of every field. The layout
 * of ssk_params must match kernel.py's ctypes Structure field for field (all 8-byte fields).
 */
#ifndef SPIKINGSIM_SIMKERNEL_H
#define SPIKINGSIM_SIMKERNEL_H

#include <stdint.h>

typedef struct {
    /* shapes: B samples of P pixels, T frames starting at absolute frame n0, K substeps/frame */
    int64_t B, P, T, n0, K;
    int64_t mode;        /* 0 IF static drive (event walk), 1 IF per-frame drive (frame loop),
                            2 Bernoulli static (geometric gaps), 3 Bernoulli per frame */
    int64_t packed;      /* 0: bool bytes [B, T, P]; 1: bit-packed [B, T, ceil(P/8)], LSB first */
    int64_t init;        /* 1: this call starts the stream: initialise the state */
    int64_t init_uniform;/* 1: V0 ~ U[0, theta) ("uniform-potential"); 0: V0 = 0 */
    int64_t first_frame; /* 1: frame 0 is in this call and its drive is U * first_frame_gain */
    int64_t redraw;      /* Bernoulli static: the drive changed, draw the next spike afresh */
    int64_t tile;        /* pixels per work item (multiple of 64) */
    double keep;         /* fraction of the over-threshold charge kept at a reset */
    double sigma;        /* threshold noise sigma (0: off) */
    double photons;      /* shot noise photons per spike N (0: off) */
    double first_frame_gain; /* drive at G = 1 of the released script's random first frame */
    double gamma_d, gamma_c; /* set by the kernel: shot noise without threshold noise has the
                                constant shape alpha = max(N, 1): d = alpha - 1/3, c = 1/sqrt(9d) */
    /* drive, spikes/frame (float32) */
    const float *u;      /* modes 0, 2: [B*P], already clamped to [0, 1] */
    const float *prev_u; /* mode 0, 1: the previous static drive [B*P] when it changed (else NULL) */
    const float *scale;  /* modes 1, 3: scale[b*scale_bs + t*scale_ts + p] */
    int64_t scale_bs, scale_ts;
    const float *offset; /* modes 1, 3: offset[b*offset_bs + p] */
    int64_t offset_bs;
    const float *factor; /* modes 1, 3: [T] per-frame illumination factor, or NULL */
    /* random streams */
    const int64_t *keys; /* [B] sample keys */
    uint64_t id_cycle, id_init, id_first, id_dark, id_dark_first, id_bern, id_bern_frame;
    /* dark spikes: n_dark table entries (0: effect absent) */
    int64_t n_dark, n_guide;
    const int64_t *dark_k;            /* [n_dark] gap in frames: dark_k[j] = j + 1 (checked) */
    const double *dark_cdf;           /* [n_dark] CDF of the gap */
    const double *dark_first_cdf;     /* [n_dark] CDF of the first-spike offset (frames) */
    const int32_t *dark_guide;        /* [n_guide] first index with cdf >= j / n_guide */
    const int32_t *dark_first_guide;  /* [n_guide] */
    /* per-pixel state [B*P]; all NULL for a one-shot call (init = 1 and no later call continues
       the stream: nothing is stored) */
    int64_t *S;          /* IF: the anchor, a substep boundary from which q is counted;
                            Bernoulli static: absolute frame of the next spike */
    double *q;           /* IF: charge from S to the next crossing (units of theta); NaN until
                            the pixel first has light (the initial charge is drawn then) */
    int64_t *cyc;        /* IF: cycles drawn so far; Bernoulli: gaps drawn so far */
    int64_t *dnext;      /* absolute frame of the next dark spike */
    int64_t *dcnt;       /* dark gaps drawn so far */
    /* output */
    uint8_t *out;
    /* optional (benchmarks), NULL: where the call's time went, ns: [0] ssk_run's wall time,
       [1] until every helper thread was started, [2] output zeroing and [3] pixel walks (with
       the drive from lum; both summed over work items, so over threads), [4] the calling
       thread's wait for the others */
    int64_t *timing;
    /* optional, modes 0, 2: the drive from luminance in the kernel (Eq. 6 with no scene or pixel
       effect): lum [B*P] (float32 in [0, 1]) and the drive at G = 1, drive_gain (spikes/frame,
       rounded to float32); each work item first writes u[i] = clamp(lum[i] * drive_gain, 0, 1)
       into u, a buffer of the caller's that then holds the drive (NULL: u is given) */
    const float *lum;
    double drive_gain;
} ssk_params;

#endif
