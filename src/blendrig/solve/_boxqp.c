/* Block principal pivoting for the batched box QP, compiled (private; see _pivoting.py).
 *
 * The same method as blendrig.solve._pivoting, frame by frame in C, for a shared G with its
 * inverse H: each frame minimizes ½ wᵀGw − gᵀw subject to lo ≤ w ≤ hi. For a split of the
 * variables into free ones and ones held at a bound (B, at values c_B), the optimum is
 *
 *     μ = (H_BB)⁻¹ (c_B − u_B),   w = u + H[:, B] μ,   ∇q(w) = μ on B, 0 elsewhere,
 *
 * with u = H g the unconstrained minimizer: one |B|×|B| Cholesky solve per step. Every
 * violating variable crosses at once while the count of violations falls (or for BACKUP steps
 * more), then only the last one (Júdice & Pires 1994; Kim & Park 2011's backup rule). A frame
 * that does not settle within its steps is left to the caller, marked not done, at its last
 * split solution; the caller refines the settled ones (one product over all frames) and splits
 * again, here, where round-off shows. The measuring pass of a solve (squared vertex distances,
 * their sums and largest) is here too.
 *
 * No Python object is touched while frames are solved: the GIL is released, so the parts of a
 * take solved on two threads run side by side. Arrays arrive through the buffer protocol
 * (C-contiguous; the Python side checks shapes and dtypes, this side checks byte counts).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#define BACKUP 3

/* The hot loops are built twice on x86-64 with GCC, for AVX2 and for the baseline; the loader
 * picks the one the CPU runs (results can differ between the two at round-off). */
#if defined(__GNUC__) && defined(__x86_64__) && !defined(__clang__)
#define CLONES
#else
#define CLONES
#endif

/* Cholesky factor (lower, row-major m×m) of A in place; 0 when A is positive definite. */
static int chol(double *A, int m)
{
    for (int j = 0; j < m; j++) {
        double *rj = A + (size_t)j * m;
        double d = rj[j];
        for (int k = 0; k < j; k++)
            d -= rj[k] * rj[k];
        if (!(d > 0.0) || !isfinite(d))
            return -1;
        d = sqrt(d);
        rj[j] = d;
        const double inv = 1.0 / d;
        for (int i = j + 1; i < m; i++) {
            double *ri = A + (size_t)i * m;
            double s = ri[j];
            for (int k = 0; k < j; k++)
                s -= ri[k] * rj[k];
            ri[j] = s * inv;
        }
    }
    return 0;
}

/* Solve L Lᵀ x = x in place. */
static void chol_solve(const double *L, int m, double *x)
{
    for (int i = 0; i < m; i++) {
        const double *ri = L + (size_t)i * m;
        double s = x[i];
        for (int k = 0; k < i; k++)
            s -= ri[k] * x[k];
        x[i] = s / ri[i];
    }
    for (int i = m - 1; i >= 0; i--) {
        double s = x[i];
        for (int k = i + 1; k < m; k++)
            s -= L[(size_t)k * m + i] * x[k];
        x[i] = s / L[(size_t)i * m + i];
    }
}

typedef struct {
    int K;
    int *B;      /* held variables (K) */
    double *M;   /* factor of H_BB (K×K) */
    double *mu;  /* multipliers (K) */
} Work;

/* The split solution of one frame from the start u: w (K), z (K, multipliers on B, 0 off B).
 * With refactor = 0 the factor of H_BB in the work space is reused (same split). Returns the
 * number of held variables, or -1 when H_BB is not numerically positive definite. */
CLONES static int split(const double *H, const double *u, const signed char *st, const double *lo,
                 const double *hi, double *w, double *z, Work *wk, int refactor)
{
    const int K = wk->K;
    int m = 0;
    for (int k = 0; k < K; k++) { /* the held variables, listed without a branch */
        wk->B[m] = k;
        m += st[k] != 0;
    }
    if (m == 0) {
        memcpy(w, u, K * sizeof(double));
        return 0;
    }
    if (refactor) {
        for (int i = 0; i < m; i++) {
            const double *hr = H + (size_t)wk->B[i] * K;
            double *mr = wk->M + (size_t)i * m;
            for (int j = 0; j <= i; j++)
                mr[j] = hr[wk->B[j]];
        }
        if (chol(wk->M, m))
            return -1;
    }
    for (int i = 0; i < m; i++) {
        int k = wk->B[i];
        wk->mu[i] = (st[k] == 1 ? lo[k] : hi[k]) - u[k];
    }
    chol_solve(wk->M, m, wk->mu);
    /* w = u + H[:, B] mu; H is symmetric: column B_i = row B_i */
    {
        const double *hr = H + (size_t)wk->B[0] * K;
        const double a = wk->mu[0];
        for (int k = 0; k < K; k++)
            w[k] = u[k] + a * hr[k];
    }
    for (int i = 1; i < m; i++) {
        const double *hr = H + (size_t)wk->B[i] * K;
        const double a = wk->mu[i];
        for (int k = 0; k < K; k++)
            w[k] += a * hr[k];
    }
    for (int i = 0; i < m; i++) { /* z is set on B only (the caller reads it there) */
        int k = wk->B[i];
        w[k] = st[k] == 1 ? lo[k] : hi[k];
        z[k] = wk->mu[i];
    }
    return m;
}

