/* The SCALE decoder's hot paths: Softplus(beta = 1) layers, Softplus' gradient, BatchNorm +
   Softplus for training and the whole float32 decoder on MKL's sgemm.

   torch's CPU Softplus evaluates exp and log1p with Sleef at about 1 ns per element per core
   here: a third of the decoder's inference time. Here
       softplus(x) = max(x, 0) + g(|x|),  g(a) = log1p(exp(-a)),
   with g piecewise: 32 pieces of width 0.75 on [0, 24), a degree-5 polynomial on each (fitted
   by decoder_kernel.py, which passes the table in), 0 beyond (g(24) = 3.8e-11). Absolute error
   about 1.1e-7 after float32 rounding, as torch's own. With AVX-512 the six coefficients of a
   lane's piece come from two-register permutes, so a vector of 16 costs about 20 instructions
   (0.25 ns per element per core here against 0.7 for exp and log1p polynomials); without it,
   exp and log1p polynomials that the compiler vectorises (see softplus_one). The loops run on
   torch's own OpenMP pool: the library is linked against the libgomp torch has loaded, so
   torch.set_num_threads applies.

   A decoder layer's other per-element work happens in the same pass over each row, while the
   row is in L1: the Linear's bias, the per-patch part of a factorised layer (a row of a table),
   the two-input p part, and for a head's last hidden layer the 3-output product that follows it,
   so that layer's activations are never written out.

   The gradient is computed from the output y = softplus(x): sigmoid(x) = 1 - exp(-y), so autograd
   keeps the tensor the next Linear keeps anyway, not Softplus' input. */

#include <stdint.h>
#include <string.h>

/* Below this many elements a parallel region costs more than it saves. */
#define PARALLEL_MIN 32768
/* exp(-80) ~ 1.8e-35: the gradient's exp is clamped here, so no value is subnormal. */
#define A_MAX 80.0f

static inline float bits_to_float(int32_t bits) { float f; memcpy(&f, &bits, 4); return f; }

/* exp(-a) = 2^k (1 + q), returned as q and 2^k, for 0 <= a <= A_MAX (a = -k ln2 - r, |r| <= ln2 / 2). */
static inline void exp_neg_parts(float a, float *q_out, float *scale_out) {
    float k = __builtin_rintf(-a * 1.44269504088896341f);
    float r = -a - k * 0.693359375f;
    r = r + k * 2.12194440e-4f;
    float p = 1.9875691500e-4f;
    p = p * r + 1.3981999507e-3f;
    p = p * r + 8.3334519073e-3f;
    p = p * r + 4.1665795894e-2f;
    p = p * r + 1.6666665459e-1f;
    p = p * r + 5.0000001201e-1f;
    *q_out = p * (r * r) + r;                                /* expm1(r) */
    *scale_out = bits_to_float(((int32_t)k + 127) << 23);   /* 2^k, k in [-116, 0] */
}

#define PIECES 32
#define PIECE_WIDTH 0.75f
#define DEGREE 5
#define G_END 24.0f    /* PIECES * PIECE_WIDTH */
#define G_LAST 23.999f /* clamps a inside the last piece */

/* coefficients[k][i]: the power DEGREE - k of piece i, in u = a - i * PIECE_WIDTH */
static float coefficients[DEGREE + 1][PIECES] __attribute__((aligned(64)));

/* The table, (DEGREE + 1) × PIECES floats row-major; must be called once before any other function. */
void softplus_set_table(const float *table) { memcpy(coefficients, table, sizeof coefficients); }

#if !defined(__AVX512F__)
/* Without AVX-512's two-register permutes the table would be read by scalar loads (several
   times slower than torch), so here g(a) = log1p(t), t = exp(-a), with Cephes' exp and
   log1p(t) = t q(t), q of degree 8 (a Chebyshev least-squares fit of log1p(t) / t on [0, 1]):
   about 30 instructions per vector that the compiler vectorises, absolute error about 1.2e-7. */
