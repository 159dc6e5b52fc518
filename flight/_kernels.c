/* The planner's two hot loops in C (flight._kernels), called from flight/planner.py.
 *
 * Both loops are the arithmetic of the numpy code beside them in planner.py (_scan_pairs,
 * _search_detours; kept as the fallback and as the tests' yardstick): only +, -, *, /, sqrt
 * and comparisons, in the same order, so with contraction to fused multiply-add switched off
 * (-ffp-contract=off, set in pyproject.toml) every value is bit for bit what numpy computes.
 * What C adds is early exit: a candidate detour is dropped at the first sample that touches a
 * no-entry area, and a drone's candidates are tried cheapest first, stopping at the first
 * free one, where numpy evaluates whole blocks.
 *
 * Arrays come in through the buffer protocol (C-contiguous, of the dtypes named below); sizes
 * are checked here, dtypes by the caller.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

/* numpy's minimum/maximum propagate NaN from either side; the second operand here is never
 * NaN, so propagating the first one is enough. */
static inline double np_min(double a, double b) { return (a > b) ? b : a; }
static inline double np_max(double a, double b) { return (a < b) ? b : a; }

typedef struct {
    Py_buffer view;
    int held;
} buf_t;

static int get_buf(PyObject *obj, buf_t *b, Py_ssize_t itemsize, Py_ssize_t count,
                   int writable, const char *name) {
    int flags = PyBUF_C_CONTIGUOUS | (writable ? PyBUF_WRITABLE : 0);
    b->held = 0;
    if (PyObject_GetBuffer(obj, &b->view, flags) != 0) {
        PyErr_Format(PyExc_TypeError, "%s: a C-contiguous%s buffer is needed", name,
                     writable ? " writable" : "");
        return -1;
    }
    b->held = 1;
    if (b->view.itemsize != itemsize || b->view.len != itemsize * count) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd items of %zd bytes, got %zd bytes",
                     name, count, itemsize, b->view.len);
        return -1;
    }
    return 0;
}

static void release(buf_t *bufs, int n) {
    for (int i = 0; i < n; i++)
        if (bufs[i].held) PyBuffer_Release(&bufs[i].view);
}

/* pair_scan(rows, col_order, w_peer, rho_peer, peer_reach, own_reach, ignore, w_path,
 *           rho_path, margin, k_half, pr, pc, g_now, conf, first_k) -> number of pairs
 *
 * The broad phase and the straight-path test of _plan_rows. For every planning drone (row r,
 * its own column rows[r]) and every other column c that is not ignored, in drone-id order
 * (col_order), c is a neighbour if the images now are within reach:
 *     du*du + dv*dv <= reach*reach,  reach = (own_reach[r] + peer_reach[c]) + margin.
 * For each neighbour pair, along the 2K samples (K = k_half, the peer's two hypotheses side
 * by side), the clearance g = sqrt(du*du + dv*dv) - ((rho_own + rho_peer) + margin):
 * g_now = g at sample 0, conf = any g <= 0, first_k = the first sample of either half with
 * g <= 0 (k_half if none), as a double.
 * Pairs are written while they fit in the output buffers (their length is the capacity);
 * the count is returned either way, so a caller with too small buffers calls again.
 *   rows, col_order, pr, pc: int64; ignore, conf: uint8; everything else float64.
 *   w_peer (N, 2K, 2), rho_peer (N, 2K), w_path (R, 2K, 2), rho_path (R, 2K).
 */
