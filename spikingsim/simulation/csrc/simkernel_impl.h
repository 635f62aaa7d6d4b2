/* The kernel body, compiled twice by simkernel.c: once portable (KSUF(x) = x##_scalar) and once
 * with KATTR = __attribute__((target("avx2"))) (KSUF(x) = x##_avx2, SSK_AVX2_INSTANCE defined).
 * The AVX2 build adds an explicit four-lane path -- the budgets of four consecutive cycles of a
 * pixel and their substeps (budget_block, ssk_budget4) -- written with the scalar code's
 * operations in the scalar code's order; FP contraction is off
 * (-ffp-contract=off) and AVX2 has no FMA, so both builds give identical bits (tested).
 * Random-stream definitions: spikingsim/simulation/kernel.py (rng version 2).
 */

/* ---- random words ------------------------------------------------------------------------- */

/* (src_t, defined in simkernel.c.) Draw source of one random event (a cycle's budget, a normal for the tests): word 0 is the
 * event's counter word W = mix(stream + counter * GOLDEN); further words, used only by rejection
 * steps, are mix(W + j * GOLDEN), j = 1, 2, ... */

static inline KATTR uint64_t KSUF(src_next)(src_t *s) {
    uint64_t j = s->j++;
    return j == 0 ? s->w0 : ssk_mix(s->w0 + j * SSK_GOLDEN);
}

/* Standard normal by the ziggurat of Marsaglia & Tsang (2000), 128 layers, exact (up to the
 * 2^-32 resolution of the abscissa). Bits of each word: 0-6 layer, 7 sign, 8-39 abscissa
 * uniform; bits 40-63 are left for the caller (*wout is the word whose layer was accepted). */
static inline KATTR double KSUF(zig_normal)(src_t *s, uint64_t *wout) {
    for (;;) {
        uint64_t w = KSUF(src_next)(s);
        int i = (int)(w & 127u);
        int neg = (int)((w >> 7) & 1u);
        double x = ((double)(int64_t)((w >> 8) & 0xFFFFFFFFu) + 0.5) * 0x1p-32 * ssk_zx[i];
        if (x < ssk_zx[i + 1]) {
            *wout = w;
            return neg ? -x : x;
        }
        if (i == 0) {  /* tail beyond r (Marsaglia 1964) */
            double a, b;
            do {
                a = -log(ssk_unif53(KSUF(src_next)(s))) / SSK_ZIG_R;
                b = -log(ssk_unif53(KSUF(src_next)(s)));
            } while (b + b < a * a);
            *wout = w;
            return neg ? -(SSK_ZIG_R + a) : SSK_ZIG_R + a;
        }
        double y = ssk_zf[i] + ssk_unif53(KSUF(src_next)(s)) * (ssk_zf[i + 1] - ssk_zf[i]);
        if (y < exp(-0.5 * x * x)) {
            *wout = w;
            return neg ? -x : x;
        }
    }
}

/* Gamma(alpha, 1), alpha >= 1, by Marsaglia & Tsang (2000), exact. The acceptance uniform u has
 * its top 24 bits in bits 40-63 of the normal's word; more bits come from the next word only
 * when those 24 do not decide. Squeeze: with y = c z, the log-test's right side is
 * R = 3d sum_{k>=4} (-1)^(k+1) y^k / k >= -d y^4 (0.75 + 1.2 |y|) for |y| <= 1/2, and
 * ln u <= u - 1, so u <= 1 - d y^4 (0.75 + 1.2 |y|) accepts (for alpha = 187245 it decides all
 * but ~1e-7 of the draws; the textbook 1 - 0.0331 z^4 leaves ~10 % to the log test). */
static inline KATTR double KSUF(gamma_mt)(src_t *s, double d, double c) {
    /* d = alpha - 1/3, c = 1 / sqrt(9 d) */
    for (;;) {
        uint64_t w;
        double z = KSUF(zig_normal)(s, &w);
        double y = c * z;
        if (y <= -1.0) continue;
        double x = 1.0 + y, v = x * x * x;
        double uhi = (double)(int64_t)(w >> 40);
        double ay = fabs(y);
        if (ay <= 0.5) {
            double y2 = y * y;
            double sq = d * y2 * y2 * (0.75 + 1.2 * ay);
            if ((uhi + 1.0) * 0x1p-24 <= 1.0 - sq) return d * v;
        }
        double u = (uhi + ssk_unif53(KSUF(src_next)(s))) * 0x1p-24;
        if (log(u) < 0.5 * z * z + d - d * v + d * log(v)) return d * v;
    }
}

/* Charge budget (units of theta) of cycle c of the pixel whose cycle stream is sc: the cycle
 * effects in their stage order, threshold noise then shot noise. */
static inline KATTR double KSUF(budget)(const ssk_params *prm, uint64_t sc, int64_t c) {
    if (!(prm->sigma > 0.0) && !(prm->photons > 0.0)) return 1.0;
    src_t src = {ssk_mix(sc + (uint64_t)c * SSK_GOLDEN), 0};
    double level = 1.0;
    if (prm->sigma > 0.0) {
        uint64_t w;
        level = 1.0 + prm->sigma * KSUF(zig_normal)(&src, &w);
        if (level < 0.05) level = 0.05;
    }
    if (prm->photons > 0.0) {
        if (!(prm->sigma > 0.0))  /* constant shape: d and c computed once per call */
            return KSUF(gamma_mt)(&src, prm->gamma_d, prm->gamma_c) / prm->photons;
        double alpha = level * prm->photons;
        if (alpha < 1.0) alpha = 1.0;
        double d = alpha - 1.0 / 3.0;
        return KSUF(gamma_mt)(&src, d, 1.0 / sqrt(9.0 * d)) / prm->photons;
    }
    return level;
}

#ifdef SSK_AVX2_INSTANCE
/* zig_normal's first try on four words at once: the normal of each lane whose layer accepts at
 * once (*ok: all bits set), the same bits as zig_normal */
static inline KATTR __m256d ssk_zig4(__m256i w, __m256d *ok) {
    /* each lane's layer edges (ssk_zx[i], ssk_zx[i + 1]) as one 16-byte load, shuffled into the
     * two vectors: on these x86 cores a vgatherqpd pair took over half the draw's time */
    uint64_t wl[4];
    _mm256_storeu_si256((__m256i *)wl, w);
    const __m128d e0 = _mm_loadu_pd(ssk_zx + (wl[0] & 127u)), e1 = _mm_loadu_pd(ssk_zx + (wl[1] & 127u));
    const __m128d e2 = _mm_loadu_pd(ssk_zx + (wl[2] & 127u)), e3 = _mm_loadu_pd(ssk_zx + (wl[3] & 127u));
    const __m256d e02 = _mm256_insertf128_pd(_mm256_castpd128_pd256(e0), e2, 1);
    const __m256d e13 = _mm256_insertf128_pd(_mm256_castpd128_pd256(e1), e3, 1);
    __m256d xi = _mm256_unpacklo_pd(e02, e13), xi1 = _mm256_unpackhi_pd(e02, e13);
    __m256d u = ssk_u52_to_pd(_mm256_and_si256(_mm256_srli_epi64(w, 8), _mm256_set1_epi64x(0xFFFFFFFFLL)));
    __m256d x = _mm256_mul_pd(_mm256_mul_pd(_mm256_add_pd(u, _mm256_set1_pd(0.5)), _mm256_set1_pd(0x1p-32)), xi);
    *ok = _mm256_cmp_pd(x, xi1, _CMP_LT_OQ);
    __m256i sign = _mm256_and_si256(_mm256_slli_epi64(w, 56), _mm256_set1_epi64x((long long)0x8000000000000000ULL));
    return _mm256_xor_pd(x, _mm256_castsi256_pd(sign));
}