/* One frame: pivot from the split in st (in place) for at most nsteps steps. Returns 1 when
 * it settled (the factor of its final split is then in wk), 0 when not; w holds the last split
 * solution. */
CLONES static int frame(const double *H, const double *u, const double *lo, const double *hi,
                 double tol_g, double tol_w, signed char *st, double *w, int *steps, int nsteps,
                 Work *wk, double *z)
{
    const int K = wk->K;
    int best = K + 1, tries = BACKUP;
    for (int s = 0; s < nsteps; s++) {
        if (split(H, u, st, lo, hi, w, z, wk, 1) < 0)
            return 0;
        (*steps)++;
        int nbad = 0, last = -1, full;
        for (int k = 0; k < K; k++) { /* without branches: most variables are fine */
            const int bad = ((st[k] == 0) & ((w[k] < lo[k] - tol_w) | (w[k] > hi[k] + tol_w))) |
                            ((st[k] == 1) & (z[k] < -tol_g)) | ((st[k] == 2) & (z[k] > tol_g));
            nbad += bad;
            last = bad ? k : last;
        }
        if (nbad == 0)
            return 1;
        int fewer = nbad < best;
        full = fewer || tries > 0;
        if (fewer)
            best = nbad;
        tries = fewer ? BACKUP : (full ? tries - 1 : tries);
        for (int k = 0; k < K; k++) {
            if (full ? 0 : k != last)
                continue;
            if (st[k]) {
                if (!(st[k] == 1 ? z[k] < -tol_g : z[k] > tol_g))
                    continue;
                st[k] = 0;
            } else if (w[k] < lo[k] - tol_w) {
                st[k] = 1;
            } else if (w[k] > hi[k] + tol_w) {
                st[k] = 2;
            }
        }
    }
    return 0;
}

/* The arrays of one call, checked against their byte counts. */
typedef struct {
    Py_ssize_t T, K, lo_rows, tw_rows;
    Py_buffer b[12];
    int n;
} Args;

static void release(Args *a)
{
    for (int i = 0; i < a->n; i++)
        PyBuffer_Release(&a->b[i]);
    a->n = 0;
}

static int take(Args *a, PyObject *obj, int writable, Py_ssize_t bytes, const char *name)
{
    Py_buffer *b = &a->b[a->n];
    if (PyObject_GetBuffer(obj, b, writable ? PyBUF_WRITABLE : PyBUF_SIMPLE) < 0)
        return -1;
    a->n++;
    if (b->len != bytes) {
        PyErr_Format(PyExc_ValueError, "_boxqp: %s holds %zd bytes, expected %zd", name, b->len,
                     bytes);
        return -1;
    }
    return 0;
}

static int alloc_work(Work *wk, Py_ssize_t K)
{
    wk->K = (int)K;
    wk->B = malloc(K * sizeof(int));
    wk->M = malloc(K * K * sizeof(double));
    wk->mu = malloc(K * sizeof(double));
    if (!wk->B || !wk->M || !wk->mu) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
}

static void free_work(Work *wk)
{
    free(wk->B);
    free(wk->M);
    free(wk->mu);
}

static int sizes(Args *a, Py_ssize_t T, Py_ssize_t K, Py_ssize_t lo_rows, Py_ssize_t tw_rows)
{
    a->T = T;
    a->K = K;
    a->lo_rows = lo_rows;
    a->tw_rows = tw_rows;
    a->n = 0;
    if (T < 0 || K < 1 || K > 65536 || (lo_rows != 1 && lo_rows != T) ||
        (tw_rows != 1 && tw_rows != T)) {
        PyErr_SetString(PyExc_ValueError, "_boxqp: inconsistent sizes");
        return -1;
    }
    return 0;
}