static PyObject *pair_scan(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[15];
    double margin;
    Py_ssize_t n_rows, n_cols, k_half, cap;
    if (!PyArg_ParseTuple(args, "OOnOOOOOOOdnnOOOOO", &o[0], &o[1], &n_cols, &o[2], &o[3],
                          &o[4], &o[5], &o[6], &o[7], &o[8], &margin, &k_half, &cap, &o[9],
                          &o[10], &o[11], &o[12], &o[13]))
        return NULL;
    buf_t b[14];
    memset(b, 0, sizeof(b));
    Py_buffer probe;
    if (PyObject_GetBuffer(o[0], &probe, PyBUF_C_CONTIGUOUS) != 0) return NULL;
    n_rows = probe.len / 8;
    PyBuffer_Release(&probe);
    const Py_ssize_t k2 = 2 * k_half;
    if (get_buf(o[0], &b[0], 8, n_rows, 0, "rows") || get_buf(o[1], &b[1], 8, n_cols, 0, "col_order") ||
        get_buf(o[2], &b[2], 8, n_cols * k2 * 2, 0, "w_peer") ||
        get_buf(o[3], &b[3], 8, n_cols * k2, 0, "rho_peer") ||
        get_buf(o[4], &b[4], 8, n_cols, 0, "peer_reach") ||
        get_buf(o[5], &b[5], 8, n_rows, 0, "own_reach") ||
        get_buf(o[6], &b[6], 1, n_cols, 0, "ignore") ||
        get_buf(o[7], &b[7], 8, n_rows * k2 * 2, 0, "w_path") ||
        get_buf(o[8], &b[8], 8, n_rows * k2, 0, "rho_path") ||
        get_buf(o[9], &b[9], 8, cap, 1, "pr") || get_buf(o[10], &b[10], 8, cap, 1, "pc") ||
        get_buf(o[11], &b[11], 8, cap, 1, "g_now") || get_buf(o[12], &b[12], 1, cap, 1, "conf") ||
        get_buf(o[13], &b[13], 8, cap, 1, "first_k")) {
        release(b, 14);
        return NULL;
    }
    const int64_t *rows = b[0].view.buf, *col_order = b[1].view.buf;
    const double *w_peer = b[2].view.buf, *rho_peer = b[3].view.buf;
    const double *peer_reach = b[4].view.buf, *own_reach = b[5].view.buf;
    const uint8_t *ignore = b[6].view.buf;
    const double *w_path = b[7].view.buf, *rho_path = b[8].view.buf;
    int64_t *pr = b[9].view.buf, *pc = b[10].view.buf;
    double *g_now = b[11].view.buf, *first_k = b[13].view.buf;
    uint8_t *conf = b[12].view.buf;

    /* The broad phase reads every column once per row: a compact copy in drone-id order (the
     * image now, the reach, ignored or not) keeps that sweep in the first-level cache. */
    double *compact = PyMem_Malloc(sizeof(double) * 3 * (size_t)(n_cols > 0 ? n_cols : 1));
    if (compact == NULL) {
        release(b, 14);
        return PyErr_NoMemory();
    }
    for (Py_ssize_t j = 0; j < n_cols; j++) {
        const int64_t c = col_order[j];
        if (c < 0 || c >= n_cols) {
            PyMem_Free(compact);
            release(b, 14);
            PyErr_SetString(PyExc_IndexError, "col_order: a column index out of range");
            return NULL;
        }
        compact[3 * j] = w_peer[c * k2 * 2];
        compact[3 * j + 1] = w_peer[c * k2 * 2 + 1];
        /* An ignored column can never be a neighbour: NaN fails the reach test. */
        compact[3 * j + 2] = ignore[c] ? NAN : peer_reach[c];
    }
    Py_ssize_t count = 0;
    for (Py_ssize_t r = 0; r < n_rows; r++) {
        const int64_t own_col = rows[r];
        if (own_col < 0 || own_col >= n_cols) {
            PyMem_Free(compact);
            release(b, 14);
            PyErr_SetString(PyExc_IndexError, "rows: a column index out of range");
            return NULL;
        }
        const double *wo = w_peer + own_col * k2 * 2;
        const double *wp = w_path + r * k2 * 2, *rp = rho_path + r * k2;
        const double ou = wo[0], ov = wo[1], oreach = own_reach[r];
        for (Py_ssize_t j = 0; j < n_cols; j++) {
            const double du0 = ou - compact[3 * j], dv0 = ov - compact[3 * j + 1];
            const double reach = (oreach + compact[3 * j + 2]) + margin;
            if (!(du0 * du0 + dv0 * dv0 <= reach * reach)) continue;
            const int64_t c = col_order[j];
            if (c == own_col) continue;
            if (count < cap) {
                const double *wc = w_peer + c * k2 * 2;
                const double *rc = rho_peer + c * k2;
                Py_ssize_t first_a = k_half, first_b = k_half;
                int any = 0;
                double g0 = 0.0;
                for (Py_ssize_t s = 0; s < k2; s++) {
                    const double du = wp[2 * s] - wc[2 * s];
                    const double dv = wp[2 * s + 1] - wc[2 * s + 1];
                    const double d2 = du * du + dv * dv;
                    const double reach_s = (rp[s] + rc[s]) + margin;
                    /* Surely clear (sqrt is monotonic and correctly rounded, so this can only
                     * skip samples the exact test also finds clear): no square root. */
                    if (s > 0 && d2 > reach_s * reach_s * (1.0 + 1e-12)) continue;
                    const double g = sqrt(d2) - reach_s;
                    if (s == 0) g0 = g;
                    if (g <= 0.0) {
                        any = 1;
                        if (s < k_half) {
                            if (first_a == k_half) first_a = s;
                        } else if (first_b == k_half) {
                            first_b = s - k_half;
                        }
                    }
                }
                pr[count] = r;
                pc[count] = c;
                g_now[count] = g0;
                conf[count] = (uint8_t)any;
                first_k[count] = (double)(first_a < first_b ? first_a : first_b);
            }
            count++;
        }
    }
    PyMem_Free(compact);
    release(b, 14);
    return PyLong_FromSsize_t(count);
}