/* gamma_mt's first try, (d v) on four lanes from the normal z of word w and the shape's d and
 * c; *ok keeps the lanes the squeeze accepts */
static inline KATTR __m256d ssk_gamma4(__m256d z, __m256i w, __m256d d, __m256d c, __m256d *ok) {
    __m256d y = _mm256_mul_pd(c, z);
    __m256d x1 = _mm256_add_pd(_mm256_set1_pd(1.0), y);
    __m256d v = _mm256_mul_pd(_mm256_mul_pd(x1, x1), x1);
    __m256d uhi = ssk_u52_to_pd(_mm256_srli_epi64(w, 40));
    __m256d ay = _mm256_andnot_pd(_mm256_set1_pd(-0.0), y);
    __m256d y2 = _mm256_mul_pd(y, y);
    __m256d sq = _mm256_mul_pd(_mm256_mul_pd(_mm256_mul_pd(d, y2), y2),
                               _mm256_add_pd(_mm256_set1_pd(0.75), _mm256_mul_pd(_mm256_set1_pd(1.2), ay)));
    __m256d lhs = _mm256_mul_pd(_mm256_add_pd(uhi, _mm256_set1_pd(1.0)), _mm256_set1_pd(0x1p-24));
    *ok = _mm256_and_pd(*ok, _mm256_cmp_pd(ay, _mm256_set1_pd(0.5), _CMP_LE_OQ));  /* (|y| <= 1/2: y > -1) */
    *ok = _mm256_and_pd(*ok, _mm256_cmp_pd(lhs, _mm256_sub_pd(_mm256_set1_pd(1.0), sq), _CMP_LE_OQ));
    return _mm256_mul_pd(d, v);
}

/* The first-word path of budget() for the four consecutive cycles c0 .. c0 + 3 of the cycle
 * stream sc (shot noise, threshold noise or both), on four lanes -- the same operations in the
 * same order as budget(), so the same bits. The counter words are formed in registers (no
 * store-to-load round trip); with both effects the Gamma draw's normal comes from each lane's
 * second word mix(W + GOLDEN), as src_next gives it. Returns the lanes that need more words. */
static inline KATTR int ssk_budget4(const ssk_params *prm, uint64_t sc, int64_t c0, __m256d *res) {
    const __m256i st = _mm256_add_epi64(
        _mm256_set1_epi64x((long long)(sc + (uint64_t)c0 * SSK_GOLDEN)),
        _mm256_set_epi64x((long long)(3 * SSK_GOLDEN), (long long)(2 * SSK_GOLDEN), (long long)SSK_GOLDEN, 0));
    __m256i w = ssk_mix4(st);
    __m256d ok;
    __m256d z = ssk_zig4(w, &ok);
    const __m256d one = _mm256_set1_pd(1.0);
    if (!(prm->sigma > 0.0)) {  /* shot noise alone: Gamma(N) / N, d and c of the call */
        __m256d g = ssk_gamma4(z, w, _mm256_set1_pd(prm->gamma_d), _mm256_set1_pd(prm->gamma_c), &ok);
        *res = _mm256_div_pd(g, _mm256_set1_pd(prm->photons));
        return 15 & ~_mm256_movemask_pd(ok);
    }
    __m256d level = _mm256_add_pd(one, _mm256_mul_pd(_mm256_set1_pd(prm->sigma), z));
    const __m256d lo = _mm256_set1_pd(0.05);
    level = _mm256_blendv_pd(level, lo, _mm256_cmp_pd(level, lo, _CMP_LT_OQ));
    if (!(prm->photons > 0.0)) {  /* threshold noise alone */
        *res = level;
        return 15 & ~_mm256_movemask_pd(ok);
    }
    /* both: Gamma(level N) / N, its shape per lane */
    const __m256d N = _mm256_set1_pd(prm->photons);
    __m256d alpha = _mm256_mul_pd(level, N);
    alpha = _mm256_blendv_pd(alpha, one, _mm256_cmp_pd(alpha, one, _CMP_LT_OQ));
    __m256d d = _mm256_sub_pd(alpha, _mm256_set1_pd(1.0 / 3.0));
    __m256d c = _mm256_div_pd(one, _mm256_sqrt_pd(_mm256_mul_pd(_mm256_set1_pd(9.0), d)));
    __m256i w1 = ssk_mix4(_mm256_add_epi64(w, _mm256_set1_epi64x((long long)SSK_GOLDEN)));
    __m256d ok1;
    __m256d z1 = ssk_zig4(w1, &ok1);
    ok = _mm256_and_pd(ok, ok1);
    __m256d g = ssk_gamma4(z1, w1, d, c, &ok);
    *res = _mm256_div_pd(g, N);
    return 15 & ~_mm256_movemask_pd(ok);
}
#endif

/* Substeps from a fresh start to the crossing of charge q at drive a per substep, at least one. */
static inline KATTR double KSUF(substeps_to)(double q, double a) {
    double kd = ceil(q / a);
    return kd < 1.0 ? 1.0 : kd;
}

/* Budgets of the n cycles c0 .. c0 + n - 1 (n a multiple of 4) into bc (the walk draws a pixel's
 * cycles in order) and, for a static drive with reset to zero (a = bc->a > 0), bc->kd[j] =
 * substeps_to(budget, a): the substeps a cycle that starts from zero charge needs. The AVX2 build
 * evaluates the common first-word path (ssk_budget4) on four lanes at once and hands any lane
 * that needs more words to budget(). */
static inline KATTR void KSUF(budget_block)(const ssk_params *prm, uint64_t sc, int64_t c0, int n, bcache_t *bc) {
    const double a = bc->a;
    bc->c0 = c0;
    bc->n = n;
#ifdef SSK_AVX2_INSTANCE
    if (prm->photons > 0.0 || prm->sigma > 0.0) {
        for (int h = 0; h < n; h += 4) {
            __m256d L;
            int bad = ssk_budget4(prm, sc, c0 + h, &L);
            _mm256_storeu_pd(bc->v + h, L);
            if (a > 0.0) {
                __m256d kd = _mm256_round_pd(_mm256_div_pd(L, _mm256_set1_pd(a)), _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC);
                const __m256d one = _mm256_set1_pd(1.0);
                _mm256_storeu_pd(bc->kd + h, _mm256_blendv_pd(kd, one, _mm256_cmp_pd(kd, one, _CMP_LT_OQ)));
            }
            for (int j = h; bad; j++, bad >>= 1)
                if (bad & 1) {
                    bc->v[j] = KSUF(budget)(prm, sc, c0 + j);
                    if (a > 0.0) bc->kd[j] = KSUF(substeps_to)(bc->v[j], a);
                }
        }
        return;
    }
#endif
    for (int j = 0; j < n; j++) {
        bc->v[j] = KSUF(budget)(prm, sc, c0 + j);
        if (a > 0.0) bc->kd[j] = KSUF(substeps_to)(bc->v[j], a);
    }
}