static inline float softplus_one(float x) {
    float a = x < 0.0f ? -x : x;
    a = a < A_MAX ? a : A_MAX;
    float q, scale;
    exp_neg_parts(a, &q, &scale);
    float t = scale * q + scale;
    float p = 5.253464449e-03f;
    p = p * t - 2.958854474e-02f;
    p = p * t + 7.836174965e-02f;
    p = p * t - 1.367477924e-01f;
    p = p * t + 1.911143661e-01f;
    p = p * t - 2.484437227e-01f;
    p = p * t + 3.331927061e-01f;
    p = p * t - 4.999950230e-01f;
    p = p * t + 1.0f;
    return (x > 0.0f ? x : 0.0f) + t * p;
}
#endif

#if defined(__AVX512F__)
#include <immintrin.h>
static inline __m512 softplus16(__m512 x) {
    const __m512 last = _mm512_set1_ps(G_LAST), zero = _mm512_setzero_ps();
    __m512 a = _mm512_abs_ps(x);
    __m512 clamped = _mm512_min_ps(a, last);
    __m512i piece = _mm512_cvttps_epi32(_mm512_mul_ps(clamped, _mm512_set1_ps(1.0f / PIECE_WIDTH)));
    __m512 u = _mm512_fnmadd_ps(_mm512_cvtepi32_ps(piece), _mm512_set1_ps(PIECE_WIDTH), clamped);
    __m512 p = _mm512_permutex2var_ps(_mm512_load_ps(coefficients[0]), piece, _mm512_load_ps(coefficients[0] + 16));
    for (int k = 1; k <= DEGREE; k++)
        p = _mm512_fmadd_ps(p, u, _mm512_permutex2var_ps(_mm512_load_ps(coefficients[k]), piece,
                                                         _mm512_load_ps(coefficients[k] + 16)));
    p = _mm512_mask_mov_ps(p, _mm512_cmp_ps_mask(a, _mm512_set1_ps(G_END), _CMP_GE_OQ), zero);
    return _mm512_add_ps(_mm512_max_ps(x, zero), p);
}
#endif

/* z[i] = softplus(z[i]) for n contiguous floats. */
static inline void softplus_inplace(float *z, int64_t n) {
#if defined(__AVX512F__)
    int64_t i = 0;
    for (; i + 16 <= n; i += 16) _mm512_storeu_ps(z + i, softplus16(_mm512_loadu_ps(z + i)));
    if (i < n) {
        __mmask16 tail = (__mmask16)((1u << (n - i)) - 1u);
        _mm512_mask_storeu_ps(z + i, tail, softplus16(_mm512_maskz_loadu_ps(tail, z + i)));
    }
#else
    #pragma omp simd
    for (int64_t i = 0; i < n; i++) z[i] = softplus_one(z[i]);
#endif
}

/* z (cols) = x_row + table_row + p0 w_p[0] + p1 w_p[1] + bias, each term optional. */
static inline void pre_activation(float *z, const float *x_row, const float *table_row,
                                  const float *p_row, const float *w_p, const float *bias, int64_t cols) {
    if (x_row) { if (z != x_row) memcpy(z, x_row, cols * sizeof(float)); }
    else memset(z, 0, cols * sizeof(float));
    if (table_row) {
        #pragma omp simd
        for (int64_t c = 0; c < cols; c++) z[c] += table_row[c];
    }
    if (p_row) {
        const float p0 = p_row[0], p1 = p_row[1], *w0 = w_p, *w1 = w_p + cols;
        #pragma omp simd
        for (int64_t c = 0; c < cols; c++) z[c] += p0 * w0[c] + p1 * w1[c];
    }
    if (bias) {
        #pragma omp simd
        for (int64_t c = 0; c < cols; c++) z[c] += bias[c];
    }
    softplus_inplace(z, cols);
}

/* projected[j] = z . w_out_t[j] + b_out[j] for j < outs (w_out_t outs×cols, b_out may be NULL). */
static inline void project_row(const float *z, const float *w_out_t, const float *b_out, float *projected,
                               int64_t cols, int64_t outs) {
    for (int64_t j = 0; j < outs; j++) {
        const float *w = w_out_t + j * cols;
        float sum = 0.0f;
        #pragma omp simd reduction(+:sum)
        for (int64_t c = 0; c < cols; c++) sum += z[c] * w[c];
        projected[j] = sum + (b_out ? b_out[j] : 0.0f);
    }
}