/* Own image (centre u, v and radius) of a drone at (x, y, z): _image/_radius/_cos_edge. */
static inline void own_image(double x, double y, double z, double radius, int paper, double *u,
                             double *v, double *rho) {
    const double yc = np_max(y, 1e-6);
    *u = x / yc;
    *v = z / yc;
    if (paper) {
        *rho = radius / yc;
        return;
    }
    double sx = x, sy = y, sz = z;
    if (!(y > 1e-6)) {
        sx = 0.0;
        sy = 1e-6;
        sz = 0.0;
    }
    const double lateral2 = sx * sx + sz * sz;
    const double r2 = lateral2 + sy * sy;
    const double sin_a2 = np_min(radius * radius / r2, 1.0);
    double cos_edge = (sy * sqrt(1.0 - sin_a2) - sqrt(lateral2) * sqrt(sin_a2)) / sqrt(r2);
    cos_edge = np_max(cos_edge, 1e-9);
    *rho = radius / (yc * cos_edge);
}

/* images(points, radii, paper, out_w, out_rho): _image for M points (M, 3); point m has the
 * radius radii[m / (M / len(radii))] (len(radii) divides M: one per point, per row of a path,
 * or one for all). out_w (M, 2), out_rho (M,). */
static PyObject *images(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[4];
    Py_ssize_t m, n_r;
    int paper;
    if (!PyArg_ParseTuple(args, "nnOOpOO", &m, &n_r, &o[0], &o[1], &paper, &o[2], &o[3]))
        return NULL;
    if (n_r < 1 || m % n_r != 0) {
        PyErr_SetString(PyExc_ValueError, "images: the number of radii must divide the points");
        return NULL;
    }
    buf_t b[4];
    memset(b, 0, sizeof(b));
    if (get_buf(o[0], &b[0], 8, m * 3, 0, "points") || get_buf(o[1], &b[1], 8, n_r, 0, "radii") ||
        get_buf(o[2], &b[2], 8, m * 2, 1, "out_w") || get_buf(o[3], &b[3], 8, m, 1, "out_rho")) {
        release(b, 4);
        return NULL;
    }
    const double *pts = b[0].view.buf, *radii = b[1].view.buf;
    double *w = b[2].view.buf, *rho = b[3].view.buf;
    const Py_ssize_t per = m / n_r;
    for (Py_ssize_t i = 0; i < m; i++) {
        const double *q = pts + 3 * i;
        own_image(q[0], q[1], q[2], radii[i / per], paper, &w[2 * i], &w[2 * i + 1], &rho[i]);
    }
    release(b, 4);
    Py_RETURN_NONE;
}

/* predict(pos, vel, dest, t, out): _predict for M drones (M, 3) at K instants t, out (M, K, 3):
 * straight motion at vel that stops at dest. */