/* The walk's budgets: cycle c from a block of four drawn together (bcache_t: simkernel.c).
 * Returns its index in bc. */
static inline KATTR int KSUF(cycle_slot)(const ssk_params *prm, uint64_t sc, bcache_t *bc, int64_t c) {
    uint64_t j = (uint64_t)(c - bc->c0);
    if (j >= (uint64_t)bc->n) {
        KSUF(budget_block)(prm, sc, c, 4, bc);
        j = 0;
    }
    return (int)j;
}

static inline KATTR double KSUF(next_budget)(const ssk_params *prm, uint64_t sc, bcache_t *bc, int64_t c) {
    if (!(prm->sigma > 0.0) && !(prm->photons > 0.0)) return 1.0;
    return bc->v[KSUF(cycle_slot)(prm, sc, bc, c)];
}

/* Cycle c's budget for a walk with about `left` more cycles to go in this call: from bc, refilled
 * from c with as many budgets as the walk is likely to use, up to SSK_BLOCK (a long block
 * amortises the refill, a short one wastes fewer draws at the end). The budgets are fixed by
 * their cycle counters, so the block sizes change nothing but the work. */
static inline KATTR double KSUF(walk_budget)(const ssk_params *prm, uint64_t sc, bcache_t *bc, int64_t c,
                                             double left) {
    uint64_t j = (uint64_t)(c - bc->c0);
    if (j >= (uint64_t)bc->n) {
        KSUF(budget_block)(prm, sc, c, left >= SSK_BLOCK ? SSK_BLOCK : (left > 0.0 ? 4 + 4 * (int)(left * 0.25) : 4), bc);
        j = 0;
    }
    return bc->v[j];
}

/* ---- output ------------------------------------------------------------------------------- */

/* Where pixel p of sample b writes its spikes: frame t is the byte col[t * stride], bit mask bit
 * (bool output: the pixel's own byte, bit 1; packed: its byte of the row, LSB first). */
typedef struct { uint8_t *col; int64_t stride; uint8_t bit, packed; } KSUF(sink_t);

static inline KATTR KSUF(sink_t) KSUF(sink)(const ssk_params *prm, int64_t b, int64_t p) {
    KSUF(sink_t) k;
    k.stride = prm->packed ? ((prm->P + 7) >> 3) : prm->P;
    k.col = prm->out + b * prm->T * k.stride + (prm->packed ? (p >> 3) : p);
    k.bit = prm->packed ? (uint8_t)(1u << (p & 7)) : 1u;
    k.packed = (uint8_t)(prm->packed != 0);
    return k;
}

/* (bool bytes are stored, not ORed: no load of a line that may not be cached) */
static inline KATTR void KSUF(put)(KSUF(sink_t) k, int64_t t) {
    if (k.packed) k.col[t * k.stride] |= k.bit;
    else k.col[t * k.stride] = 1;
}

static inline KATTR void KSUF(set_spike)(const ssk_params *prm, int64_t b, int64_t t, int64_t p) {
    KSUF(put)(KSUF(sink)(prm, b, p), t);
}

static KATTR void KSUF(zero_tile)(const ssk_params *prm, int64_t b, int64_t p0, int64_t p1) {
    int64_t rb = prm->packed ? ((prm->P + 7) >> 3) : prm->P;
    int64_t c0 = prm->packed ? (p0 >> 3) : p0;
    int64_t c1 = prm->packed ? ((p1 + 7) >> 3) : p1;
    for (int64_t t = 0; t < prm->T; t++)
        memset(prm->out + (b * prm->T + t) * rb + c0, 0, (size_t)(c1 - c0));
}

/* ---- dark spikes (N2, Eq. 8) -------------------------------------------------------------- */

static inline KATTR int64_t KSUF(table_index)(const double *cdf, const int32_t *guide, int64_t n,
                                              int64_t ng, double u) {
    /* first j with cdf[j] >= u (torch.searchsorted, left), clamped to n - 1 */
    int64_t j = guide[(int64_t)(u * (double)ng)];
    while (j < n - 1 && cdf[j] < u) j++;
    return j;
}

/* Pixel p's dark spikes in this call; base is the pixel's base word and, in the call that
 * starts the stream, u0 = unif53(mix(mix(base ^ id_dark_first))) the uniform of its first
 * spike's offset (ignored otherwise). */
static inline KATTR void KSUF(dark_pixel)(const ssk_params *prm, int64_t b, int64_t p, uint64_t base, double u0) {
    const int64_t i = b * prm->P + p, n0 = prm->n0, end = prm->n0 + prm->T;
    int64_t dn, dc;
    if (prm->init) {
        /* a one-shot call needs the first offset only when it is below T, i.e. (the offset is
         * the first j with cdf[j] >= u0, clamped to n_dark - 1) when cdf[T - 1] >= u0: most
         * pixels of a short call skip the search */
        if (!prm->dnext && prm->T < prm->n_dark && u0 > prm->dark_first_cdf[prm->T - 1]) return;
        dn = n0 + KSUF(table_index)(prm->dark_first_cdf, prm->dark_first_guide, prm->n_dark, prm->n_guide, u0);
        dc = 0;
    } else {
        dn = prm->dnext[i];
        dc = prm->dcnt[i];
    }
    if (dn < end) {
        const uint64_t sd = ssk_mix(base ^ prm->id_dark);  /* only pixels with a dark spike in this call */
        while (dn < end) {
            KSUF(set_spike)(prm, b, dn - n0, p);
            double u = ssk_unif53(ssk_mix(sd + (uint64_t)dc * SSK_GOLDEN));
            dc++;
            if (!prm->dnext) {
                /* one-shot (nothing stored): the gap, dark_k[j] = j + 1 for j the first index with
                 * cdf[j] >= u (clamped to n_dark - 1), ends inside the call iff j <= r - 2, i.e.
                 * iff cdf[r - 2] >= u: most gaps are longer than what is left, and then neither
                 * the search nor the next offset is needed */
                const int64_t r = end - dn;
                if (r <= 1 || (r - 2 < prm->n_dark - 1 && u > prm->dark_cdf[r - 2])) break;
            }
            dn += prm->dark_k[KSUF(table_index)(prm->dark_cdf, prm->dark_guide, prm->n_dark, prm->n_guide, u)];
        }
    }
    if (prm->dnext) {
        prm->dnext[i] = dn;
        prm->dcnt[i] = dc;
    }
}

/* The dark spikes (N2, Eq. 8) of pixels [p0, p1) of sample b, in a pass of their own after the
 * tile's walks (spikes are ORed into the output, so the order changes no bit). In the call that
 * starts the stream each pixel's first draw is four chained hashes, independent from pixel to
 * pixel: the AVX2 build hashes four pixels at a time, and a tight loop overlaps them in the core
 * (at the end of each pixel's walk they ran one pixel at a time: 30 -> 13 ns per pixel at MNIST
 * shape, measured with bench_engine's split). */