/* out[r] = softplus(x[r] + table[table_rows[r]] + p[r] @ w_p + bias) for rows×cols row-major arrays.
   x, table (with table_rows), p (rows×2, with w_p 2×cols) and bias (cols) may each be NULL; out may be x. */
void softplus_rows(const float *x, const float *table, const int64_t *table_rows, const float *p,
                   const float *w_p, const float *bias, float *out, int64_t rows, int64_t cols) {
    if (x && !table && !p && !bias) {   /* plain Softplus: flat blocks */
        int64_t n = rows * cols;
        #pragma omp parallel for schedule(static) if (n >= PARALLEL_MIN)
        for (int64_t start = 0; start < n; start += 4096) {
            int64_t count = n - start < 4096 ? n - start : 4096;
            if (out != x) memcpy(out + start, x + start, count * sizeof(float));
            softplus_inplace(out + start, count);
        }
        return;
    }
    #pragma omp parallel for schedule(static) if (rows * cols >= PARALLEL_MIN)
    for (int64_t r = 0; r < rows; r++)
        pre_activation(out + r * cols, x ? x + r * cols : 0, table ? table + table_rows[r] * cols : 0,
                       p ? p + 2 * r : 0, w_p, bias, cols);
}

/* projected[r] = softplus(x[r] + bias) @ w_out^T + b_out: w_out_t is outs×cols (a Linear's weight),
   projected rows×outs. The activations stay in a row buffer; cols <= 4096. */
void softplus_project(const float *x, const float *bias, const float *w_out_t, const float *b_out,
                      float *projected, int64_t rows, int64_t cols, int64_t outs) {
    #pragma omp parallel for schedule(static) if (rows * cols >= PARALLEL_MIN)
    for (int64_t r = 0; r < rows; r++) {
        float z[4096] __attribute__((aligned(64)));
        pre_activation(z, x + r * cols, 0, 0, 0, bias, cols);
        project_row(z, w_out_t, b_out, projected + r * outs, cols, outs);
    }
}

/* ---- bfloat16 activations (the bf16 inference path: products in bf16, this arithmetic in float32) ---- */

static inline float bf16_to_float(uint16_t h) { return bits_to_float((int32_t)((uint32_t)h << 16)); }

static inline uint16_t float_to_bf16(float f) {   /* round to nearest even */
    uint32_t bits;
    memcpy(&bits, &f, 4);
    bits += 0x7FFFu + ((bits >> 16) & 1u);
    return (uint16_t)(bits >> 16);
}

/* softplus_rows with x and out in bfloat16 (the other inputs float32); cols <= 4096. */
void softplus_rows_bf16(const uint16_t *x, const float *table, const int64_t *table_rows, const float *p,
                        const float *w_p, const float *bias, uint16_t *out, int64_t rows, int64_t cols) {
    #pragma omp parallel for schedule(static) if (rows * cols >= PARALLEL_MIN)
    for (int64_t r = 0; r < rows; r++) {
        float z[4096] __attribute__((aligned(64)));
        if (x) {
            const uint16_t *xr = x + r * cols;
            #pragma omp simd
            for (int64_t c = 0; c < cols; c++) z[c] = bf16_to_float(xr[c]);
        }
        pre_activation(z, x ? z : 0, table ? table + table_rows[r] * cols : 0, p ? p + 2 * r : 0, w_p, bias, cols);
        uint16_t *outr = out + r * cols;
        #pragma omp simd
        for (int64_t c = 0; c < cols; c++) outr[c] = float_to_bf16(z[c]);
    }
}

/* softplus_project with x in bfloat16 (the rest float32); cols <= 4096. */
void softplus_project_bf16(const uint16_t *x, const float *bias, const float *w_out_t, const float *b_out,
                           float *projected, int64_t rows, int64_t cols, int64_t outs) {
    #pragma omp parallel for schedule(static) if (rows * cols >= PARALLEL_MIN)
    for (int64_t r = 0; r < rows; r++) {
        float z[4096] __attribute__((aligned(64)));
        const uint16_t *xr = x + r * cols;
        #pragma omp simd
        for (int64_t c = 0; c < cols; c++) z[c] = bf16_to_float(xr[c]);
        pre_activation(z, z, 0, 0, 0, bias, cols);
        project_row(z, w_out_t, b_out, projected + r * outs, cols, outs);
    }
}