PyDoc_STRVAR(pivot_doc,
"pivot(T, K, H, g, u, lo, hi, lo_rows, size, dmax, tol, state, fresh, w, tol_g, steps, done,\n"
"      nsteps)\n"
"\n"
"Block principal pivoting of T frames of K variables, each from its split in ``state`` (int8\n"
"(T, K): 0 free, 1 held at lo, 2 at hi; with ``fresh`` set it is first made from u clipped into\n"
"the box), for at most ``nsteps`` steps.\n"
"H = G^-1 (K, K), g, u = g H (T, K), lo, hi (lo_rows, K), size (lo_rows,): the largest finite\n"
"bound magnitude per row; dmax: the largest diagonal entry of G; tol: the relative tolerance\n"
"of the optimality tests. Written: w (T, K) float64 (each frame's last split solution),\n"
"tol_g (T,) float64 (each frame's gradient tolerance), steps (T,) int32\n"
"(added to), done (T,) uint8. C-contiguous buffers.");

static PyObject *pivot(PyObject *self, PyObject *args)
{
    (void)self;
    Py_ssize_t T, K, lo_rows;
    PyObject *H, *g, *u, *lo, *hi, *size, *st, *w, *tg, *steps, *done;
    double dmax, tol;
    int fresh, nsteps;
    if (!PyArg_ParseTuple(args, "nnOOOOOnOddOiOOOOi", &T, &K, &H, &g, &u, &lo, &hi,
                          &lo_rows, &size, &dmax, &tol, &st, &fresh, &w, &tg, &steps, &done,
                          &nsteps))
        return NULL;
    Args a;
    Work wk = {0, NULL, NULL, NULL};
    double *z = NULL;
    PyObject *out = NULL;
    const Py_ssize_t d = sizeof(double);
    if (sizes(&a, T, K, lo_rows, 1) || take(&a, H, 0, K * K * d, "H") ||
        take(&a, g, 0, T * K * d, "g") ||
        take(&a, u, 0, T * K * d, "u") || take(&a, lo, 0, lo_rows * K * d, "lo") ||
        take(&a, hi, 0, lo_rows * K * d, "hi") || take(&a, size, 0, lo_rows * d, "size") ||
        take(&a, st, 1, T * K, "state") || take(&a, w, 1, T * K * d, "w") ||
        take(&a, tg, 1, T * d, "tol_g") ||
        take(&a, steps, 1, T * (Py_ssize_t)sizeof(int), "steps") ||
        take(&a, done, 1, T, "done") || alloc_work(&wk, K))
        goto end;
    z = calloc(K, d); /* written on the held variables of each split, read only there */
    if (!z) {
        PyErr_NoMemory();
        goto end;
    }
    {
        const double *Hp = a.b[0].buf, *gp = a.b[1].buf, *up = a.b[2].buf, *lop = a.b[3].buf,
                     *hip = a.b[4].buf, *szp = a.b[5].buf;
        signed char *stp = a.b[6].buf;
        double *wp = a.b[7].buf, *tgp = a.b[8].buf;
        int *sp = a.b[9].buf;
        unsigned char *dp = a.b[10].buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t t = 0; t < T; t++) {
            const Py_ssize_t row = lo_rows > 1 ? t : 0;
            const double *lt = lop + row * K, *ht = hip + row * K, *gt = gp + t * K,
                         *ut = up + t * K;
            signed char *s = stp + t * K;
            double *wt = wp + t * K;
            double gmax = 0.0, umax = szp[row];
            for (Py_ssize_t k = 0; k < K; k++) {
                gmax = fmax(gmax, fabs(gt[k]));
                umax = fmax(umax, fabs(ut[k]));
                if (fresh)
                    s[k] = (ut[k] <= lt[k] || lt[k] == ht[k]) ? 1 : (ut[k] >= ht[k] ? 2 : 0);
            }
            const double tol_g = tol * (gmax + dmax * umax) + 1e-300;
            tgp[t] = tol_g;
            dp[t] = (unsigned char)frame(Hp, ut, lt, ht, tol_g, tol * (1.0 + szp[row]), s, wt,
                                         sp + t, nsteps, &wk, z);
        }
        Py_END_ALLOW_THREADS
    }
    out = Py_None;
    Py_INCREF(out);
end:
    free(z);
    free_work(&wk);
    release(&a);
    return out;
}

PyDoc_STRVAR(split_doc,
"split(T, K, H, u, state, lo, hi, lo_rows, w, z) -> int\n"
"\n"
"The optimum of each of T frames for its split: w = u + H[:, B] mu with mu = H_BB^-1 (c_B -\n"
"u_B), w_B = c_B, z = mu on B and 0 elsewhere. H (K, K), u (T, K), lo, hi (lo_rows, K):\n"
"float64; state (T, K) int8; w, z (T, K) float64, written. Returns the number of frames whose\n"
"H_BB was not numerically positive definite (their w is u, their z 0).");