static KATTR void KSUF(dark_tile)(const ssk_params *prm, int64_t b, int64_t p0, int64_t p1) {
    const uint64_t key = (uint64_t)prm->keys[b];
    int64_t p = p0;
#ifdef SSK_AVX2_INSTANCE
    if (prm->init) {
        const __m256i vkey = _mm256_set1_epi64x((long long)key), vid = _mm256_set1_epi64x((long long)prm->id_dark_first);
        /* dark_pixel's skip, four lanes at once: only lanes whose first offset can fall in a
         * one-shot call (u0 <= cdf[T - 1]) go on, so the skipped pixels cost no branch each */
        const __m256d first_max = _mm256_set1_pd(!prm->dnext && prm->T < prm->n_dark ? prm->dark_first_cdf[prm->T - 1] : 2.0);
        for (; p + 4 <= p1; p += 4) {
            const __m256i vp = _mm256_add_epi64(_mm256_set1_epi64x((long long)p), _mm256_setr_epi64x(0, 1, 2, 3));
            const __m256i base = ssk_mix4(_mm256_xor_si256(vkey, ssk_mix4(vp)));
            const __m256d u0 = ssk_unif53_4(ssk_mix4(ssk_mix4(_mm256_xor_si256(base, vid))));
            int m = _mm256_movemask_pd(_mm256_cmp_pd(u0, first_max, _CMP_LE_OQ));
            if (!m) continue;
            uint64_t bs[4];
            double us[4];
            _mm256_storeu_si256((__m256i *)bs, base);
            _mm256_storeu_pd(us, u0);
            for (; m; m &= m - 1) {
                const int j = __builtin_ctz((unsigned)m);
                KSUF(dark_pixel)(prm, b, p + j, bs[j], us[j]);
            }
        }
    }
#endif
    for (; p < p1; p++) {
        const uint64_t base = ssk_mix(key ^ ssk_mix((uint64_t)p));
        KSUF(dark_pixel)(prm, b, p, base, prm->init ? ssk_unif53(ssk_mix(ssk_mix(base ^ prm->id_dark_first))) : 0.0);
    }
}

/* ---- integrate-and-fire ------------------------------------------------------------------- */

/* After a crossing kd substeps past the anchor, with the next cycle's budget L: move the state
 * (anchor, q) on. keep = 0 (reset to zero) restarts at the crossing; keep = 1 (subtract theta)
 * keeps the anchor and adds L to the charge counted from it (the carried excess is implicit, and
 * the only loop-carried dependency is one addition); otherwise the excess keep * (kd a - q)
 * carries over explicitly. */
static inline KATTR void KSUF(after_crossing)(double keep, double L, double kd, double a,
                                               double *q, int64_t *anchor) {
    if (keep == 0.0) {
        *anchor += (int64_t)kd;
        *q = L;
    } else if (keep == 1.0) {
        *q += L;
    } else {
        *anchor += (int64_t)kd;
        *q = L - keep * (kd * a - *q);
    }
}

/* One readout frame of drive a per substep, from a state anchored at the frame start: walks the
 * crossings inside the frame; returns 1 if any. Leaves q counted from the frame end. left: about
 * how many cycles the rest of the call takes (walk_budget). A frame whose charge q exceeds what
 * it brings, K a, by a relative 2^-48 has no crossing (then q / a rounds above K, so its ceiling
 * does too) and is passed without the division. */
static inline KATTR int KSUF(frame_step)(const ssk_params *prm, uint64_t sc, bcache_t *bc, double *q, int64_t *c,
                                         double a, double left) {
    const int64_t K = prm->K;
    const double Ka = (double)K * a;
    if (*q > Ka * (1.0 + 0x1p-48)) {
        *q -= Ka;
        return 0;
    }
    int fire = 0;
    int64_t anchor = 0;
    double qq = *q;
    if (a > 0.0) {
        const int noise = prm->sigma > 0.0 || prm->photons > 0.0;
        for (;;) {
            double kd = ceil(qq / a);
            if (kd < 1.0) kd = 1.0;
            if (kd > (double)(K - anchor)) break;
            fire = 1;
            double L = noise ? KSUF(walk_budget)(prm, sc, bc, *c, left) : 1.0;
            (*c)++;
            KSUF(after_crossing)(prm->keep, L, kd, a, &qq, &anchor);
        }
    }
    *q = qq - (double)(K - anchor) * a;
    return fire;
}

/* floor(r / K) for 0 <= r < 2^52 without an integer division (tens of cycles on x86): the
 * double estimate is off by at most one, and the correction makes it exact. */
static inline KATTR int64_t KSUF(frame_of)(int64_t r, int64_t K, double invK) {
    int64_t t = (int64_t)((double)r * invK);
    if (t * K > r) t--;
    else if ((t + 1) * K <= r) t++;
    return t;
}

/* An integrate-and-fire pixel's state at the start of the call: (anchor S, charge q, cycles c)
 * from the arrays, or fresh (the initial charge is drawn when the pixel first sees light); after a
 * drive change the charge is counted from this call's first frame at the old drive. */
static inline KATTR void KSUF(state_in)(const ssk_params *prm, int64_t i, int64_t *S, double *q, int64_t *c) {
    const int64_t off = prm->n0 * prm->K;
    if (prm->init) {
        *c = 0;
        *q = NAN;
        *S = off;
    } else {
        *S = prm->S[i];
        *q = prm->q[i];
        *c = prm->cyc[i];
    }
    if (prm->prev_u) {
        *q -= (double)(off - *S) * ((double)prm->prev_u[i] / (double)prm->K);
        *S = off;
    }
}

/* The pixel's state at the end of the call, for the next call; a one-shot call (S == NULL: no
 * call continues the stream) keeps none. */
static inline KATTR void KSUF(state_out)(const ssk_params *prm, int64_t i, int64_t S, double q, int64_t c) {
    if (prm->S) {
        prm->S[i] = S;
        prm->q[i] = q;
        prm->cyc[i] = c;
    }
}

#ifdef SSK_AVX2_INSTANCE
/* The crossings of the four increasing charges vq of a subtractive-reset walk, anchored at
 * rel (the anchor less the call's frame-0 substep), lim substeps left: kd = max(1, ceil(q / a))
 * per lane; the lanes with kd <= lim -- a prefix, since kd grows with q -- store their spikes.
 * Returns how many did. frame_of's floor(r / K) (r = rel - 1 + kd, an integer below 2^51) is
 * floor((r + 1/2) / K) in doubles: (r + 1/2) / K lies at least 1 / (2K) from an integer, and the
 * two roundings move it by less than 2^-51 r / K; the byte offset t * stride is exact (an
 * integer below 2^52, read off the mantissa of 2^52 + t * stride). vr0 = rel - 1/2, vinvK = 1/K. */