static PyObject *predict(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[5];
    Py_ssize_t m, k;
    if (!PyArg_ParseTuple(args, "nnOOOOO", &m, &k, &o[0], &o[1], &o[2], &o[3], &o[4]))
        return NULL;
    buf_t b[5];
    memset(b, 0, sizeof(b));
    if (get_buf(o[0], &b[0], 8, m * 3, 0, "pos") || get_buf(o[1], &b[1], 8, m * 3, 0, "vel") ||
        get_buf(o[2], &b[2], 8, m * 3, 0, "dest") || get_buf(o[3], &b[3], 8, k, 0, "t") ||
        get_buf(o[4], &b[4], 8, m * k * 3, 1, "out")) {
        release(b, 5);
        return NULL;
    }
    const double *pos = b[0].view.buf, *vel = b[1].view.buf, *dest = b[2].view.buf;
    const double *t = b[3].view.buf;
    double *out = b[4].view.buf;
    for (Py_ssize_t i = 0; i < m; i++) {
        const double *p = pos + 3 * i, *v = vel + 3 * i, *d = dest + 3 * i;
        const double speed = sqrt((v[0] * v[0] + v[1] * v[1]) + v[2] * v[2]);
        const double g0 = d[0] - p[0], g1 = d[1] - p[1], g2 = d[2] - p[2];
        const double remaining = sqrt((g0 * g0 + g1 * g1) + g2 * g2);
        const double t_stop = (speed > 0) ? remaining / speed : 0.0;
        for (Py_ssize_t s = 0; s < k; s++) {
            const double tt = (t_stop != t_stop) ? t_stop : np_min(t[s], t_stop);
            double *q = out + (i * k + s) * 3;
            q[0] = p[0] + v[0] * tt;
            q[1] = p[1] + v[1] * tt;
            q[2] = p[2] + v[2] * tt;
        }
    }
    release(b, 5);
    Py_RETURN_NONE;
}

/* detour_candidates(n_det, n_groups, n_dirs, a_img, w, vy, cos_a, sin_a, speed, out):
 * candidate velocities (D, G, A, 3) of _detour_batch: image direction a at image speed
 * a_img[i], depth speed vy[i, g], limited to the cruise speed.
 *   a_img (D,), w (D, 2), vy (D, G), cos_a and sin_a (D, A); float64. */
static PyObject *detour_candidates(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[6];
    Py_ssize_t nd, ng, na;
    double speed;
    if (!PyArg_ParseTuple(args, "nnnOOOOOdO", &nd, &ng, &na, &o[0], &o[1], &o[2], &o[3], &o[4],
                          &speed, &o[5]))
        return NULL;
    buf_t b[6];
    memset(b, 0, sizeof(b));
    if (get_buf(o[0], &b[0], 8, nd, 0, "a_img") || get_buf(o[1], &b[1], 8, nd * 2, 0, "w") ||
        get_buf(o[2], &b[2], 8, nd * ng, 0, "vy") || get_buf(o[3], &b[3], 8, nd * na, 0, "cos_a") ||
        get_buf(o[4], &b[4], 8, nd * na, 0, "sin_a") ||
        get_buf(o[5], &b[5], 8, nd * ng * na * 3, 1, "out")) {
        release(b, 6);
        return NULL;
    }
    const double *a_img = b[0].view.buf, *w = b[1].view.buf, *vy = b[2].view.buf;
    const double *cos_a = b[3].view.buf, *sin_a = b[4].view.buf;
    double *out = b[5].view.buf;
    for (Py_ssize_t i = 0; i < nd; i++) {
        for (Py_ssize_t g = 0; g < ng; g++) {
            const double cy = vy[i * ng + g];
            const double wx = w[2 * i] * cy, wz = w[2 * i + 1] * cy;
            for (Py_ssize_t a = 0; a < na; a++) {
                const double cx = a_img[i] * cos_a[i * na + a] + wx;
                const double cz = a_img[i] * sin_a[i * na + a] + wz;
                const double s = sqrt((cx * cx + cy * cy) + cz * cz);
                const double scale = (s > speed) ? speed / np_max(s, 1e-12) : 1.0;
                double *q = out + ((i * ng + g) * na + a) * 3;
                q[0] = cx * scale;
                q[1] = cy * scale;
                q[2] = cz * scale;
            }
        }
    }
    release(b, 6);
    Py_RETURN_NONE;
}

#define MAX_HALF 65 /* horizon_samples <= 64, plus the instant one control period ahead */

/* Worst clearance of one candidate velocity c against the pairs [lo, hi): the minimum over
 * pairs and samples (NaN if any is NaN, as numpy's min), or, with stop_at_touch, the first
 * value <= 0 (or NaN) as soon as one is found. */