static PyObject *split_all(PyObject *self, PyObject *args)
{
    (void)self;
    Py_ssize_t T, K, lo_rows;
    PyObject *H, *u, *st, *lo, *hi, *w, *z;
    if (!PyArg_ParseTuple(args, "nnOOOOOnOO", &T, &K, &H, &u, &st, &lo, &hi, &lo_rows, &w, &z))
        return NULL;
    Args a;
    Work wk = {0, NULL, NULL, NULL};
    PyObject *out = NULL;
    const Py_ssize_t d = sizeof(double);
    Py_ssize_t failed = 0;
    if (sizes(&a, T, K, lo_rows, 1) || take(&a, H, 0, K * K * d, "H") ||
        take(&a, u, 0, T * K * d, "u") || take(&a, st, 0, T * K, "state") ||
        take(&a, lo, 0, lo_rows * K * d, "lo") || take(&a, hi, 0, lo_rows * K * d, "hi") ||
        take(&a, w, 1, T * K * d, "w") || take(&a, z, 1, T * K * d, "z") || alloc_work(&wk, K))
        goto end;
    {
        const double *Hp = a.b[0].buf, *up = a.b[1].buf, *lop = a.b[3].buf, *hip = a.b[4].buf;
        const signed char *stp = a.b[2].buf;
        double *wp = a.b[5].buf, *zp = a.b[6].buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t t = 0; t < T; t++) {
            const Py_ssize_t r = lo_rows > 1 ? t * K : 0;
            memset(zp + t * K, 0, K * d);
            if (split(Hp, up + t * K, stp + t * K, lop + r, hip + r, wp + t * K, zp + t * K, &wk,
                      1) < 0) {
                failed++;
                memcpy(wp + t * K, up + t * K, K * d);
                memset(zp + t * K, 0, K * d);
            }
        }
        Py_END_ALLOW_THREADS
    }
    out = PyLong_FromSsize_t(failed);
end:
    free_work(&wk);
    release(&a);
    return out;
}

/* Per frame of X, P (t, 3L): Σ_v |x_v − p_v|², the largest |x_v − p_v|² and Σ_v c_v |x_v − p_v|²
 * (differences and squares in the arrays' own precision, as numpy takes them, sums in double). */
#define MEASURE(NAME, TYPE)                                                                    \
    CLONES static void NAME(Py_ssize_t t, Py_ssize_t L, const TYPE *X, const TYPE *P,          \
                            const double *cv, TYPE *d2, double *out)                            \
    {                                                                                          \
        for (Py_ssize_t f = 0; f < t; f++) {                                                   \
            const TYPE *x = X + f * 3 * L, *p = P + f * 3 * L;                                 \
            for (Py_ssize_t v = 0; v < L; v++) {                                               \
                TYPE a = x[3 * v] - p[3 * v], b = x[3 * v + 1] - p[3 * v + 1],                 \
                     c = x[3 * v + 2] - p[3 * v + 2];                                          \
                d2[v] = a * a + b * b + c * c;                                                 \
            }                                                                                  \
            /* four independent sums and maxima: no chain of dependent adds per frame */       \
            double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0, wsum = 0.0;                         \
            TYPE m0 = 0, m1 = 0, m2 = 0, m3 = 0;                                               \
            int nan = 0;                                                                       \
            Py_ssize_t v = 0;                                                                  \
            for (; v + 4 <= L; v += 4) {                                                       \
                s0 += d2[v];                                                                   \
                s1 += d2[v + 1];                                                               \
                s2 += d2[v + 2];                                                               \
                s3 += d2[v + 3];                                                               \
                m0 = d2[v] > m0 ? d2[v] : m0;                                                  \
                m1 = d2[v + 1] > m1 ? d2[v + 1] : m1;                                          \
                m2 = d2[v + 2] > m2 ? d2[v + 2] : m2;                                          \
                m3 = d2[v + 3] > m3 ? d2[v + 3] : m3;                                          \
            }                                                                                  \
            for (; v < L; v++) {                                                               \
                s0 += d2[v];                                                                   \
                m0 = d2[v] > m0 ? d2[v] : m0;                                                  \
            }                                                                                  \
            double sum = (s0 + s1) + (s2 + s3);                                                \
            TYPE top = m0 > m1 ? m0 : m1;                                                      \
            top = m2 > top ? m2 : top;                                                         \
            top = m3 > top ? m3 : top;                                                         \
            nan = sum != sum;                                                                  \
            if (cv) {                                                                          \
                double w0 = 0.0, w1 = 0.0;                                                     \
                for (v = 0; v + 2 <= L; v += 2) {                                              \
                    w0 += cv[v] * d2[v];                                                       \
                    w1 += cv[v + 1] * d2[v + 1];                                               \
                }                                                                              \
                if (v < L)                                                                     \
                    w0 += cv[v] * d2[v];                                                       \
                wsum = w0 + w1;                                                                \
            }                                                                                  \
            out[f] = sum;                                                                      \
            out[t + f] = nan ? NAN : (double)top;                                              \
            out[2 * t + f] = cv ? wsum : sum;                                                  \
        }                                                                                      \
    }