static inline KATTR int KSUF(crossings4)(KSUF(sink_t) out, __m256d vq, __m256d va, __m256d vlim, __m256d vr0,
                                         __m256d vinvK) {
    const __m256d one = _mm256_set1_pd(1.0), two52 = _mm256_set1_pd(0x1p52);
    __m256d k4 = _mm256_round_pd(_mm256_div_pd(vq, va), _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC);
    k4 = _mm256_blendv_pd(k4, one, _mm256_cmp_pd(k4, one, _CMP_LT_OQ));
    const int m = _mm256_movemask_pd(_mm256_cmp_pd(k4, vlim, _CMP_LE_OQ));
    const __m256d t = _mm256_round_pd(_mm256_mul_pd(_mm256_add_pd(vr0, k4), vinvK),
                                      _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC);
    int64_t at[4];
    _mm256_storeu_si256((__m256i *)at, _mm256_sub_epi64(
        _mm256_castpd_si256(_mm256_add_pd(_mm256_mul_pd(t, _mm256_set1_pd((double)out.stride)), two52)),
        _mm256_castpd_si256(two52)));
    const int n = __builtin_popcount((unsigned)m);
    for (int j = 0; j < n; j++) {
        if (out.packed) out.col[at[j]] |= out.bit;
        else out.col[at[j]] = 1;
    }
    return n;
}
#endif

/* The noise-free walk with subtractive reset (ifm): every budget is 1 and the anchor stays, so
 * crossing n of the call is at substep max(1, ceil(q_n / a)) past the anchor, with q_n the
 * charge after n additions of 1 -- the one-crossing walk's operations, but no crossing waits for
 * the one before, so they are taken four at a time. For q >= 4, q + k (k = 1 .. 4) equals k
 * successive additions of 1 (q + k crosses at most one binade, and below 2^52 integers are even
 * multiples of its spacing, so rounding q + k once = rounding it on the way), so lanes q .. q + 3
 * move on by 4 at once; below 4 the charges are added one by one. rel = anchor - the call's
 * frame-0 substep; lim = substeps left in the call. Same spikes, q and cycle count as the
 * one-crossing walk (tested). */
static inline KATTR void KSUF(walk_subtract)(KSUF(sink_t) out, int64_t rel, double lim, double a, int64_t K,
                                             double invK, double *qp, int64_t *cp) {
    double q = *qp;
    int64_t c = *cp;
#ifdef SSK_AVX2_INSTANCE
    const __m256d va = _mm256_set1_pd(a), vlim = _mm256_set1_pd(lim);
    const __m256d vr0 = _mm256_set1_pd((double)rel - 0.5), vinvK = _mm256_set1_pd(invK);
    double q1 = q + 1.0, q2 = q1 + 1.0;
    __m256d vq = _mm256_setr_pd(q, q1, q2, q2 + 1.0);
    for (;;) {
        const int n = KSUF(crossings4)(out, vq, va, vlim, vr0, vinvK);
        c += n;
        double qs[4];
        _mm256_storeu_pd(qs, vq);
        if (n < 4) {
            q = qs[n];
            break;
        }
        if (qs[0] >= 4.0) {
            vq = _mm256_add_pd(vq, _mm256_set1_pd(4.0));
        } else {
            q = qs[3] + 1.0, q1 = q + 1.0, q2 = q1 + 1.0;
            vq = _mm256_setr_pd(q, q1, q2, q2 + 1.0);
        }
    }
#else
    double kd = KSUF(substeps_to)(q, a);
    while (q < 4.0 && kd <= lim) {
        KSUF(put)(out, KSUF(frame_of)(rel + (int64_t)kd - 1, K, invK));
        c++;
        q += 1.0;
        kd = KSUF(substeps_to)(q, a);
    }
    if (kd <= lim) {
        double qv[4] = {q, q + 1.0, q + 2.0, q + 3.0}, kv[4];
        for (;;) {
            int n = 0;
            for (int j = 0; j < 4; j++) {
                kv[j] = KSUF(substeps_to)(qv[j], a);
                n += kv[j] <= lim;  /* kd grows with q: the firing lanes come first */
            }
            for (int j = 0; j < n; j++) KSUF(put)(out, KSUF(frame_of)(rel + (int64_t)kv[j] - 1, K, invK));
            c += n;
            if (n < 4) {
                q = qv[n];
                break;
            }
            for (int j = 0; j < 4; j++) qv[j] += 4.0;
        }
    }
#endif
    *qp = q;
    *cp = c;
}

/* The static-drive walk with subtractive reset and noisy budgets (threshold and/or shot noise):
 * the anchor stays, so crossing n of the call is at substep max(1, ceil(q_n / a)) past it, with
 * q_{n+1} = q_n + L_{c+n} -- if_pixel's one-crossing loop, whose only loop-carried dependency is
 * that addition. The AVX2 build adds up the charges of four crossings (the same additions in the
 * same order) and takes their divisions, tests and frames in one step, as walk_subtract does;
 * kd grows with q (every budget is > 0), so the crossings inside the call are a prefix of the
 * four. Same spikes, q and cycle count as the scalar loop (tested). */
static inline KATTR void KSUF(walk_subtract_noisy)(const ssk_params *prm, uint64_t sc, bcache_t *bc,
                                                   KSUF(sink_t) out, int64_t rel, double lim, double a,
                                                   int64_t K, double invK, double *qp, int64_t *cp) {
    double q = *qp;
    int64_t c = *cp;
    const double charge = lim * a;  /* the charge this call brings: about that many cycles */
#ifdef SSK_AVX2_INSTANCE
    (void)K;
    if (KSUF(substeps_to)(q, a) <= lim) {
        const __m256d va = _mm256_set1_pd(a), vlim = _mm256_set1_pd(lim);
        const __m256d vr0 = _mm256_set1_pd((double)rel - 0.5), vinvK = _mm256_set1_pd(invK);
        for (;;) {
            const double left = charge - q;
            const double q1 = q + KSUF(walk_budget)(prm, sc, bc, c, left);
            const double q2 = q1 + KSUF(walk_budget)(prm, sc, bc, c + 1, left);
            const double q3 = q2 + KSUF(walk_budget)(prm, sc, bc, c + 2, left);
            const int n = KSUF(crossings4)(out, _mm256_setr_pd(q, q1, q2, q3), va, vlim, vr0, vinvK);
            if (n < 4) {
                q = n == 0 ? q : n == 1 ? q1 : n == 2 ? q2 : q3;
                c += n;
                break;
            }
            q = q3 + KSUF(walk_budget)(prm, sc, bc, c + 3, left);
            c += 4;
        }
    }
#else
    double kd = KSUF(substeps_to)(q, a);
    while (kd <= lim) {
        KSUF(put)(out, KSUF(frame_of)(rel + (int64_t)kd - 1, K, invK));
        q += KSUF(walk_budget)(prm, sc, bc, c, charge - q);
        c++;
        kd = KSUF(substeps_to)(q, a);
    }
#endif
    *qp = q;
    *cp = c;
}

/* The initial cycle's charge, drawn the first time the pixel has a drive > 0: cycle 0's budget
 * L_0 and, for "uniform-potential", V0 ~ U[0, theta) as q = L_0 (1 - U). Its words are fixed by
 * the counters, so drawing it late changes nothing but the work spent on dark pixels. */
static inline KATTR double KSUF(initial_charge)(const ssk_params *prm, uint64_t base, uint64_t sc,
                                                bcache_t *bc, int64_t *c) {
    double L = KSUF(next_budget)(prm, sc, bc, (*c)++);
    return prm->init_uniform ? L * (1.0 - ssk_unif53(ssk_mix(ssk_mix(base ^ prm->id_init)))) : L;
}