/* grad_in[i] = grad_out[i] * sigmoid(x[i]) from y[i] = softplus(x[i]): 1 - exp(-y[i]); grad_in may be grad_out. */
void softplus_backward(const float *grad_out, const float *y, float *grad_in, int64_t n) {
    #pragma omp parallel for simd schedule(static) if (n >= PARALLEL_MIN)
    for (int64_t i = 0; i < n; i++) {
        float a = y[i] < A_MAX ? y[i] : A_MAX;     /* y >= 0 */
        float q, scale;
        exp_neg_parts(a, &q, &scale);
        float sigmoid = -(scale * q + (scale - 1.0f));   /* 1 - 2^k (1 + q), exact for k = 0 */
        grad_in[i] = grad_out[i] * sigmoid;
    }
}

/* ---- Training: BatchNorm (batch statistics) + Softplus as one layer -----------------------------

   The Linear before a BatchNorm runs without its bias (the batch mean removes it; it only shifts
   the running mean, which the caller adds back). Forward: one pass for the column moments, one
   for y = softplus(x * scale + shift). Backward: one pass for the two column sums BatchNorm's
   gradient needs, one for the input gradient, both recomputing Softplus' gradient from y, so
   neither BatchNorm's output nor Softplus' input gradient is ever stored. */

#define ROW_BLOCK 64

/* The two per-column sums of a row-major rows×cols array that BatchNorm needs, in double:
   MOMENTS: first = sum_r x, second = sum_r x^2 (the forward's statistics);
   GRADIENT_SUMS: with g = grad_y * sigmoid (from y = softplus output) and xhat = (x - mean) * invstd,
   first = sum_r g, second = sum_r g * xhat (the backward's). Each thread sums blocks of ROW_BLOCK
   rows in float, adds them into its own double totals, then into the result; cols <= 4096. */
enum pair_sums { MOMENTS, GRADIENT_SUMS };

static inline float sigmoid_from_softplus(float y) {
    float a = y < A_MAX ? y : A_MAX;
    float q, scale;
    exp_neg_parts(a, &q, &scale);
    return -(scale * q + (scale - 1.0f));
}

static void column_pair_sums(enum pair_sums kind, const float *x, const float *grad_y, const float *y,
                             const float *mean, const float *invstd, int64_t rows, int64_t cols,
                             double *first, double *second) {
    for (int64_t c = 0; c < cols; c++) first[c] = second[c] = 0.0;
    #pragma omp parallel if (rows * cols >= PARALLEL_MIN)
    {
        double local_first[4096], local_second[4096];
        float block_first[4096] __attribute__((aligned(64))), block_second[4096] __attribute__((aligned(64)));
        for (int64_t c = 0; c < cols; c++) local_first[c] = local_second[c] = 0.0;
        #pragma omp for schedule(static)
        for (int64_t start = 0; start < rows; start += ROW_BLOCK) {
            int64_t end = start + ROW_BLOCK < rows ? start + ROW_BLOCK : rows;
            for (int64_t c = 0; c < cols; c++) block_first[c] = block_second[c] = 0.0f;
            for (int64_t r = start; r < end; r++) {
                const float *xr = x + r * cols;
                if (kind == MOMENTS) {
                    #pragma omp simd
                    for (int64_t c = 0; c < cols; c++) { block_first[c] += xr[c]; block_second[c] += xr[c] * xr[c]; }
                } else {
                    const float *gr = grad_y + r * cols, *yr = y + r * cols;
                    #pragma omp simd
                    for (int64_t c = 0; c < cols; c++) {
                        float g = gr[c] * sigmoid_from_softplus(yr[c]);
                        block_first[c] += g;
                        block_second[c] += g * ((xr[c] - mean[c]) * invstd[c]);
                    }
                }
            }
            for (int64_t c = 0; c < cols; c++) { local_first[c] += block_first[c]; local_second[c] += block_second[c]; }
        }
        #pragma omp critical
        for (int64_t c = 0; c < cols; c++) { first[c] += local_first[c]; second[c] += local_second[c]; }
    }
}