#if !defined(__SSE2__)
MEASURE(measure32, float)
#endif
MEASURE(measure64, double)

#if defined(__SSE2__)
/* float32 frames four vertices (twelve coordinates, three vector loads) at a time: the squared
 * differences are regrouped by shuffles into the four vertices' x, y and z parts, so the
 * distances, their sum (in double) and their largest are vector operations. */
static void measure32(Py_ssize_t t, Py_ssize_t L, const float *X, const float *P,
                      const double *cv, float *d2, double *out)
{
    const Py_ssize_t L4 = L & ~(Py_ssize_t)3;
    for (Py_ssize_t f = 0; f < t; f++) {
        const float *x = X + f * 3 * L, *p = P + f * 3 * L;
        __m128d s01 = _mm_setzero_pd(), s23 = _mm_setzero_pd();
        __m128 top = _mm_setzero_ps();
        for (Py_ssize_t v = 0; v < L4; v += 4) {
            const float *xv = x + 3 * v, *pv = p + 3 * v;
            __m128 A = _mm_sub_ps(_mm_loadu_ps(xv), _mm_loadu_ps(pv));
            __m128 B = _mm_sub_ps(_mm_loadu_ps(xv + 4), _mm_loadu_ps(pv + 4));
            __m128 C = _mm_sub_ps(_mm_loadu_ps(xv + 8), _mm_loadu_ps(pv + 8));
            A = _mm_mul_ps(A, A);
            B = _mm_mul_ps(B, B);
            C = _mm_mul_ps(C, C);
            /* A = a0..a3, B = b0..b3, C = c0..c3; vertices (a0 a1 a2) (a3 b0 b1) (b2 b3 c0)
             * (c1 c2 c3) */
            __m128 X0 = _mm_shuffle_ps(_mm_shuffle_ps(A, B, _MM_SHUFFLE(2, 0, 3, 0)),
                                       _mm_shuffle_ps(B, C, _MM_SHUFFLE(1, 1, 2, 2)),
                                       _MM_SHUFFLE(2, 0, 1, 0));
            __m128 Y0 = _mm_shuffle_ps(_mm_shuffle_ps(A, B, _MM_SHUFFLE(0, 0, 1, 1)),
                                       _mm_shuffle_ps(B, C, _MM_SHUFFLE(2, 2, 3, 3)),
                                       _MM_SHUFFLE(2, 0, 2, 0));
            __m128 Z0 = _mm_shuffle_ps(_mm_shuffle_ps(A, B, _MM_SHUFFLE(1, 1, 2, 2)),
                                       _mm_shuffle_ps(C, C, _MM_SHUFFLE(3, 3, 0, 0)),
                                       _MM_SHUFFLE(2, 0, 2, 0));
            __m128 D = _mm_add_ps(_mm_add_ps(X0, Y0), Z0);
            _mm_storeu_ps(d2 + v, D);
            top = _mm_max_ps(top, D);
            s01 = _mm_add_pd(s01, _mm_cvtps_pd(D));
            s23 = _mm_add_pd(s23, _mm_cvtps_pd(_mm_movehl_ps(D, D)));
        }
        double lanes[4], m[4];
        float tops[4];
        _mm_storeu_pd(lanes, s01);
        _mm_storeu_pd(lanes + 2, s23);
        _mm_storeu_ps(tops, top);
        double sum = (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]);
        for (int i = 0; i < 4; i++)
            m[i] = tops[i];
        double big = fmax(fmax(m[0], m[1]), fmax(m[2], m[3]));
        for (Py_ssize_t v = L4; v < L; v++) {
            float a = x[3 * v] - p[3 * v], b = x[3 * v + 1] - p[3 * v + 1],
                  c = x[3 * v + 2] - p[3 * v + 2];
            d2[v] = a * a + b * b + c * c;
            sum += d2[v];
            big = d2[v] > big ? d2[v] : big;
        }
        double wsum = 0.0;
        if (cv) {
            double w0 = 0.0, w1 = 0.0;
            Py_ssize_t v = 0;
            for (; v + 2 <= L; v += 2) {
                w0 += cv[v] * d2[v];
                w1 += cv[v + 1] * d2[v + 1];
            }
            if (v < L)
                w0 += cv[v] * d2[v];
            wsum = w0 + w1;
        }
        out[f] = sum;
        out[t + f] = sum != sum ? NAN : big; /* a NaN distance makes the sum NaN */
        out[2 * t + f] = cv ? wsum : sum;
    }
}
#endif