/* if_pixel for a static drive with every budget 1 and subtractive reset (ifm), without its
 * budget cache and frame loops: the same steps in the same order. */
static KATTR void KSUF(ifm_pixel)(const ssk_params *prm, int64_t b, int64_t p) {
    const int64_t i = b * prm->P + p, K = prm->K, n0 = prm->n0, off = n0 * K, end = (n0 + prm->T) * K;
    const uint64_t base = ssk_mix((uint64_t)prm->keys[b] ^ ssk_mix((uint64_t)p));
    const double a = (double)prm->u[i] / (double)K;
    int64_t S, c;
    double q;
    KSUF(state_in)(prm, i, &S, &q, &c);
    if (a > 0.0) {  /* (a dark pixel here has dark spikes: its charge waits for light) */
        if (isnan(q)) {  /* initial_charge with budget 1 */
            c++;
            q = prm->init_uniform ? 1.0 * (1.0 - ssk_unif53(ssk_mix(ssk_mix(base ^ prm->id_init)))) : 1.0;
        }
        KSUF(walk_subtract)(KSUF(sink)(prm, b, p), S - off, (double)(end - S), a, K, 1.0 / (double)K, &q, &c);
    }
    KSUF(state_out)(prm, i, S, q, c);
}

static KATTR void KSUF(if_pixel)(const ssk_params *prm, int64_t b, int64_t p) {
    const int64_t i = b * prm->P + p, K = prm->K, n0 = prm->n0, T = prm->T;
    uint64_t base = ssk_mix((uint64_t)prm->keys[b] ^ ssk_mix((uint64_t)p));
    uint64_t sc = ssk_mix(base ^ prm->id_cycle);
    /* static drive: the budget blocks also give the substeps of a cycle from zero charge */
    const double a = prm->mode == 0 ? (double)prm->u[i] / (double)K : 0.0;
    bcache_t bc;  /* (the tables are filled before use) */
    bc.c0 = INT64_MIN / 2;
    bc.n = 0;
    bc.a = prm->keep == 0.0 ? a : 0.0;  /* (a cycle's substeps from zero charge: reset to zero only) */
    int64_t S, c;
    double q;
    KSUF(state_in)(prm, i, &S, &q, &c);
    int64_t t0 = 0;
    if (prm->first_frame) {  /* released script: G = U(0, 1) in frame 0 */
        double g = ssk_unif53(ssk_mix(ssk_mix(base ^ prm->id_first))) * prm->first_frame_gain;
        float uf = (float)(g < 1.0 ? g : 1.0);
        if (uf > 0.0f && isnan(q)) q = KSUF(initial_charge)(prm, base, sc, &bc, &c);
        if (KSUF(frame_step)(prm, sc, &bc, &q, &c, (double)uf / (double)K, 0.0)) KSUF(set_spike)(prm, b, 0, p);
        S += K;
        t0 = 1;
    }
    if (prm->mode == 0 && a > 0.0) {
        const int64_t end = (n0 + T) * K, off = n0 * K;
        const double invK = 1.0 / (double)K, keep = prm->keep;
        const KSUF(sink_t) out = KSUF(sink)(prm, b, p);
        if (isnan(q)) q = KSUF(initial_charge)(prm, base, sc, &bc, &c);
        double kd = KSUF(substeps_to)(q, a);
        const int noise = prm->sigma > 0.0 || prm->photons > 0.0;
        if (keep == 0.0 && noise) {
            /* reset to zero: each cycle's substeps depend on its budget alone, so they come with
             * the budgets, four at a time, and the walk only adds them up */
            while (kd <= (double)(end - S)) {
                KSUF(put)(out, KSUF(frame_of)(S + (int64_t)kd - 1 - off, K, invK));
                S += (int64_t)kd;
                uint64_t j = (uint64_t)(c - bc.c0);
                if (j >= (uint64_t)bc.n) {
                    /* as many budgets as this call is likely to use, up to SSK_BLOCK: a long
                     * block amortises the refill, a short one wastes fewer draws at the end */
                    const double left = (double)(end - S) * a;
                    KSUF(budget_block)(prm, sc, c, left >= SSK_BLOCK ? SSK_BLOCK : 4 + 4 * (int)(left * 0.25), &bc);
                    j = 0;
                }
                c++;
                q = bc.v[j];
                kd = bc.kd[j];
            }
        } else if (keep == 1.0 && !noise) {
            KSUF(walk_subtract)(out, S - off, (double)(end - S), a, K, invK, &q, &c);
        } else if (keep == 1.0) {
            KSUF(walk_subtract_noisy)(prm, sc, &bc, out, S - off, (double)(end - S), a, K, invK, &q, &c);
        } else {
            while (kd <= (double)(end - S)) {
                KSUF(put)(out, KSUF(frame_of)(S + (int64_t)kd - 1 - off, K, invK));
                double L = noise ? KSUF(walk_budget)(prm, sc, &bc, c, (double)(end - S) * a) : 1.0;
                c++;
                KSUF(after_crossing)(keep, L, kd, a, &q, &S);
                kd = KSUF(substeps_to)(q, a);
            }
        }
    } else if (prm->mode == 1) {
        const float *sp = prm->scale + b * prm->scale_bs + p;
        const float off = prm->offset[b * prm->offset_bs + p];
        for (int64_t t = t0; t < T; t++) {
            float s = sp[t * prm->scale_ts];
            if (prm->factor) s = s * prm->factor[t];
            float uu = s + off;
            uu = uu < 0.0f ? 0.0f : (uu > 1.0f ? 1.0f : uu);
            if (uu > 0.0f && isnan(q)) q = KSUF(initial_charge)(prm, base, sc, &bc, &c);
            if (KSUF(frame_step)(prm, sc, &bc, &q, &c, (double)uu / (double)K, (double)(T - t) * (double)uu))
                KSUF(set_spike)(prm, b, t, p);
        }
        S = (n0 + T) * K;
    }
    KSUF(state_out)(prm, i, S, q, c);
}

#ifdef SSK_AVX2_INSTANCE
/* The noise-free static-drive walks of pixels p .. p + 3 in four AVX2 lanes: per lane exactly
 * the operations of if_pixel's walk (the anchor S is held as an exact integer-valued double), so
 * the same crossings; spikes are stored lane by lane. With every budget 1 the lanes' steps are
 * alike, and four divisions in one instruction beat the one-pixel walk (12 % at camera shape,
 * measured for subtractive reset before walk_subtract took four crossings of one pixel at a time);
 * used for reset to zero and partial reset; with noisy budgets the one-pixel walk and its budget
 * blocks are faster. */