/* sum[c] = sum_r x[r, c], sumsq[c] = sum_r x[r, c]^2, in double; cols <= 4096. */
void column_moments(const float *x, int64_t rows, int64_t cols, double *sum, double *sumsq) {
    column_pair_sums(MOMENTS, x, 0, 0, 0, 0, rows, cols, sum, sumsq);
}

/* out[r, c] = softplus(x[r, c] * scale[c] + shift[c]). */
void norm_softplus(const float *x, const float *scale, const float *shift, float *out, int64_t rows, int64_t cols) {
    #pragma omp parallel for schedule(static) if (rows * cols >= PARALLEL_MIN)
    for (int64_t r = 0; r < rows; r++) {
        const float *xr = x + r * cols;
        float *outr = out + r * cols;
        #pragma omp simd
        for (int64_t c = 0; c < cols; c++) outr[c] = xr[c] * scale[c] + shift[c];
        softplus_inplace(outr, cols);
    }
}

/* With g = grad_y * sigmoid (from y) and xhat = (x - mean) * invstd:
   sum_g[c] = sum_r g, sum_g_xhat[c] = sum_r g * xhat (double); cols <= 4096. */
void norm_softplus_backward_sums(const float *grad_y, const float *y, const float *x, const float *mean,
                                 const float *invstd, int64_t rows, int64_t cols, double *sum_g, double *sum_g_xhat) {
    column_pair_sums(GRADIENT_SUMS, x, grad_y, y, mean, invstd, rows, cols, sum_g, sum_g_xhat);
}

/* grad_x = gamma * invstd * (g - mean_g - xhat * mean_g_xhat), g and xhat as above. */
void norm_softplus_backward_input(const float *grad_y, const float *y, const float *x, const float *mean,
                                  const float *invstd, const float *gamma, const float *mean_g,
                                  const float *mean_g_xhat, float *grad_x, int64_t rows, int64_t cols) {
    #pragma omp parallel for schedule(static) if (rows * cols >= PARALLEL_MIN)
    for (int64_t r = 0; r < rows; r++) {
        const float *gr = grad_y + r * cols, *yr = y + r * cols, *xr = x + r * cols;
        float *out = grad_x + r * cols;
        #pragma omp simd
        for (int64_t c = 0; c < cols; c++) {
            float g = gr[c] * sigmoid_from_softplus(yr[c]);
            float xhat = (xr[c] - mean[c]) * invstd[c];
            out[c] = gamma[c] * invstd[c] * (g - mean_g[c] - xhat * mean_g_xhat[c]);
        }
    }
}

/* ---- The whole folded decoder for float32, on MKL's sgemm (the one inside torch) ---------------

   Each thread takes blocks of BLOCK_ROWS points and carries them through every layer in its own
   buffers (at most 128 × 768 floats, in L2), calling single-threaded sgemm; the kernel's passes
   then read what the product just wrote. torch's products over whole chunks ran about 10 %
   below the measured matmul rate and left the activations in L3 between the product and its
   Softplus. */

#include <stdlib.h>

#define BLOCK_ROWS 128

typedef void (*sgemm_fn)(const char *transa, const char *transb, const int *m, const int *n, const int *k,
                         const float *alpha, const float *a, const int *lda, const float *b, const int *ldb,
                         const float *beta, float *c, const int *ldc);
typedef int (*set_threads_fn)(int);
static sgemm_fn blas_sgemm = 0;
static set_threads_fn blas_set_threads_local = 0;

/* sgemm_ and MKL_Set_Num_Threads_Local, as found in torch's libtorch_cpu. */
void decoder_set_blas(void *sgemm, void *set_threads_local) {
    blas_sgemm = (sgemm_fn)sgemm;
    blas_set_threads_local = (set_threads_fn)set_threads_local;
}

/* c (rows×n, row-major, ld ldc) = a (rows×k, ld lda) @ b (k×n, ld n). */
static inline void product(const float *a, int lda, const float *b, int k, int n, float *c, int ldc, int rows) {
    const float one = 1.0f, zero = 0.0f;
    /* row-major C = A B is column-major C^T = B^T A^T */
    blas_sgemm("N", "N", &n, &rows, &k, &one, b, &n, a, &lda, &zero, c, &ldc);
}