PyDoc_STRVAR(measure_doc,
"measure(t, L, X, P, cv, out)\n"
"\n"
"Per frame of X and P (t, 3L) of one float dtype: out[0] the squared vertex distances summed,\n"
"out[1] the largest, out[2] their sum with weights cv (L,) float64 (None: out[0]); out (3, t)\n"
"float64. C-contiguous buffers.");

static PyObject *measure(PyObject *self, PyObject *args)
{
    (void)self;
    Py_ssize_t t, L;
    PyObject *X, *P, *cv, *out;
    if (!PyArg_ParseTuple(args, "nnOOOO", &t, &L, &X, &P, &cv, &out))
        return NULL;
    Args a;
    PyObject *res = NULL;
    if (sizes(&a, t, 1, 1, 1))
        return NULL;
    if (PyObject_GetBuffer(X, &a.b[a.n], PyBUF_SIMPLE) < 0)
        goto end;
    a.n++;
    Py_ssize_t item = t * L > 0 ? a.b[0].len / (3 * t * L) : 4;
    if ((item != 4 && item != 8) || a.b[0].len != 3 * t * L * item) {
        PyErr_SetString(PyExc_ValueError, "_boxqp.measure: X must hold t * 3L float32 or float64");
        goto end;
    }
    if (take(&a, P, 0, 3 * t * L * item, "P") ||
        (cv != Py_None && take(&a, cv, 0, L * (Py_ssize_t)sizeof(double), "cv")) ||
        take(&a, out, 1, 3 * t * (Py_ssize_t)sizeof(double), "out"))
        goto end;
    {
        const void *xp = a.b[0].buf, *pp = a.b[1].buf;
        const double *cp = cv != Py_None ? a.b[2].buf : NULL;
        double *op = a.b[a.n - 1].buf;
        void *d2 = malloc(L * item + 1);
        if (!d2) {
            PyErr_NoMemory();
            goto end;
        }
        Py_BEGIN_ALLOW_THREADS
        if (item == 4)
            measure32(t, L, xp, pp, cp, d2, op);
        else
            measure64(t, L, xp, pp, cp, d2, op);
        Py_END_ALLOW_THREADS
        free(d2);
    }
    res = Py_None;
    Py_INCREF(res);
end:
    release(&a);
    return res;
}

/* ------------------------------------------------------------------ the float32 projection
 *
 * h[f, j] += Σ_b double( Σ_{i in block b} float(x[f, i] − o[i]) · D[b, i, j] ): the products of
 * each block of BLOCK coordinates summed in float32 (short sums), the blocks added in double
 * (blendrig.solve.linear's F32_BLOCK scheme), with the frames' differences from the neutral
 * taken on the way (no pass that writes them). D is packed (nb, BLOCK, np) with np a multiple of
 * 8 and zeros past the n columns of h. Two frames at a time share each row of D that is read.
 */
#define BLOCK 64
#define GROUP 32

#if defined(__GNUC__) && defined(__x86_64__)
#include <immintrin.h>
#define HAVE_AVX2_PATH 1

/* Two frames against W vectors (8 columns each) of one block of D: 2W float32 sums in
 * registers, added to the frames' double sums ra, rb at the end of the block. */