static double candidate_clearance(const double *p, const double *c, const double *t,
                                  Py_ssize_t k_half, double radius, int paper, double margin,
                                  const int64_t *dpc, Py_ssize_t lo, Py_ssize_t hi,
                                  Py_ssize_t first, const double *w_peer,
                                  const double *rho_peer, int stop_at_touch) {
    double ou[MAX_HALF], ov[MAX_HALF], orho[MAX_HALF];
    const Py_ssize_t k2 = 2 * k_half;
    for (Py_ssize_t s = 0; s < k_half; s++) {
        const double x = p[0] + c[0] * t[s];
        const double y = p[1] + c[1] * t[s];
        const double z = p[2] + c[2] * t[s];
        own_image(x, y, z, radius, paper, &ou[s], &ov[s], &orho[s]);
    }
    double worst = INFINITY;
    int nan = 0;
    /* The pair `first` (the opponent being detoured round, where most candidates fail) is
     * tried before the others; the order changes nothing but how soon a touch is found. */
    for (Py_ssize_t n = lo - (first >= lo && first < hi ? 1 : 0); n < hi; n++) {
        Py_ssize_t q;
        if (n < lo) {
            q = first;
        } else if (n == first && first >= lo) {
            continue;
        } else {
            q = n;
        }
        const double *wc = w_peer + dpc[q] * k2 * 2, *rc = rho_peer + dpc[q] * k2;
        for (Py_ssize_t s = 0; s < k2; s++) {
            const Py_ssize_t so = s < k_half ? s : s - k_half;
            const double du = ou[so] - wc[2 * s];
            const double dv = ov[so] - wc[2 * s + 1];
            const double d2 = du * du + dv * dv;
            const double reach_s = (orho[so] + rc[s]) + margin;
            if (stop_at_touch && d2 > reach_s * reach_s * (1.0 + 1e-12)) continue; /* clear */
            const double g = sqrt(d2) - reach_s;
            if (!(g > 0.0) && stop_at_touch) return g;
            if (g != g)
                nan = 1;
            else if (g < worst)
                worst = g;
        }
    }
    return nan ? NAN : worst;
}

/* detour_search(p, cand, ranked, cost, inside, row_start, dpc, first_pair, w_peer, rho_peer,
 *               t, k_half, radii, paper, margin, chosen, worst)
 *
 * For each detouring drone i (own position p[i], candidates cand[i] (C, 3) with their cost,
 * tried in the order ranked[i]): the first candidate with a finite cost, inside[i, k] set,
 * whose path over the horizon (own samples t[:k_half], against both hypotheses of every
 * neighbour dpc[row_start[i]:row_start[i+1]]) keeps a clearance > 0 everywhere. chosen[i]
 * is its index, or -1; for a drone with none, worst[i, k] is the worst clearance of every
 * finite-cost candidate (inf for the others), for the escape rule; rows with a choice keep
 * worst as given. first_pair[i] is the pair to test first (the opponent's), or -1. radii[i]
 * is drone i's own sphere radius (widened by its position uncertainty).
 *   ranked, row_start, dpc, chosen: int64; inside: uint8; the rest float64.
 */