/* The folded decoder on rows points (see decoder.FoldedDecoder for the weights' shapes):
   weights = {w1_point, b1, w2, b2, w3, b3, w4_point, w4_trunk, b4, w5, b5, w6, b6,
              then per head w7, b7, w8 (3×W), b8}; table1/table4 (with table_rows) may be NULL.
   out: heads × rows × 3. Returns 0, or -1 without BLAS or memory (the caller falls back). */
int decoder_forward(const float *const *weights, int64_t heads, int64_t width, const float *table1,
                    const float *table4, const int64_t *table_rows, const float *p, float *out, int64_t rows) {
    if (!blas_sgemm || width > 4096) return -1;
    const float *w1p = weights[0], *b1 = weights[1], *w2 = weights[2], *b2 = weights[3], *w3 = weights[4],
                *b3 = weights[5], *w4p = weights[6], *w4 = weights[7], *b4 = weights[8], *w5 = weights[9],
                *b5 = weights[10], *w6 = weights[11], *b6 = weights[12];
    const int W = (int)width, HW = (int)(heads * width);
    int64_t blocks = (rows + BLOCK_ROWS - 1) / BLOCK_ROWS;
    int failed = 0;
    #pragma omp parallel
    {
        int previous = blas_set_threads_local ? blas_set_threads_local(1) : 0;
        float *h = aligned_alloc(64, sizeof(float) * BLOCK_ROWS * width);
        float *z = aligned_alloc(64, sizeof(float) * BLOCK_ROWS * width);
        float *h6 = aligned_alloc(64, sizeof(float) * BLOCK_ROWS * heads * width);
        if (!h || !z || !h6) {
            #pragma omp atomic write
            failed = 1;
        }
        #pragma omp barrier
        #pragma omp for schedule(static)
        for (int64_t block = 0; block < (failed ? 0 : blocks); block++) {
            int64_t start = block * BLOCK_ROWS;
            int n = (int)(start + BLOCK_ROWS <= rows ? BLOCK_ROWS : rows - start);
            for (int r = 0; r < n; r++)
                pre_activation(h + r * W, 0, table1 ? table1 + table_rows[start + r] * W : 0,
                               p + 2 * (start + r), w1p, b1, W);
            product(h, W, w2, W, W, z, W, n);
            for (int r = 0; r < n; r++) pre_activation(z + r * W, z + r * W, 0, 0, 0, b2, W);
            product(z, W, w3, W, W, h, W, n);
            for (int r = 0; r < n; r++) pre_activation(h + r * W, h + r * W, 0, 0, 0, b3, W);
            product(h, W, w4, W, W, z, W, n);
            for (int r = 0; r < n; r++)
                pre_activation(z + r * W, z + r * W, table4 ? table4 + table_rows[start + r] * W : 0,
                               p + 2 * (start + r), w4p, b4, W);
            product(z, W, w5, W, W, h, W, n);
            for (int r = 0; r < n; r++) pre_activation(h + r * W, h + r * W, 0, 0, 0, b5, W);
            product(h, W, w6, W, HW, h6, HW, n);
            for (int r = 0; r < n; r++) pre_activation(h6 + r * HW, h6 + r * HW, 0, 0, 0, b6, HW);
            for (int64_t i = 0; i < heads; i++) {
                const float *w7 = weights[13 + 4 * i], *b7 = weights[14 + 4 * i], *w8 = weights[15 + 4 * i],
                            *b8 = weights[16 + 4 * i];
                product(h6 + i * W, HW, w7, W, W, z, W, n);
                float *head_out = out + (i * rows + start) * 3;
                for (int r = 0; r < n; r++) {
                    float *zr = z + r * W;
                    pre_activation(zr, zr, 0, 0, 0, b7, W);
                    project_row(zr, w8, b8, head_out + r * 3, W, 3);
                }
            }
        }
        free(h); free(z); free(h6);
        if (blas_set_threads_local) blas_set_threads_local(previous);
    }
    return failed ? -1 : 0;
}