__attribute__((target("avx2,fma"), always_inline)) static inline void tile_avx2(
    const int W, Py_ssize_t m, const float *xa, const float *xb, const float *Dr, Py_ssize_t np_,
    double *ra, double *rb)
{
    __m256 a[7], c[7];
    for (int v = 0; v < W; v++)
        a[v] = c[v] = _mm256_setzero_ps();
    for (Py_ssize_t i = 0; i < m; i++, Dr += np_) {
        const __m256 p = _mm256_broadcast_ss(xa + i), q = _mm256_broadcast_ss(xb + i);
        for (int v = 0; v < W; v++) {
            const __m256 d = _mm256_loadu_ps(Dr + 8 * v);
            a[v] = _mm256_fmadd_ps(p, d, a[v]);
            c[v] = _mm256_fmadd_ps(q, d, c[v]);
        }
    }
    for (int v = 0; v < W; v++) {
        double *x = ra + 8 * v, *y = rb + 8 * v;
        _mm256_storeu_pd(x, _mm256_add_pd(_mm256_loadu_pd(x), _mm256_cvtps_pd(_mm256_castps256_ps128(a[v]))));
        _mm256_storeu_pd(x + 4, _mm256_add_pd(_mm256_loadu_pd(x + 4), _mm256_cvtps_pd(_mm256_extractf128_ps(a[v], 1))));
        _mm256_storeu_pd(y, _mm256_add_pd(_mm256_loadu_pd(y), _mm256_cvtps_pd(_mm256_castps256_ps128(c[v]))));
        _mm256_storeu_pd(y + 4, _mm256_add_pd(_mm256_loadu_pd(y + 4), _mm256_cvtps_pd(_mm256_extractf128_ps(c[v], 1))));
    }
}

__attribute__((target("avx2,fma"))) static void project_avx2(
    Py_ssize_t t, Py_ssize_t N, Py_ssize_t stride, const float *X, const float *o, const float *D,
    Py_ssize_t nb, Py_ssize_t np_, Py_ssize_t n, double *h, double *acc)
{
    float xa[BLOCK], xb[BLOCK];
    /* GROUP frames at a time: each block of D (BLOCK × np floats) is read from L1 by all of
     * them, and their double sums (GROUP + 1 rows of np, one spare) stay in cache */
    double *spare = acc + GROUP * np_;
    for (Py_ssize_t g0 = 0; g0 < t; g0 += GROUP) {
        const Py_ssize_t gn = t - g0 < GROUP ? t - g0 : GROUP;
        for (Py_ssize_t j = 0; j < (GROUP + 1) * np_; j++)
            acc[j] = 0.0;
        for (Py_ssize_t b = 0; b < nb; b++) {
            const Py_ssize_t i0 = b * BLOCK, m = N - i0 < BLOCK ? N - i0 : BLOCK;
            const float *Db = D + b * BLOCK * np_;
            for (Py_ssize_t f = 0; f < gn; f += 2) {
                const int two = f + 1 < gn;
                /* an odd last frame is paired with itself; its second sums go to the spare row
                 * (no read past the frames) */
                const float *x0 = X + (g0 + f) * stride + i0, *x1 = two ? x0 + stride : x0;
                for (Py_ssize_t i = 0; i < m; i++) {
                    xa[i] = x0[i] - o[i0 + i];
                    xb[i] = x1[i] - o[i0 + i];
                }
                if (b + 1 < nb) /* the next block of these frames, while this one is summed */
                    for (int k = 0; k < BLOCK; k += 16) {
                        _mm_prefetch((const char *)(x0 + BLOCK + k), _MM_HINT_T0);
                        _mm_prefetch((const char *)(x1 + BLOCK + k), _MM_HINT_T0);
                    }
                double *ra = acc + f * np_, *rb = two ? ra + np_ : spare;
                for (Py_ssize_t j0 = 0; j0 < np_; j0 += 56) {
                    const Py_ssize_t w = np_ - j0 < 56 ? (np_ - j0) / 8 : 7;
                    const float *Dr = Db + j0;
                    switch (w) {
                    case 7: tile_avx2(7, m, xa, xb, Dr, np_, ra + j0, rb + j0); break;
                    case 6: tile_avx2(6, m, xa, xb, Dr, np_, ra + j0, rb + j0); break;
                    case 5: tile_avx2(5, m, xa, xb, Dr, np_, ra + j0, rb + j0); break;
                    case 4: tile_avx2(4, m, xa, xb, Dr, np_, ra + j0, rb + j0); break;
                    case 3: tile_avx2(3, m, xa, xb, Dr, np_, ra + j0, rb + j0); break;
                    case 2: tile_avx2(2, m, xa, xb, Dr, np_, ra + j0, rb + j0); break;
                    default: tile_avx2(1, m, xa, xb, Dr, np_, ra + j0, rb + j0); break;
                    }
                }
            }
        }
        for (Py_ssize_t f = 0; f < gn; f++)
            for (Py_ssize_t j = 0; j < n; j++)
                h[(g0 + f) * n + j] += acc[f * np_ + j];
    }
}
#endif