static KATTR void ssk_walk4(const ssk_params *prm, int64_t b, int64_t p) {
    const int64_t K = prm->K, n0 = prm->n0, T = prm->T, end = (n0 + T) * K;
    const double invK = 1.0 / (double)K;
    int64_t cs[4];
    double Sd[4], q[4], a[4];
    int mask = 0;
    for (int j = 0; j < 4; j++) {
        const int64_t i = b * prm->P + p + j;
        uint64_t base = ssk_mix((uint64_t)prm->keys[b] ^ ssk_mix((uint64_t)(p + j)));
        uint64_t sc = ssk_mix(base ^ prm->id_cycle);
        bcache_t bc;
        bc.c0 = INT64_MIN / 2;
        bc.n = 0;
        bc.a = 0.0;
        int64_t S, c;
        double qq;
        KSUF(state_in)(prm, i, &S, &qq, &c);
        const double aj = (double)prm->u[i] / (double)K;
        if (aj > 0.0) {
            if (isnan(qq)) qq = KSUF(initial_charge)(prm, base, sc, &bc, &c);
            mask |= 1 << j;
        }
        cs[j] = c;
        Sd[j] = (double)S;
        q[j] = qq;
        a[j] = aj > 0.0 ? aj : 1.0;  /* idle lanes divide by 1, never fire */
    }
    const __m256d va = _mm256_loadu_pd(a), vend = _mm256_set1_pd((double)end), one = _mm256_set1_pd(1.0);
    const __m256d keep = _mm256_set1_pd(prm->keep);
    __m256d vq = _mm256_loadu_pd(q), vS = _mm256_loadu_pd(Sd);
    const __m256i lane_bits = _mm256_set_epi64x(8, 4, 2, 1);
    while (mask) {
        __m256d kd = _mm256_round_pd(_mm256_div_pd(vq, va), _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC);
        kd = _mm256_blendv_pd(kd, one, _mm256_cmp_pd(kd, one, _CMP_LT_OQ));
        __m256d lanes = _mm256_castsi256_pd(_mm256_cmpeq_epi64(
            _mm256_and_si256(_mm256_set1_epi64x(mask), lane_bits), lane_bits));
        __m256d fire = _mm256_and_pd(lanes, _mm256_cmp_pd(kd, _mm256_sub_pd(vend, vS), _CMP_LE_OQ));
        int f = _mm256_movemask_pd(fire);
        if (!f) break;
        double kds[4], Ss[4], L[4] = {1.0, 1.0, 1.0, 1.0};
        _mm256_storeu_pd(kds, kd);
        _mm256_storeu_pd(Ss, vS);
        for (int j = 0; j < 4; j++)
            if (f >> j & 1)
                KSUF(set_spike)(prm, b, KSUF(frame_of)((int64_t)Ss[j] + (int64_t)kds[j] - 1 - n0 * K, K, invK), p + j);
        for (int j = 0; j < 4; j++) cs[j] += f >> j & 1;
        __m256d vL = _mm256_loadu_pd(L), nS, nq;
        if (prm->keep == 0.0) {
            nS = _mm256_add_pd(vS, kd);
            nq = vL;
        } else if (prm->keep == 1.0) {
            nS = vS;
            nq = _mm256_add_pd(vq, vL);
        } else {
            nS = _mm256_add_pd(vS, kd);
            nq = _mm256_sub_pd(vL, _mm256_mul_pd(keep, _mm256_sub_pd(_mm256_mul_pd(kd, va), vq)));
        }
        vS = _mm256_blendv_pd(vS, nS, fire);
        vq = _mm256_blendv_pd(vq, nq, fire);
        mask = f;
    }
    _mm256_storeu_pd(q, vq);
    _mm256_storeu_pd(Sd, vS);
    for (int j = 0; j < 4; j++) {
        const int64_t i = b * prm->P + p + j;
        KSUF(state_out)(prm, i, (int64_t)Sd[j], q[j], cs[j]);
    }
}
#endif

#ifdef SSK_AVX2_INSTANCE
/* Appends the lit pixels (u > 0) of [p, e) to lit / ul from entry n, without a branch on light
 * (every pixel is written, the count moves on only for a lit one); returns the new count. */
static inline KATTR int ssk_list_lit(const float *u, int64_t p, int64_t e, int64_t *lit, float *ul, int n) {
    for (; p < e; p++) {
        lit[n] = p;
        ul[n] = u[p];
        n += u[p] > 0.0f;
    }
    return n;
}

/* ifm_pixel for pixels [p0, p1) of sample b in a call that starts the stream (fresh state, no
 * earlier drive), set up four lit pixels at a time: the lit pixels (u > 0) of each block of 256
 * are listed first (eight dark pixels skipped at once, the others listed without a branch on
 * light), then each four listed pixels get their base words, initial
 * charges (initial_charge's L (1 - U) with L = 1) and drives per substep a = (double)u / K in
 * AVX2 lanes with the same bits (ssk_mix4, ssk_unif53_4, one IEEE division per lane), and then
 * each its walk_subtract. One pixel at a time, the set-up's four chained hashes ran one pixel
 * after the other and the branch on light mispredicted at every edge of a digit (at MNIST shape
 * about 40 ns per lit pixel against ~1.7 ns per crossing). Returns p1. */
static KATTR int64_t ssk_ifm_fresh(const ssk_params *prm, int64_t b, int64_t p0, int64_t p1) {
    const int64_t K = prm->K, off = prm->n0 * K, row = b * prm->P;
    const double lim = (double)(prm->T * K), invK = 1.0 / (double)K;
    const __m256i vkey = _mm256_set1_epi64x((long long)prm->keys[b]);
    const __m256i vid = _mm256_set1_epi64x((long long)prm->id_init);
    const __m256d one = _mm256_set1_pd(1.0), vK = _mm256_set1_pd((double)K);
    if (prm->S) {  /* every pixel's state as a dark pixel leaves it; the lit ones overwrite it */
        for (int64_t p = p0; p < p1; p++) {
            prm->S[row + p] = off;
            prm->q[row + p] = NAN;
            prm->cyc[row + p] = 0;
        }
    }
    int64_t lit[256 + 3];
    float ul[256 + 3];
    for (int64_t c0 = p0; c0 < p1; c0 += 256) {
        const int64_t c1 = c0 + 256 < p1 ? c0 + 256 : p1;
        int n = 0;
        int64_t p = c0;
        for (; p + 8 <= c1; p += 8) {  /* (eight dark pixels at once: most of a digit's frame) */
            const __m256 u8 = _mm256_loadu_ps(prm->u + row + p);
            if (_mm256_movemask_ps(_mm256_cmp_ps(u8, _mm256_setzero_ps(), _CMP_GT_OQ)))
                n = ssk_list_lit(prm->u + row, p, p + 8, lit, ul, n);
        }
        n = ssk_list_lit(prm->u + row, p, c1, lit, ul, n);
        if (!n) continue;
        for (int k = n; k < n + 3; k++) lit[k] = lit[n - 1], ul[k] = 1.0f;  /* padding lanes, not walked */
        for (int k = 0; k < n; k += 4) {
            const __m256i vp = _mm256_loadu_si256((const __m256i *)(lit + k));
            const __m256i base = ssk_mix4(_mm256_xor_si256(vkey, ssk_mix4(vp)));
            const __m256d q4 = prm->init_uniform
                ? _mm256_sub_pd(one, ssk_unif53_4(ssk_mix4(ssk_mix4(_mm256_xor_si256(base, vid))))) : one;
            const __m256d a4 = _mm256_div_pd(_mm256_cvtps_pd(_mm_loadu_ps(ul + k)), vK);
            double qs[4], as[4];
            _mm256_storeu_pd(qs, q4);
            _mm256_storeu_pd(as, a4);
            const int m = n - k < 4 ? n - k : 4;
            for (int j = 0; j < m; j++) {
                double q = qs[j];
                int64_t c = 1;
                KSUF(walk_subtract)(KSUF(sink)(prm, b, lit[k + j]), 0, lim, as[j], K, invK, &q, &c);
                KSUF(state_out)(prm, row + lit[k + j], off, q, c);
            }
        }
    }
    return p1;
}
#endif