static PyObject *detour_search(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[14];
    Py_ssize_t n_det, n_c, n_cols, k_half;
    double margin;
    int paper;
    if (!PyArg_ParseTuple(args, "nnnOOOOOOOOOOOnOpdOO", &n_det, &n_c, &n_cols, &o[0], &o[1],
                          &o[2], &o[3], &o[4], &o[5], &o[6], &o[12], &o[7], &o[8], &o[9],
                          &k_half, &o[13], &paper, &margin, &o[10], &o[11]))
        return NULL;
    if (k_half < 1 || k_half > MAX_HALF) {
        PyErr_Format(PyExc_ValueError, "k_half must be in [1, %d], got %zd", MAX_HALF, k_half);
        return NULL;
    }
    buf_t b[14];
    memset(b, 0, sizeof(b));
    Py_buffer probe;
    if (PyObject_GetBuffer(o[6], &probe, PyBUF_C_CONTIGUOUS) != 0) return NULL;
    const Py_ssize_t n_pairs = probe.len / 8;
    PyBuffer_Release(&probe);
    const Py_ssize_t k2 = 2 * k_half;
    if (get_buf(o[0], &b[0], 8, n_det * 3, 0, "p") ||
        get_buf(o[1], &b[1], 8, n_det * n_c * 3, 0, "cand") ||
        get_buf(o[2], &b[2], 8, n_det * n_c, 0, "ranked") ||
        get_buf(o[3], &b[3], 8, n_det * n_c, 0, "cost") ||
        get_buf(o[4], &b[4], 1, n_det * n_c, 0, "inside") ||
        get_buf(o[5], &b[5], 8, n_det + 1, 0, "row_start") ||
        get_buf(o[6], &b[6], 8, n_pairs, 0, "dpc") ||
        get_buf(o[7], &b[7], 8, n_cols * k2 * 2, 0, "w_peer") ||
        get_buf(o[8], &b[8], 8, n_cols * k2, 0, "rho_peer") ||
        get_buf(o[9], &b[9], 8, k2, 0, "t") || get_buf(o[10], &b[10], 8, n_det, 1, "chosen") ||
        get_buf(o[11], &b[11], 8, n_det * n_c, 1, "worst") ||
        get_buf(o[12], &b[12], 8, n_det, 0, "first_pair") ||
        get_buf(o[13], &b[13], 8, n_det, 0, "radii")) {
        release(b, 14);
        return NULL;
    }
    const double *radii = b[13].view.buf;
    const int64_t *first_pair = b[12].view.buf;
    const double *p = b[0].view.buf, *cand = b[1].view.buf, *cost = b[3].view.buf;
    const int64_t *ranked = b[2].view.buf, *row_start = b[5].view.buf, *dpc = b[6].view.buf;
    const uint8_t *inside = b[4].view.buf;
    const double *w_peer = b[7].view.buf, *rho_peer = b[8].view.buf, *t = b[9].view.buf;
    int64_t *chosen = b[10].view.buf;
    double *worst = b[11].view.buf;

    for (Py_ssize_t i = 0; i < n_det; i++) {
        const Py_ssize_t lo = row_start[i], hi = row_start[i + 1];
        if (lo < 0 || hi < lo || hi > n_pairs) {
            release(b, 14);
            PyErr_SetString(PyExc_IndexError, "row_start: pair range out of bounds");
            return NULL;
        }
        for (Py_ssize_t q = lo; q < hi; q++) {
            if (dpc[q] < 0 || dpc[q] >= n_cols) {
                release(b, 14);
                PyErr_SetString(PyExc_IndexError, "dpc: a column index out of range");
                return NULL;
            }
        }
        const double *pi = p + 3 * i;
        const double radius = radii[i];
        chosen[i] = -1;
        for (Py_ssize_t j = 0; j < n_c; j++) {
            const int64_t k = ranked[i * n_c + j];
            if (k < 0 || k >= n_c) {
                release(b, 14);
                PyErr_SetString(PyExc_IndexError, "ranked: a candidate index out of range");
                return NULL;
            }
            if (!isfinite(cost[i * n_c + k]) || !inside[i * n_c + k]) continue;
            const double g =
                candidate_clearance(pi, cand + (i * n_c + k) * 3, t, k_half, radius, paper,
                                    margin, dpc, lo, hi, first_pair[i], w_peer, rho_peer, 1);
            if (g > 0.0) {
                chosen[i] = k;
                break;
            }
        }
        if (chosen[i] >= 0) continue;
        for (Py_ssize_t k = 0; k < n_c; k++) {
            worst[i * n_c + k] =
                isfinite(cost[i * n_c + k])
                    ? candidate_clearance(pi, cand + (i * n_c + k) * 3, t, k_half, radius, paper,
                                          margin, dpc, lo, hi, -1, w_peer, rho_peer, 0)
                    : INFINITY;
        }
    }
    release(b, 14);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"pair_scan", pair_scan, METH_VARARGS,
     "Broad phase and straight-path clearance of every (planning drone, neighbour) pair."},
    {"images", images, METH_VARARGS, "Normalised image centres and radii of drone spheres."},
    {"predict", predict, METH_VARARGS, "Straight motion that stops at the destination."},
    {"detour_candidates", detour_candidates, METH_VARARGS, "Candidate detour velocities."},
    {"detour_search", detour_search, METH_VARARGS,
     "Per detouring drone, the cheapest candidate velocity whose path stays clear."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "flight._kernels",
    "The planner's hot loops, bit for bit the arithmetic of flight._kernels_numpy.", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__kernels(void) { return PyModule_Create(&module); }