/* The same sums in plain C (any CPU): one frame, all columns, float32 block sums. */
static void project_plain(Py_ssize_t t, Py_ssize_t N, Py_ssize_t stride, const float *X,
                          const float *o, const float *D, Py_ssize_t nb, Py_ssize_t np_,
                          Py_ssize_t n, double *h, double *acc)
{
    float *part = (float *)(acc + np_);
    for (Py_ssize_t f = 0; f < t; f++) {
        const float *x = X + f * stride;
        for (Py_ssize_t j = 0; j < np_; j++)
            acc[j] = 0.0;
        for (Py_ssize_t b = 0; b < nb; b++) {
            const Py_ssize_t i0 = b * BLOCK, m = N - i0 < BLOCK ? N - i0 : BLOCK;
            const float *Dr = D + b * BLOCK * np_;
            for (Py_ssize_t j = 0; j < np_; j++)
                part[j] = 0.0f;
            for (Py_ssize_t i = 0; i < m; i++, Dr += np_) {
                const float a = x[i0 + i] - o[i0 + i];
                for (Py_ssize_t j = 0; j < np_; j++)
                    part[j] += a * Dr[j];
            }
            for (Py_ssize_t j = 0; j < np_; j++)
                acc[j] += part[j];
        }
        for (Py_ssize_t j = 0; j < n; j++)
            h[f * n + j] += acc[j];
    }
}

PyDoc_STRVAR(project_doc,
"project(t, c0, N, stride, X, o, D, nb, np, n, h)\n"
"\n"
"h (t, n) float64 += the float32 block products of the frames' differences from o over the\n"
"coordinates c0 .. c0 + N: X float32 (t rows of ``stride`` floats), o (stride,) float32, D\n"
"(nb, 64, np) float32 (np a multiple of 8 >= n, zeros past n; nb * 64 >= N). C-contiguous.");

static PyObject *project(PyObject *self, PyObject *args)
{
    (void)self;
    Py_ssize_t t, c0, N, stride, nb, np_, n;
    PyObject *X, *o, *D, *h;
    if (!PyArg_ParseTuple(args, "nnnnOOOnnnO", &t, &c0, &N, &stride, &X, &o, &D, &nb, &np_, &n,
                          &h))
        return NULL;
    Args a;
    PyObject *out = NULL;
    double *acc = NULL;
    const Py_ssize_t f4 = sizeof(float);
    if (sizes(&a, t, 1, 1, 1))
        return NULL;
    if (N < 0 || c0 < 0 || stride < c0 + N || nb * BLOCK < N || np_ < n || np_ % 8 || n < 0) {
        PyErr_SetString(PyExc_ValueError, "_boxqp.project: inconsistent sizes");
        return NULL;
    }
    if (PyObject_GetBuffer(X, &a.b[a.n], PyBUF_SIMPLE) < 0)
        goto end;
    a.n++;
    if (a.b[0].len != t * stride * f4) {
        PyErr_SetString(PyExc_ValueError, "_boxqp.project: X must hold t rows of stride floats");
        goto end;
    }
    if (take(&a, o, 0, stride * f4, "o") || take(&a, D, 0, nb * BLOCK * np_ * f4, "D") ||
        take(&a, h, 1, t * n * (Py_ssize_t)sizeof(double), "h"))
        goto end;
    if (!(acc = malloc(((GROUP + 1) * np_ + 8) * sizeof(double)))) {
        PyErr_NoMemory();
        goto end;
    }
    {
        const float *xp = (const float *)a.b[0].buf + c0, *op = (const float *)a.b[1].buf + c0,
                    *dp = a.b[2].buf;
        double *hp = a.b[3].buf;
        Py_BEGIN_ALLOW_THREADS
#ifdef HAVE_AVX2_PATH
        if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma"))
            project_avx2(t, N, stride, xp, op, dp, nb, np_, n, hp, acc);
        else
#endif
            project_plain(t, N, stride, xp, op, dp, nb, np_, n, hp, acc);
        Py_END_ALLOW_THREADS
    }
    out = Py_None;
    Py_INCREF(out);
end:
    free(acc);
    release(&a);
    return out;
}

static PyMethodDef methods[] = {
    {"pivot", pivot, METH_VARARGS, pivot_doc},
    {"split", split_all, METH_VARARGS, split_doc},
    {"measure", measure, METH_VARARGS, measure_doc},
    {"project", project, METH_VARARGS, project_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_boxqp",
    "Block principal pivoting of the batched box QP in C (private; see _pivoting.py).", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__boxqp(void)
{
    PyObject *m = PyModule_Create(&module);
    if (m && PyModule_AddIntConstant(m, "BLOCK", BLOCK) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