/* ---- Bernoulli (PSS) ---------------------------------------------------------------------- */

/* Frames to the next spike of a Bernoulli(p) process, >= 1: Geometric(p) by inversion; lp =
 * log1p(-p), the pixel's constant (computed once per pixel, not per spike). */
static inline KATTR int64_t KSUF(geometric)(double U, double p, double lp) {
    if (!(p > 0.0)) return SSK_NEVER;
    if (p >= 1.0) return 1;
    double g = ceil(log(U) / lp);
    if (g < 1.0) g = 1.0;
    return g > 1e17 ? SSK_NEVER : (int64_t)g;
}

static KATTR void KSUF(bernoulli_pixel)(const ssk_params *prm, int64_t b, int64_t p) {
    const int64_t i = b * prm->P + p, n0 = prm->n0, T = prm->T;
    uint64_t base = ssk_mix((uint64_t)prm->keys[b] ^ ssk_mix((uint64_t)p));
    int64_t c = prm->init ? 0 : prm->cyc[i];
    if (prm->mode == 2) {
        uint64_t sb = ssk_mix(base ^ prm->id_bern);
        const double pr = (double)prm->u[i];
        const double lp = pr > 0.0 && pr < 1.0 ? log1p(-pr) : 0.0;
        int64_t nx;
        if (prm->init || prm->redraw) {
            nx = n0 - 1 + KSUF(geometric)(ssk_unif53(ssk_mix(sb + (uint64_t)c * SSK_GOLDEN)), pr, lp);
            c++;
        } else {
            nx = prm->S[i];
        }
        while (nx < n0 + T) {
            KSUF(set_spike)(prm, b, nx - n0, p);
            int64_t g = KSUF(geometric)(ssk_unif53(ssk_mix(sb + (uint64_t)c * SSK_GOLDEN)), pr, lp);
            c++;
            nx = g == SSK_NEVER ? SSK_NEVER : nx + g;
        }
        if (prm->S) prm->S[i] = nx;
    } else {
        uint64_t sf = ssk_mix(base ^ prm->id_bern_frame);
        const float *sp = prm->scale + b * prm->scale_bs + p;
        const float off = prm->offset[b * prm->offset_bs + p];
        for (int64_t t = 0; t < T; t++) {
            float s = sp[t * prm->scale_ts];
            if (prm->factor) s = s * prm->factor[t];
            float uu = s + off;
            uu = uu < 0.0f ? 0.0f : (uu > 1.0f ? 1.0f : uu);
            if (ssk_unif53(ssk_mix(sf + (uint64_t)(n0 + t) * SSK_GOLDEN)) < (double)uu)
                KSUF(set_spike)(prm, b, t, p);
        }
    }
    if (prm->cyc) prm->cyc[i] = c;
}

/* ---- one work item: sample b, pixels [p0, p1) --------------------------------------------- */

/* acc (NULL unless timed): ns spent zeroing [0] and walking [1], accumulated */
static KATTR void KSUF(item)(const ssk_params *prm, int64_t b, int64_t p0, int64_t p1, int64_t *acc) {
    int64_t t0 = acc ? ssk_now_ns() : 0;
    KSUF(zero_tile)(prm, b, p0, p1);
    int64_t t1 = acc ? ssk_now_ns() : 0;
    if (prm->lum) {  /* (ssk_run allows it in modes 0 and 2 only) */
        /* the drive of Eq. 6 (the torch ops lum * gain, then clamp_(0, 1): the same float32 bits) */
        const float g = (float)prm->drive_gain, *lum = prm->lum + b * prm->P;
        float *u = (float *)prm->u + b * prm->P;
        for (int64_t p = p0; p < p1; p++) {
            const float x = lum[p] * g;
            u[p] = x < 0.0f ? 0.0f : (x > 1.0f ? 1.0f : x);
        }
    }
    if (prm->mode <= 1) {
        int64_t p = p0;
        const int is_static = prm->mode == 0 && !prm->first_frame;
        const int noise_free = is_static && !(prm->sigma > 0.0) && !(prm->photons > 0.0);
#ifdef SSK_AVX2_INSTANCE
        /* (subtractive reset: ifm_pixel's walk_subtract, four crossings of one pixel at a time, is faster) */
        if (noise_free && prm->keep != 1.0)
            for (; p + 4 <= p1; p += 4) ssk_walk4(prm, b, p);
        /* (subtractive reset from a fresh state: the set-up of four lit pixels at once) */
        if (noise_free && prm->keep == 1.0 && prm->init && !prm->prev_u) p = ssk_ifm_fresh(prm, b, p0, p1);
#endif
        /* a static drive's dark pixel only carries its state (if_pixel's steps for a = 0,
         * without the pixel's words and walk set-up: most of MNIST); its dark spikes, if any,
         * come from dark_tile after the walks */
        const int dark_skip = is_static;
        for (; p < p1; p++) {
            const int64_t i = b * prm->P + p;
            if (dark_skip && !(prm->u[i] > 0.0f)) {
                if (!prm->S) continue;  /* one-shot call: no state to carry */
                int64_t S, c;
                double q;
                KSUF(state_in)(prm, i, &S, &q, &c);
                prm->S[i] = S;
                prm->q[i] = q;
                if (prm->init) prm->cyc[i] = c;  /* (else unchanged) */
                continue;
            }
            if (noise_free && prm->keep == 1.0) KSUF(ifm_pixel)(prm, b, p);
            else KSUF(if_pixel)(prm, b, p);
        }
    } else {
        for (int64_t p = p0; p < p1; p++) KSUF(bernoulli_pixel)(prm, b, p);
    }
    if (prm->n_dark > 0) KSUF(dark_tile)(prm, b, p0, p1);
    if (acc) {
        acc[0] += t1 - t0;
        acc[1] += ssk_now_ns() - t1;
    }
}

/* ---- test entry points: the samplers alone ------------------------------------------------ */

static KATTR void KSUF(budgets)(const ssk_params *prm, uint64_t sc, int64_t c0, int64_t n, double *out) {
    int64_t k = 0;
    bcache_t bc = {{0.0}, {0.0}, INT64_MIN / 2, 0, 0.0};
    for (; k + SSK_BLOCK <= n; k += SSK_BLOCK) {  /* as the walk draws them */
        KSUF(budget_block)(prm, sc, c0 + k, SSK_BLOCK, &bc);
        memcpy(out + k, bc.v, sizeof bc.v);
    }
    for (; k < n; k++) out[k] = KSUF(budget)(prm, sc, c0 + k);
}

static KATTR void KSUF(normals)(uint64_t stream, int64_t n, double *out) {
    for (int64_t k = 0; k < n; k++) {
        src_t src = {ssk_mix(stream + (uint64_t)k * SSK_GOLDEN), 0};
        uint64_t w;
        out[k] = KSUF(zig_normal)(&src, &w);
    }
}
