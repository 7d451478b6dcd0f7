/* Compiled laser kernel: the exact grid traversal of certgrid.fusion.geometry.ray_cells, the
 * once-per-scan rule of Calculus.once_per_scan and the clamped log-odds update of Bayes.add_scan.
 *
 * Every float64 operation of the numpy path is repeated here in the same order, with the same
 * operands (build with -ffp-contract=off: no fused multiply-add), so every cell is the same and
 * the maps are bit-identical.  Plain C over the CPython buffer protocol: no numpy headers, no
 * build requirement beyond a C compiler.  The Python side (certgrid.fusion.kernel) checks dtypes
 * and contiguity; this module checks the buffer sizes.
 *
 * Sonar cones (cones): a heading class's blocks in one call, tile by tile.  C does the float32
 * arithmetic of cone_blocks and the lobe models in numpy's order; the transcendental functions
 * (arctan2, tanh, log, log1p), whose results differ between libm, numpy and CPUs, are numpy's own
 * ufuncs called on the tiles (elementwise: a value does not depend on where it lies in its array).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#if defined(_MSC_VER) /* C99's restrict and GCC's always_inline, as MSVC spells them */
#define restrict __restrict
#define ALWAYS_INLINE __forceinline
#else
#define ALWAYS_INLINE inline __attribute__((always_inline))
#endif

typedef struct {
    double ox, oy, res;
    int64_t W, H;      /* grid columns and rows */
    int64_t width, pad; /* row stride and margin of the frame the cell indices are in */
} grid_t;

/* One segment's walk, as ray_cells sets it up. */
typedef struct {
    int ok;         /* touches the grid (-1: an end that is not a finite number) */
    int end_inside; /* its end point lies in the grid: its last cell is the end cell */
    int64_t steps;  /* main-axis columns after the first */
    int64_t base, step, os;
    int64_t first_other, end_other;
    double intercept, dslope;
} seg_t;

/* numpy's minimum / maximum: a NaN operand gives NaN (fmin / fmax then skip it). */
static inline double np_minimum(double a, double b) { return (isnan(a) || isnan(b)) ? NAN : (a < b ? a : b); }
static inline double np_maximum(double a, double b) { return (isnan(a) || isnan(b)) ? NAN : (a > b ? a : b); }

/* np.clip(v, lo, hi) for lo <= hi. */
static inline double np_clip(double v, double lo, double hi) {
    v = v < lo ? lo : v; /* a NaN fails both tests: it stays NaN, as in numpy */
    return v > hi ? hi : v;
}

/* The segment from (gx0, gy0), in cells from the grid's origin, to (x1, y1) in metres. */
static void seg_setup_from(const grid_t *g, double gx0, double gy0, double x1, double y1, seg_t *s) {
    const double eps = 1e-9;
    const double Wm = (double)g->W - eps, Hm = (double)g->H - eps;
    double gx1 = (x1 - g->ox) / g->res, gy1 = (y1 - g->oy) / g->res;
    if (!(isfinite(gx0) && isfinite(gy0) && isfinite(gx1) && isfinite(gy1))) {
        s->ok = -1, s->end_inside = 0; /* no walk: the caller raises */
        return;
    }
    s->end_inside = (gx1 >= 0.0) && (gx1 <= Wm) && (gy1 >= 0.0) && (gy1 <= Hm);
    /* Liang-Barsky, as _clip_segments */
    double dx = gx1 - gx0, dy = gy1 - gy0, t0 = 0.0, t1 = 1.0;
    int start_inside = (gx0 >= 0.0) && (gx0 <= Wm) && (gy0 >= 0.0) && (gy0 <= Hm);
    if (!(start_inside && s->end_inside)) {
        /* both ends inside: the clip gives t0 = 0 and t1 = 1 exactly (rounding is monotonic), no division */
        double xa = (0.0 - gx0) / dx, xb = (Wm - gx0) / dx;
        double ya = (0.0 - gy0) / dy, yb = (Hm - gy0) / dy;
        t0 = fmax(fmax(np_minimum(xa, xb), np_minimum(ya, yb)), 0.0);
        t1 = fmin(fmin(np_maximum(xa, xb), np_maximum(ya, yb)), 1.0);
    }
    s->ok = t1 >= t0;
    if (!s->ok) return;
    double ax = np_clip(gx0 + t0 * dx, 0.0, Wm), bx = np_clip(gx0 + t1 * dx, 0.0, Wm);
    double ay = np_clip(gy0 + t0 * dy, 0.0, Hm), by = np_clip(gy0 + t1 * dy, 0.0, Hm);
    int x_main = fabs(bx - ax) >= fabs(by - ay);
    double a_main = x_main ? ax : ay, b_main = x_main ? bx : by;
    double a_other = x_main ? ay : ax, b_other = x_main ? by : bx;
    /* the clipped coordinates are >= 0: truncation is their floor (and no libm call) */
    int64_t c_main = (int64_t)a_main;
    int64_t steps = llabs((int64_t)b_main - c_main);
    double span = b_main - a_main;
    int64_t d = span >= 0 ? 1 : -1;
    double slope = steps > 0 ? (b_other - a_other) / span : 0.0;
    double intercept = a_other + ((double)(c_main + (d < 0)) - a_main) * slope;
    int64_t ms = x_main ? 1 : g->width, os = x_main ? g->width : 1;
    s->steps = steps;
    s->base = (c_main + g->pad) * ms + g->pad * os;
    s->step = d * ms;
    s->os = os;
    s->first_other = (int64_t)a_other;
    s->end_other = (int64_t)b_other;
    s->intercept = intercept;
    s->dslope = (double)d * slope;
}

static void seg_setup(const grid_t *g, double x0, double y0, double x1, double y1, seg_t *s) {
    seg_setup_from(g, (x0 - g->ox) / g->res, (y0 - g->oy) / g->res, x1, y1, s);
}

/* The segment's cells in order from its start into out (room for 2 (steps + 1)); their count. */
static int64_t seg_walk(const seg_t *s, int64_t *out) {
    int64_t n = 0, steps = s->steps;
    int64_t entry = s->first_other * s->os + s->base;
    for (int64_t k = 0; k <= steps; k++) {
        int64_t other = k + 1 <= steps ? (int64_t)(s->intercept + (double)(k + 1) * s->dslope) : s->end_other;
        int64_t next = other * s->os + (k + 1) * s->step + s->base;
        int64_t change = next - s->step;
        out[n++] = entry;
        if (change != entry) out[n++] = change;
        entry = next;
    }
    return n;
}

/* The cell the walk ends in (its last cell). */
static inline int64_t seg_last(const seg_t *s) { return s->end_other * s->os + s->steps * s->step + s->base; }

static inline int64_t seg_room(const seg_t *s) { return s->ok > 0 ? 2 * (s->steps + 1) : 0; }

#define PREFETCH_CELLS (1 << 18) /* 2 MB of float64 */
#if defined(__GNUC__) || defined(__clang__)
#define PREFETCH(p) __builtin_prefetch((p), 1, 3)
#else
#define PREFETCH(p) ((void)0)
#endif

/* -- argument helpers --------------------------------------------------------------------- */

typedef struct {
    Py_buffer b[24];
    int n;
} buffers_t;

static void release(buffers_t *bs) {
    for (int i = 0; i < bs->n; i++) PyBuffer_Release(&bs->b[i]);
    bs->n = 0;
}

/* A C-contiguous buffer of exactly count items of itemsize bytes (writable if asked). */
static void *get(buffers_t *bs, PyObject *obj, Py_ssize_t count, Py_ssize_t itemsize, int writable, const char *what) {
    Py_buffer *b = &bs->b[bs->n];
    if (PyObject_GetBuffer(obj, b, (writable ? PyBUF_WRITABLE : 0) | PyBUF_C_CONTIGUOUS) < 0) return NULL;
    bs->n++;
    if (b->len != count * itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd bytes, got %zd", what, count * itemsize, b->len);
        return NULL;
    }
    return b->buf;
}

/* A C-contiguous buffer of any number of items of itemsize bytes (read-only): its items, their count in *count. */
static void *sized(buffers_t *bs, PyObject *obj, Py_ssize_t itemsize, Py_ssize_t *count) {
    Py_buffer *b = &bs->b[bs->n];
    if (PyObject_GetBuffer(obj, b, PyBUF_C_CONTIGUOUS) < 0) return NULL;
    bs->n++;
    *count = b->len / itemsize;
    return b->buf;
}

/* Whether each of the n indices lies in [0, size). */
static int within(const int32_t *index, Py_ssize_t n, Py_ssize_t size) {
    for (Py_ssize_t i = 0; i < n; i++)
        if (index[i] < 0 || index[i] >= size) return 0;
    return 1;
}

/* A bytearray of n int64 (to shrink later) or NULL. */
static PyObject *new_int64(Py_ssize_t n) { return PyByteArray_FromStringAndSize(NULL, n * (Py_ssize_t)sizeof(int64_t)); }

static int shrink(PyObject *ba, Py_ssize_t n, Py_ssize_t itemsize) { return PyByteArray_Resize(ba, n * itemsize); }

static int parse_grid(PyObject *t, grid_t *g) {
    return PyArg_ParseTuple(t, "dddLLLL;grid: (origin_x, origin_y, resolution, W, H, width, pad)", &g->ox, &g->oy,
                            &g->res, &g->W, &g->H, &g->width, &g->pad);
}

/* -- walk: ray_cells ------------------------------------------------------------------------ */

static PyObject *walk(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *ox0, *oy0, *ox1, *oy1, *ogrid;
    Py_ssize_t n;
    if (!PyArg_ParseTuple(args, "nOOOOO", &n, &ox0, &oy0, &ox1, &oy1, &ogrid)) return NULL;
    grid_t g;
    if (!parse_grid(ogrid, &g)) return NULL;
    buffers_t bs = {.n = 0};
    PyObject *ray = NULL, *cell = NULL, *last = NULL;
    seg_t *segs = NULL;
    const double *x0 = get(&bs, ox0, n, 8, 0, "x0"), *y0 = x0 ? get(&bs, oy0, n, 8, 0, "y0") : NULL;
    const double *x1 = y0 ? get(&bs, ox1, n, 8, 0, "x1") : NULL, *y1 = x1 ? get(&bs, oy1, n, 8, 0, "y1") : NULL;
    if (!y1) goto fail;
    segs = PyMem_Malloc((n ? n : 1) * sizeof(seg_t));
    if (!segs) {
        PyErr_NoMemory();
        goto fail;
    }
    Py_ssize_t room = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        seg_setup(&g, x0[i], y0[i], x1[i], y1[i], &segs[i]);
        if (segs[i].ok < 0) {
            PyErr_Format(PyExc_ValueError, "segment %zd: an end is not a finite number", i);
            goto fail;
        }
        room += seg_room(&segs[i]);
    }
    ray = new_int64(room), cell = new_int64(room), last = PyByteArray_FromStringAndSize(NULL, room);
    if (!ray || !cell || !last) goto fail;
    int64_t *r = (int64_t *)PyByteArray_AS_STRING(ray), *c = (int64_t *)PyByteArray_AS_STRING(cell);
    char *l = PyByteArray_AS_STRING(last);
    Py_ssize_t m = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        if (segs[i].ok <= 0) continue;
        int64_t k = seg_walk(&segs[i], c + m);
        for (int64_t j = 0; j < k; j++) r[m + j] = i, l[m + j] = 0;
        l[m + k - 1] = (char)segs[i].end_inside;
        m += k;
    }
    PyMem_Free(segs);
    release(&bs);
    if (shrink(ray, m, 8) < 0 || shrink(cell, m, 8) < 0 || shrink(last, m, 1) < 0) goto fail_out;
    return Py_BuildValue("(NNN)", ray, cell, last);
fail:
    PyMem_Free(segs);
    release(&bs);
fail_out:
    Py_XDECREF(ray);
    Py_XDECREF(cell);
    Py_XDECREF(last);
    return NULL;
}

/* -- ends: each beam's end point ---------------------------------------------------------------- */

/* ends(n, x, y, range, yaw, ex, ey): ex = x + range cos(yaw), ey = y + range sin(yaw), as numpy
 * computes them (libm's cos and sin, then a product and a sum, each rounded). */
static PyObject *ends(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[6];
    Py_ssize_t n;
    if (!PyArg_ParseTuple(args, "nOOOOOO", &n, &o[0], &o[1], &o[2], &o[3], &o[4], &o[5])) return NULL;
    buffers_t bs = {.n = 0};
    const double *x = get(&bs, o[0], n, 8, 0, "x"), *y = x ? get(&bs, o[1], n, 8, 0, "y") : NULL;
    const double *r = y ? get(&bs, o[2], n, 8, 0, "range") : NULL, *yaw = r ? get(&bs, o[3], n, 8, 0, "yaw") : NULL;
    double *ex = yaw ? get(&bs, o[4], n, 8, 1, "ex") : NULL, *ey = ex ? get(&bs, o[5], n, 8, 1, "ey") : NULL;
    if (!ey) {
        release(&bs);
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++) {
        double c = r[i] * cos(yaw[i]), s = r[i] * sin(yaw[i]);
        ex[i] = x[i] + c, ey[i] = y[i] + s;
    }
    Py_END_ALLOW_THREADS
    release(&bs);
    Py_RETURN_NONE;
}

/* -- scans: once per scan ---------------------------------------------------------------------- */

/* Shared by scans() and bayes(): for each scan, its hit cells and its free cells, each once (a hit
 * winning), in the order once_per_scan gives (each cell at its last traversal).  A cell is marked
 * in stamp[] with the scan's mark (one byte a cell, so the marks of a large grid stay in cache; the
 * byte after the frame holds the last scan's mark, and every 255 scans the marks are cleared); the
 * cells are found walking the scan backwards, so the first one seen is the last traversed, and each
 * list is reversed afterwards. */
typedef struct {
    const grid_t *g;
    const double *x0, *y0, *x1, *y1;
    const uint8_t *occupied;
    const int64_t *starts; /* n_scans + 1 beam offsets */
    Py_ssize_t n_scans;
    uint8_t *stamp; /* frame_size marks, then the last scan's mark */
    Py_ssize_t frame_size;
    seg_t *segs;
    int64_t *tmp; /* one ray's cells */
    int64_t tmp_room;
    int32_t *rows;  /* bayes: one ray's rows, column by column */
    int64_t *fresh; /* bayes: one ray's cells not yet updated in its scan */
} scan_ctx;

/* The scan's mark: a fresh one (the marks cleared once every 255 scans). */
static inline uint8_t next_mark(scan_ctx *cx) {
    uint8_t m = cx->stamp[cx->frame_size];
    if (m == 255) memset(cx->stamp, 0, cx->frame_size), m = 0;
    cx->stamp[cx->frame_size] = ++m;
    return m;
}

static void reverse(int64_t *a, int64_t n) {
    for (int64_t i = 0, j = n - 1; i < j; i++, j--) {
        int64_t t = a[i];
        a[i] = a[j];
        a[j] = t;
    }
}

/* Sets up the scan's segments; the room its free cells may need, -1 (no memory) or -2 (an end that is
 * not a finite number). */
static int64_t scan_setup(scan_ctx *cx, Py_ssize_t s) {
    int64_t a = cx->starts[s], b = cx->starts[s + 1], room = 0, widest = 0;
    for (int64_t i = a; i < b; i++) {
        seg_t *sg = &cx->segs[i - cx->starts[0]];
        seg_setup(cx->g, cx->x0[i], cx->y0[i], cx->x1[i], cx->y1[i], sg);
        if (sg->ok < 0) return -2;
        int64_t k = seg_room(sg);
        room += k;
        widest = k > widest ? k : widest;
    }
    if (widest > cx->tmp_room) {
        int64_t *t = PyMem_Realloc(cx->tmp, widest * sizeof(int64_t));
        if (!t) return -1;
        cx->tmp = t, cx->tmp_room = widest;
    }
    return room;
}

/* The scan's hit cells into hit, its free cells into free; their counts. */
static void scan_cells(scan_ctx *cx, Py_ssize_t s, int64_t *hit, int64_t *nhit, int64_t *free_, int64_t *nfree) {
    int64_t a = cx->starts[s], b = cx->starts[s + 1], h = 0, f = 0;
    uint8_t mark = next_mark(cx), *stamp = cx->stamp;
    seg_t *segs = cx->segs - cx->starts[0];
    for (int64_t i = b - 1; i >= a; i--) {
        if (!(segs[i].ok > 0 && segs[i].end_inside && cx->occupied[i])) continue;
        int64_t c = seg_last(&segs[i]);
        if (stamp[c] != mark) stamp[c] = mark, hit[h++] = c;
    }
    for (int64_t i = b - 1; i >= a; i--) {
        if (segs[i].ok <= 0) continue;
        int64_t k = seg_walk(&segs[i], cx->tmp);
        for (int64_t j = k - 1; j >= 0; j--) {
            int64_t c = cx->tmp[j];
            if (stamp[c] != mark) stamp[c] = mark, free_[f++] = c;
        }
    }
    reverse(hit, h);
    reverse(free_, f);
    *nhit = h, *nfree = f;
}

/* Parses (n, n_scans, x0, y0, x1, y1, occupied, starts, grid, stamp) from args[0:10]; room for
 * the segments of all beams (all_beams) or of the largest scan. */
static int scan_args(PyObject *args, int all_beams, scan_ctx *cx, grid_t *g, buffers_t *bs) {
    PyObject *o[8];
    Py_ssize_t n, ns;
    if (PyTuple_GET_SIZE(args) < 10) {
        PyErr_SetString(PyExc_TypeError, "too few arguments");
        return 0;
    }
    n = PyLong_AsSsize_t(PyTuple_GET_ITEM(args, 0));
    ns = PyLong_AsSsize_t(PyTuple_GET_ITEM(args, 1));
    if (PyErr_Occurred()) return 0;
    for (int i = 0; i < 8; i++) o[i] = PyTuple_GET_ITEM(args, 2 + i);
    if (!parse_grid(o[6], g)) return 0;
    if (ns < 0 || n < 0) {
        PyErr_SetString(PyExc_ValueError, "bad counts");
        return 0;
    }
    cx->g = g;
    cx->n_scans = ns;
    if (!(cx->x0 = get(bs, o[0], n, 8, 0, "x0")) || !(cx->y0 = get(bs, o[1], n, 8, 0, "y0")) ||
        !(cx->x1 = get(bs, o[2], n, 8, 0, "x1")) || !(cx->y1 = get(bs, o[3], n, 8, 0, "y1")) ||
        !(cx->occupied = get(bs, o[4], n, 1, 0, "occupied")) || !(cx->starts = get(bs, o[5], ns + 1, 8, 0, "starts")))
        return 0;
    Py_buffer *sb = &bs->b[bs->n];
    if (PyObject_GetBuffer(o[7], sb, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0) return 0;
    bs->n++;
    cx->stamp = sb->buf;
    cx->frame_size = sb->len - 1; /* the last byte: the last scan's mark */
    if (cx->starts[0] != 0 || cx->starts[ns] != n) {
        PyErr_SetString(PyExc_ValueError, "starts must run from 0 to the number of beams");
        return 0;
    }
    for (Py_ssize_t s = 0; s < ns; s++)
        if (cx->starts[s + 1] < cx->starts[s]) {
            PyErr_SetString(PyExc_ValueError, "starts must not decrease");
            return 0;
        }
    /* every cell index must fall inside the stamp and log-odds arrays: a walk stays in the grid's
     * columns and rows (its ends are clipped to W - 1e-9 and H - 1e-9, below W and H) but for the
     * row at a grid line, one off at most, so a margin of one cell holds every walk */
    if (g->pad < 1 || g->W < 1 || g->H < 1 || g->W > (1 << 30) || g->H > (1 << 30) || g->width < g->W + 2 * g->pad ||
        cx->frame_size < (g->H + 2 * g->pad) * g->width || !((double)g->W - 1e-9 < (double)g->W) ||
        !((double)g->H - 1e-9 < (double)g->H)) {
        PyErr_SetString(PyExc_ValueError, "stamp is smaller than the frame, or the frame has no margin");
        return 0;
    }
    Py_ssize_t room = n;
    if (!all_beams) {
        room = 0;
        for (Py_ssize_t s = 0; s < ns; s++) room = cx->starts[s + 1] - cx->starts[s] > room ? cx->starts[s + 1] - cx->starts[s] : room;
    }
    cx->segs = PyMem_Malloc((room ? room : 1) * sizeof(seg_t));
    cx->tmp = NULL, cx->tmp_room = 0;
    /* a walk has at most max(W, H) + 1 columns (its ends are clipped into the grid), two cells each */
    int64_t columns = (g->W > g->H ? g->W : g->H) + 2;
    cx->rows = PyMem_Malloc(columns * sizeof(int32_t));
    cx->fresh = PyMem_Malloc(2 * columns * sizeof(int64_t));
    if (!cx->segs || !cx->rows || !cx->fresh) {
        PyErr_NoMemory();
        return 0;
    }
    return 1;
}

static void scan_free(scan_ctx *cx) {
    PyMem_Free(cx->segs);
    PyMem_Free(cx->tmp);
    PyMem_Free(cx->rows);
    PyMem_Free(cx->fresh);
}

/* scans(n, n_scans, x0, y0, x1, y1, occupied, starts, grid, stamp)
 *   -> (hit, hit_starts, free, free_starts): int64 bytearrays, the cells of scan s at
 *      hit[hit_starts[s]:hit_starts[s + 1]] and free[free_starts[s]:free_starts[s + 1]]. */
static PyObject *scans(PyObject *self, PyObject *args) {
    (void)self;
    scan_ctx cx = {0};
    grid_t g;
    buffers_t bs = {.n = 0};
    PyObject *hit = NULL, *hoff = NULL, *free_ = NULL, *foff = NULL;
    if (!scan_args(args, 1, &cx, &g, &bs)) goto fail;
    Py_ssize_t n = cx.starts[cx.n_scans], ns = cx.n_scans;
    /* the room the free cells of all scans may need */
    int64_t room = 0;
    for (Py_ssize_t s = 0; s < ns; s++) {
        int64_t k = scan_setup(&cx, s);
        if (k < 0) {
            if (k == -1) PyErr_NoMemory();
            else PyErr_Format(PyExc_ValueError, "scan %zd: a ray's end is not a finite number", s);
            goto fail;
        }
        room += k;
    }
    hit = new_int64(n), hoff = new_int64(ns + 1), free_ = new_int64(room), foff = new_int64(ns + 1);
    if (!hit || !hoff || !free_ || !foff) goto fail;
    int64_t *h = (int64_t *)PyByteArray_AS_STRING(hit), *f = (int64_t *)PyByteArray_AS_STRING(free_);
    int64_t *ho = (int64_t *)PyByteArray_AS_STRING(hoff), *fo = (int64_t *)PyByteArray_AS_STRING(foff);
    ho[0] = fo[0] = 0;
    for (Py_ssize_t s = 0; s < ns; s++) {
        int64_t nh, nf;
        scan_cells(&cx, s, h + ho[s], &nh, f + fo[s], &nf);
        ho[s + 1] = ho[s] + nh, fo[s + 1] = fo[s] + nf;
    }
    scan_free(&cx);
    release(&bs);
    if (shrink(hit, ho[ns], 8) < 0 || shrink(free_, fo[ns], 8) < 0) goto fail_out;
    return Py_BuildValue("(NNNN)", hit, hoff, free_, foff);
fail:
    scan_free(&cx);
    release(&bs);
fail_out:
    Py_XDECREF(hit);
    Py_XDECREF(hoff);
    Py_XDECREF(free_);
    Py_XDECREF(foff);
    return NULL;
}

/* Sets up the scan's segments in cx->segs (from 0); 0, or -2 for an end that is not a finite number. */
static int scan_segments(scan_ctx *cx, Py_ssize_t s) {
    int64_t a = cx->starts[s], b = cx->starts[s + 1];
    const grid_t *g = cx->g;
    double x0 = NAN, y0 = NAN, gx0 = NAN, gy0 = NAN;
    for (int64_t i = a; i < b; i++) {
        if (cx->x0[i] != x0 || cx->y0[i] != y0) /* a scan's beams share their origin: divide once */
            x0 = cx->x0[i], y0 = cx->y0[i], gx0 = (x0 - g->ox) / g->res, gy0 = (y0 - g->oy) / g->res;
        seg_setup_from(g, gx0, gy0, cx->x1[i], cx->y1[i], &cx->segs[i - a]);
        if (cx->segs[i - a].ok < 0) return -2;
    }
    return 0;
}

/* One cell's bayes update by v: acc = clip(acc + v, lo, hi); for a part of a log (low, high given) the
 * sum unclamped and the part's clamp bounds clamped as the map would be. */
static inline int64_t bayes_cell(double *acc, double *low, double *high, int64_t c, double v, double lo, double hi) {
    if (low) {
        acc[c] += v;
        low[c] = np_clip(low[c] + v, lo, hi);
        high[c] = np_clip(high[c] + v, lo, hi);
    } else {
        acc[c] = np_clip(acc[c] + v, lo, hi);
    }
    return 1;
}

/* One ray's cells not yet marked in its scan (its segment set up by scan_segments), into cx->fresh, each
 * then marked; their count.  The ray's rows are computed first, in a loop of their own (the float64
 * expression of seg_walk, column by column); the walk then marks its cells without a branch, listing
 * those not yet marked (a mark's test, taken or not at random where rays overlap, is no branch to
 * mispredict).  acc: the array the cells will be updated in; where it is larger than a core's cache
 * (PREFETCH_CELLS), its lines are fetched ahead during the walk (in a small one that costs more than it saves). */
static inline int64_t ray_fresh(scan_ctx *cx, const seg_t *sg, uint8_t mark, const double *acc) {
    if (cx->frame_size < PREFETCH_CELLS) acc = NULL;
    uint8_t *stamp = cx->stamp;
    int32_t *rows = cx->rows;
    int64_t *fresh = cx->fresh;
    int64_t steps = sg->steps, os = sg->os, step = sg->step;
    double intercept = sg->intercept, dslope = sg->dslope;
    /* the row at the grid line after column k, (double)(k + 1) exactly (32-bit k: the loop vectorises;
     * scan_args keeps steps below 2^30) */
    for (int32_t k = 0, ks = (int32_t)steps; k < ks; k++) rows[k] = (int32_t)(intercept + (double)(k + 1) * dslope);
    rows[steps] = (int32_t)sg->end_other;
    int64_t col = sg->base, entry = sg->first_other * os + col, n = 0; /* col: the column's cell in row 0 */
    for (int64_t k = 0; k <= steps; k++) {
        col += step;
        int64_t next = (int64_t)rows[k] * os + col, change = next - step;
        /* entry, then the cell where the row changes (entry again if it does not: then marked) */
        if (acc) PREFETCH(&acc[entry]);
        int fresh_entry = stamp[entry] != mark;
        stamp[entry] = mark, fresh[n] = entry, n += fresh_entry;
        int fresh_change = stamp[change] != mark;
        stamp[change] = mark, fresh[n] = change, n += fresh_change;
        entry = next;
    }
    return n;
}

/* One scan's bayes update, fused (its segments set up by scan_segments): its hit cells updated (each once),
 * then its rays walked and each cell neither hit nor yet freed in this scan updated as free.  The
 * order of the cells does not matter here: each is updated once, by its own value. */
static int64_t bayes_scan(scan_ctx *cx, Py_ssize_t s, double *acc, double *low, double *high, double vh, double vm,
                          double lo, double hi) {
    int64_t a = cx->starts[s], b = cx->starts[s + 1], pairs = 0;
    uint8_t mark = next_mark(cx), *stamp = cx->stamp;
    const int64_t *fresh = cx->fresh;
    seg_t *segs = cx->segs;
    for (int64_t i = a; i < b; i++) {
        const seg_t *sg = &segs[i - a];
        if (!(sg->ok > 0 && sg->end_inside && cx->occupied[i])) continue;
        int64_t c = seg_last(sg);
        if (stamp[c] != mark) stamp[c] = mark, pairs += bayes_cell(acc, low, high, c, vh, lo, hi);
    }
    for (int64_t i = a; i < b; i++) {
        if (segs[i - a].ok <= 0) continue;
        int64_t n = ray_fresh(cx, &segs[i - a], mark, acc);
        for (int64_t j = 0; j < n; j++) bayes_cell(acc, low, high, fresh[j], vm, lo, hi);
        pairs += n;
    }
    return pairs;
}

/* One scan's update of sums (dempster's, fuzzy's): its hit cells (each once) gain vh in hit1 (and hit2),
 * then its cells neither hit nor yet freed gain vf in free_; the counts of both into nh, nf.  A value
 * of 0 adds nothing (a term of a mass of 0, log(1 - 0) = -0.0: numpy leaves those pairs out). */
static void sums_scan(scan_ctx *cx, Py_ssize_t s, double *free_, double vf, double *hit1, double *hit2, double vh,
                      int64_t *nh, int64_t *nf) {
    int64_t a = cx->starts[s], b = cx->starts[s + 1], h = 0, f = 0;
    uint8_t mark = next_mark(cx), *stamp = cx->stamp;
    const int64_t *fresh = cx->fresh;
    seg_t *segs = cx->segs;
    for (int64_t i = a; i < b; i++) {
        const seg_t *sg = &segs[i - a];
        if (!(sg->ok > 0 && sg->end_inside && cx->occupied[i])) continue;
        int64_t c = seg_last(sg);
        if (stamp[c] == mark) continue;
        stamp[c] = mark, h++;
        if (vh != 0.0) {
            hit1[c] += vh;
            if (hit2) hit2[c] += vh;
        }
    }
    for (int64_t i = a; i < b; i++) {
        if (segs[i - a].ok <= 0) continue;
        int64_t n = ray_fresh(cx, &segs[i - a], mark, free_);
        if (vf != 0.0)
            for (int64_t j = 0; j < n; j++) free_[fresh[j]] += vf;
        f += n;
    }
    *nh = h, *nf = f;
}

/* bayes(n, n_scans, x0, y0, x1, y1, occupied, starts, grid, stamp, acc, hit_value,
 *       miss_value, lo, hi[, low, high]) -> pairs: each scan's hit cells get acc = clip(acc + hit_value, lo, hi),
 *       its free cells acc = clip(acc + miss_value, lo, hi), per scan (the values are per scan:
 *       weight times log-odds); the number of cells updated.  With low and high (a part of a log):
 *       acc += value, unclamped, and low, high = clip(low + value, lo, hi), clip(high + value, lo, hi). */
static PyObject *bayes(PyObject *self, PyObject *args) {
    (void)self;
    scan_ctx cx = {0};
    grid_t g;
    buffers_t bs = {.n = 0};
    int64_t pairs = 0;
    Py_ssize_t nargs = PyTuple_GET_SIZE(args);
    if (nargs != 15 && nargs != 17) {
        PyErr_SetString(PyExc_TypeError, "bayes takes 15 or 17 arguments");
        return NULL;
    }
    if (!scan_args(args, 0, &cx, &g, &bs)) goto fail;
    Py_ssize_t ns = cx.n_scans;
    double *acc = get(&bs, PyTuple_GET_ITEM(args, 10), cx.frame_size, 8, 1, "acc");
    const double *vh = acc ? get(&bs, PyTuple_GET_ITEM(args, 11), ns, 8, 0, "hit_value") : NULL;
    const double *vm = vh ? get(&bs, PyTuple_GET_ITEM(args, 12), ns, 8, 0, "miss_value") : NULL;
    const double *lo = vm ? get(&bs, PyTuple_GET_ITEM(args, 13), ns, 8, 0, "lo") : NULL;
    const double *hi = lo ? get(&bs, PyTuple_GET_ITEM(args, 14), ns, 8, 0, "hi") : NULL;
    if (!hi) goto fail;
    double *low = NULL, *high = NULL;
    if (nargs == 17) {
        low = get(&bs, PyTuple_GET_ITEM(args, 15), cx.frame_size, 8, 1, "low");
        high = low ? get(&bs, PyTuple_GET_ITEM(args, 16), cx.frame_size, 8, 1, "high") : NULL;
        if (!high) goto fail;
    }
    Py_ssize_t bad = -1;
    Py_BEGIN_ALLOW_THREADS /* no Python object is touched below: other threads may run */
    for (Py_ssize_t s = 0; s < ns; s++) {
        if (scan_segments(&cx, s) < 0) {
            bad = s;
            break;
        }
        pairs += bayes_scan(&cx, s, acc, low, high, vh[s], vm[s], lo[s], hi[s]);
    }
    Py_END_ALLOW_THREADS
    if (bad >= 0) {
        PyErr_Format(PyExc_ValueError, "scan %zd: a ray's end is not a finite number", bad);
        goto fail;
    }
    scan_free(&cx);
    release(&bs);
    return PyLong_FromLongLong(pairs);
fail:
    scan_free(&cx);
    release(&bs);
    return NULL;
}

/* sums(n, n_scans, x0, y0, x1, y1, occupied, starts, grid, stamp, free_sum, free_value, hit_sum, hit_value,
 *      hit_count, free_count[, hit_sum2]): each scan's hit cells gain hit_value in hit_sum (and hit_sum2), its free
 *      cells free_value in free_sum, scan by scan (the values one a scan); each scan's numbers of hit and free
 *      cells into hit_count and free_count (int64, one a scan). */
static PyObject *sums(PyObject *self, PyObject *args) {
    (void)self;
    scan_ctx cx = {0};
    grid_t g;
    buffers_t bs = {.n = 0};
    Py_ssize_t nargs = PyTuple_GET_SIZE(args);
    if (nargs != 16 && nargs != 17) {
        PyErr_SetString(PyExc_TypeError, "sums takes 16 or 17 arguments");
        return NULL;
    }
    if (!scan_args(args, 0, &cx, &g, &bs)) goto fail;
    Py_ssize_t ns = cx.n_scans;
    double *free_ = get(&bs, PyTuple_GET_ITEM(args, 10), cx.frame_size, 8, 1, "free_sum");
    const double *vf = free_ ? get(&bs, PyTuple_GET_ITEM(args, 11), ns, 8, 0, "free_value") : NULL;
    double *hit1 = vf ? get(&bs, PyTuple_GET_ITEM(args, 12), cx.frame_size, 8, 1, "hit_sum") : NULL;
    const double *vh = hit1 ? get(&bs, PyTuple_GET_ITEM(args, 13), ns, 8, 0, "hit_value") : NULL;
    int64_t *nh = vh ? get(&bs, PyTuple_GET_ITEM(args, 14), ns, 8, 1, "hit_count") : NULL;
    int64_t *nf = nh ? get(&bs, PyTuple_GET_ITEM(args, 15), ns, 8, 1, "free_count") : NULL;
    if (!nf) goto fail;
    double *hit2 = NULL;
    if (nargs == 17 && !(hit2 = get(&bs, PyTuple_GET_ITEM(args, 16), cx.frame_size, 8, 1, "hit_sum2"))) goto fail;
    Py_ssize_t bad = -1;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t s = 0; s < ns; s++) {
        if (scan_segments(&cx, s) < 0) {
            bad = s;
            break;
        }
        sums_scan(&cx, s, free_, vf[s], hit1, hit2, vh[s], &nh[s], &nf[s]);
    }
    Py_END_ALLOW_THREADS
    if (bad >= 0) {
        PyErr_Format(PyExc_ValueError, "scan %zd: a ray's end is not a finite number", bad);
        goto fail;
    }
    scan_free(&cx);
    release(&bs);
    Py_RETURN_NONE;
fail:
    scan_free(&cx);
    release(&bs);
    return NULL;
}

/* -- sonar cones: bayes's quadratic lobe, between numpy's arctan2, tanh and log -------------------- */

static inline float clip01(float v) {
    v = v < 0.0f ? 0.0f : v;
    return v > 1.0f ? 1.0f : v;
}


/* -- sonar cones, fused: a heading class's blocks in tiles, between numpy's own loops ------------ */

/* Loops compiled for AVX-512, AVX2 and the baseline, chosen at load (the same IEEE operations in the
 * same order at every width: the same floats). */
#if defined(__GNUC__) && defined(__x86_64__) && defined(__GLIBC__) && (!defined(__clang__) || __clang_major__ >= 14)
#define CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define CLONES
#endif

/* A row's template cells j0..j1, whose flags start at KEEP[o] (a tile's raw pairs). */
typedef struct {
    Py_ssize_t row, j0, j1, o;
} piece_t;

/* dx, dy, g = (rho - R) / dr and 2 rho - 2 rho_v of one row's template cells, as cone_blocks, models._band
 * and models._twice_radial compute them (float32, their order), and whether the pair may change a sum:
 * not (g >= 1, beyond the band, or, with lobe, surely outside the lobe: behind the sensor or |v| > u tanm
 * in the frame of the reading's axis, cw = cos, sw = sin of its heading in the class).  A pair not kept
 * gives the numpy path's log-odds 0 (P = 0.5) and no evidence: g >= 1 makes every band term 0, an angle
 * past the half angle (tanm: tan of it and a margin far above float32's rounding) the lobe factor 0. */
static ALWAYS_INLINE void piece_geometry(Py_ssize_t n, const float *restrict ox, const float *restrict oy, float pxr,
                                  float pyr, float Rr, float cw, float sw, int lobe, float tanm, float inv_dr,
                                  float two_rho_v, float *restrict DX, float *restrict DY, float *restrict G,
                                  float *restrict TH, int32_t *restrict KEEP) {
    for (Py_ssize_t j = 0; j < n; j++) {
        float dx = ox[j] - pxr, dy = oy[j] - pyr;
        float xx = dx * dx, yy = dy * dy;
        float rho = sqrtf(xx + yy);
        float g = rho - Rr;
        g *= inv_dr;
        float t = rho * 2.0f;
        t -= two_rho_v;
        float u = dx * cw + dy * sw, v = dy * cw - dx * sw; /* a filter only: any rounding */
        int out = (g >= 1.0f) | (lobe & ((u < 0.0f) | (fabsf(v) > u * tanm)));
        DX[j] = dx, DY[j] = dy, G[j] = g, TH[j] = t;
        KEEP[j] = !out;
    }
}

/* The kept pairs of a piece appended at k: dx, dy, g, tanh's argument and (cells not NULL) the cell;
 * branch-free (a slot past the last one is written).  Returns the new count. */
static ALWAYS_INLINE Py_ssize_t piece_compact(Py_ssize_t n, const float *restrict DX, const float *restrict DY,
                                const float *restrict G, const float *restrict TH, const int32_t *restrict KEEP,
                                const int64_t *restrict off, int64_t b0, Py_ssize_t k, float *restrict DXc,
                                float *restrict DYc, float *restrict Gc, float *restrict THc,
                                int64_t *restrict CELLc) {
    for (Py_ssize_t j = 0; j < n; j++) {
        DXc[k] = DX[j], DYc[k] = DY[j], Gc[k] = G[j], THc[k] = TH[j];
        if (CELLc) CELLc[k] = b0 + off[j];
        k += KEEP[j];
    }
    return k;
}

#if defined(__GNUC__) && defined(__x86_64__) && (!defined(__clang__) || __clang_major__ >= 14)
#include <immintrin.h>
#define CONE_AVX512 1
#endif

/* A class's pairs being cut into batches: its arrays, the filter and where the next batch starts. */
typedef struct {
    const int64_t *blocks;
    Py_ssize_t nblocks, bi, r, j; /* the next pair: block bi, row r, template cell j */
    const float *ox, *oy, *px, *py, *R, *within, *rowv;
    const int64_t *offset, *base;
    const double *w;
    int lobe, cells; /* cells: the kept pairs' cells and weights wanted */
    float tanm, inv_dr, two_rho_v;
    Py_ssize_t T, PMAX, RAWMAX;
    float *DXr, *DYr, *Gr, *THr;                  /* a piece's raw pairs */
    float *DXc, *DYc, *Gc, *THc, *WRc, *Bc;       /* the kept pairs */
    int64_t *CELLc;                                /* their cells (evidence) */
    double *Wc;                                    /* their weights (evidence with weights) */
    int32_t *KEEP;                                 /* the batch's raw pairs' flags (0 or 1) */
    piece_t *pc;
    int np_;
    Py_ssize_t nc, raw;
} batch_t;

/* The next batch: pieces of rows (at most PMAX pairs) in block order while T kept pairs still fit. */
#define BATCH_FILL(PIECE)                                                                                            \
    b->np_ = 0, b->nc = 0, b->raw = 0;                                                                                 \
    while (b->bi < b->nblocks && b->nc + b->PMAX + 16 <= b->T && b->raw + b->PMAX <= b->RAWMAX) {                     \
        const Py_ssize_t hi = b->blocks[3 * b->bi + 1], m = b->blocks[3 * b->bi + 2], r = b->r, j = b->j;             \
        if (r >= hi || m == 0) {                                                                                       \
            if (++b->bi < b->nblocks) b->r = b->blocks[3 * b->bi], b->j = 0;                                           \
            continue;                                                                                                  \
        }                                                                                                              \
        const Py_ssize_t take = m - j < b->PMAX ? m - j : b->PMAX, nc = b->nc;                                         \
        b->pc[b->np_++] = (piece_t){r, j, j + take, b->raw};                                                           \
        const float wr = b->within[r], w2 = wr * wr; /* cos and sin of |wr| <= pi/64: 1e-8 near, a filter only */ \
        const int lobe = b->lobe && wr > -0.1f && wr < 0.1f;                                                           \
        const float cw = 1.0f - 0.5f * w2, sw = wr * (1.0f - w2 * (1.0f / 6.0f));                                    \
        const Py_ssize_t k1 = PIECE;                                                                                   \
        const float v = b->rowv[r];                                                                                    \
        for (Py_ssize_t i = nc; i < k1; i++) b->WRc[i] = wr, b->Bc[i] = v;                                             \
        if (b->cells && b->w)                                                                                          \
            for (Py_ssize_t i = nc; i < k1; i++) b->Wc[i] = b->w[r];                                                   \
        b->nc = k1, b->raw += take, b->j = j + take;                                                                   \
        if (b->j == m) b->j = 0, b->r = r + 1;                                                                         \
    }

/* A piece's pairs: their geometry and flags, then the kept ones packed (portable loops). */
static ALWAYS_INLINE Py_ssize_t piece_portable(const batch_t *b, Py_ssize_t take, Py_ssize_t r,
                                                                        Py_ssize_t j, float cw, float sw, int lobe,
                                                                        Py_ssize_t nc) {
    piece_geometry(take, b->ox + j, b->oy + j, b->px[r], b->py[r], b->R[r], cw, sw, lobe, b->tanm, b->inv_dr,
                   b->two_rho_v, b->DXr, b->DYr, b->Gr, b->THr, b->KEEP + b->raw);
    return piece_compact(take, b->DXr, b->DYr, b->Gr, b->THr, b->KEEP + b->raw, b->offset + j, b->base[r], nc, b->DXc,
                         b->DYc, b->Gc, b->THc, b->cells ? b->CELLc : NULL);
}

CLONES static void batch_fill(batch_t *b) { BATCH_FILL(piece_portable(b, take, r, j, cw, sw, lobe, nc)) }

#ifdef CONE_AVX512
/* piece_portable in AVX-512 registers, sixteen pairs at a time: piece_geometry's operations (the same IEEE
 * operations, no fused multiply-add) and the kept pairs packed straight into the tiles. */
__attribute__((target("avx512f"), always_inline)) static inline Py_ssize_t piece_avx512(
    const batch_t *b, Py_ssize_t n, Py_ssize_t r, Py_ssize_t j0, float cw_, float sw_, int lobe, Py_ssize_t k) {
    const float *ox = b->ox + j0, *oy = b->oy + j0;
    const int64_t *off = b->offset + j0;
    int32_t *KEEP = b->KEEP + b->raw;
    const __m512 pxr = _mm512_set1_ps(b->px[r]), pyr = _mm512_set1_ps(b->py[r]), Rr = _mm512_set1_ps(b->R[r]);
    const __m512 inv_dr = _mm512_set1_ps(b->inv_dr), trv = _mm512_set1_ps(b->two_rho_v), two = _mm512_set1_ps(2.0f);
    const __m512 cw = _mm512_set1_ps(cw_), sw = _mm512_set1_ps(sw_), tanm = _mm512_set1_ps(b->tanm);
    const __m512 one = _mm512_set1_ps(1.0f), zero = _mm512_setzero_ps();
    const __m512i vb = _mm512_set1_epi64(b->base[r]), absmask = _mm512_set1_epi32(0x7fffffff);
    const __m512i ones = _mm512_set1_epi32(1);
    for (Py_ssize_t j = 0; j < n; j += 16) {
        const __mmask16 live = n - j >= 16 ? (__mmask16)0xFFFF : (__mmask16)((1u << (n - j)) - 1);
        const __m512 dx = _mm512_sub_ps(_mm512_maskz_loadu_ps(live, ox + j), pxr);
        const __m512 dy = _mm512_sub_ps(_mm512_maskz_loadu_ps(live, oy + j), pyr);
        const __m512 rho = _mm512_sqrt_ps(_mm512_add_ps(_mm512_mul_ps(dx, dx), _mm512_mul_ps(dy, dy)));
        const __m512 g = _mm512_mul_ps(_mm512_sub_ps(rho, Rr), inv_dr);
        const __m512 t = _mm512_sub_ps(_mm512_mul_ps(rho, two), trv);
        __mmask16 out = _mm512_cmp_ps_mask(g, one, _CMP_GE_OQ);
        if (lobe) {
            const __m512 u = _mm512_add_ps(_mm512_mul_ps(dx, cw), _mm512_mul_ps(dy, sw));
            const __m512 v = _mm512_sub_ps(_mm512_mul_ps(dy, cw), _mm512_mul_ps(dx, sw));
            const __m512 av = _mm512_castsi512_ps(_mm512_and_si512(_mm512_castps_si512(v), absmask));
            out |= _mm512_cmp_ps_mask(u, zero, _CMP_LT_OQ) | _mm512_cmp_ps_mask(av, _mm512_mul_ps(u, tanm), _CMP_GT_OQ);
        }
        const __mmask16 m = live & (__mmask16)~out;
        _mm512_mask_storeu_epi32(KEEP + j, live, _mm512_maskz_mov_epi32(m, ones));
        if (!m) continue;
        _mm512_storeu_ps(b->DXc + k, _mm512_maskz_compress_ps(m, dx));
        _mm512_storeu_ps(b->DYc + k, _mm512_maskz_compress_ps(m, dy));
        _mm512_storeu_ps(b->Gc + k, _mm512_maskz_compress_ps(m, g));
        _mm512_storeu_ps(b->THc + k, _mm512_maskz_compress_ps(m, t));
        if (b->cells) {
            const __mmask8 m0 = (__mmask8)m, m1 = (__mmask8)(m >> 8);
            const __m512i c0 = _mm512_add_epi64(vb, _mm512_maskz_loadu_epi64((__mmask8)live, off + j));
            const __m512i c1 = _mm512_add_epi64(vb, _mm512_maskz_loadu_epi64((__mmask8)(live >> 8), off + j + 8));
            _mm512_storeu_si512((void *)(b->CELLc + k), _mm512_maskz_compress_epi64(m0, c0));
            _mm512_storeu_si512((void *)(b->CELLc + k + __builtin_popcount(m0)), _mm512_maskz_compress_epi64(m1, c1));
        }
        k += __builtin_popcount(m);
    }
    return k;
}

__attribute__((target("avx512f"))) static void batch_fill_avx512(batch_t *b) {
    BATCH_FILL(piece_avx512(b, take, r, j, cw, sw, lobe, nc))
}
#endif

/* q = clip(y / max(x, |y|, 1e-30), -limit, limit): cone_arctan_f32's argument, in its order.  A NaN x is
 * kept by the maxima as numpy keeps it; a NaN y makes q NaN either way. */
static inline float cone_q(float x, float y, float lim) {
    float ay = fabsf(y);
    float d = x < ay ? ay : x;
    d = d < 1e-30f ? 1e-30f : d;
    float q = y / d;
    q = q < -lim ? -lim : q; /* np.clip: a NaN stays NaN */
    return q > lim ? lim : q;
}

/* geometry.cone_arctan_f32(y, x, limit) of n pairs, each float32 operation in its order: poly = [limit,
 * c0 .. cK-1], Horner's rule from c[K-1] (degree 3 and 4 unrolled, so the loops vectorise). */
CLONES static void tile_cone_arctan(Py_ssize_t n, const float *restrict X, const float *restrict Y,
                                    const float *restrict poly, int K, float *restrict out) {
    const float lim = poly[0], *c = poly + 1;
    if (K == 4) {
        const float c0 = c[0], c1 = c[1], c2 = c[2], c3 = c[3];
        for (Py_ssize_t i = 0; i < n; i++) {
            float q = cone_q(X[i], Y[i], lim), s = q * q;
            float r = s * c3;
            r += c2, r *= s;
            r += c1, r *= s;
            r += c0;
            out[i] = r * q;
        }
    } else if (K == 5) {
        const float c0 = c[0], c1 = c[1], c2 = c[2], c3 = c[3], c4 = c[4];
        for (Py_ssize_t i = 0; i < n; i++) {
            float q = cone_q(X[i], Y[i], lim), s = q * q;
            float r = s * c4;
            r += c3, r *= s;
            r += c2, r *= s;
            r += c1, r *= s;
            r += c0;
            out[i] = r * q;
        }
    } else {
        for (Py_ssize_t i = 0; i < n; i++) {
            float q = cone_q(X[i], Y[i], lim), s = q * q;
            float r = s * c[K - 1];
            for (int k = K - 2; k >= 1; k--) r += c[k], r *= s;
            r += c[0];
            out[i] = r * q;
        }
    }
}

/* The quadratic lobe's odds P / (1 - P) of n kept pairs (models.p_quadratic's and models.logit's float32 operations in their order): g,
 * the class-frame angle, tanh, and per pair the reading's heading in its class (WR) and b (B). */
CLONES static void flat_odds(Py_ssize_t n, const float *restrict G, const float *restrict THETA,
                             const float *restrict TH, const float *restrict WR, const float *restrict B, float a,
                             float inv_t0, float lo, float hi, float *restrict ODDS) {
    const float na = -a;
    for (Py_ssize_t i = 0; i < n; i++) {
        float g = G[i];
        float free_ = clip01(g + 2.0f);
        free_ = free_ * free_;
        free_ *= na;
        free_ += a;
        float occ = g * g;
        occ = clip01(1.0f - occ);
        occ *= B[i];
        free_ += occ;
        float t = THETA[i] - WR[i];
        t *= inv_t0;
        t = t * t;
        float w = clip01(1.0f - t);
        w *= 1.0f - TH[i];
        free_ *= w;
        free_ += 0.5f;
        free_ = free_ < lo ? lo : free_; /* no clip: the bounds are -inf and inf */
        free_ = free_ > hi ? hi : free_;
        float odds = 1.0f - free_;
        ODDS[i] = free_ / odds;
    }
}

/* The evidence pair of [Ivanjko09] eq 17-20 of n kept pairs (models.evidence's float32 operations in
 * their order), f = k_o / 2 times occupied per pair (F), into MO and ME. */
CLONES static void flat_masses(Py_ssize_t n, const float *restrict G, const float *restrict THETA,
                               const float *restrict TH, const float *restrict WR, const float *restrict F,
                               float sq, float inv_t0, float *restrict MO, float *restrict ME) {
    const float nsq = -sq;
    for (Py_ssize_t i = 0; i < n; i++) {
        float g = G[i];
        float f_e = g * nsq;
        f_e = f_e < 0.0f ? 0.0f : f_e; /* np.clip(f_e, 0, s) */
        f_e = f_e > sq ? sq : f_e;
        f_e = f_e * f_e;
        float f_o = g * g;
        f_o = clip01(1.0f - f_o);
        f_o *= F[i];
        float t = THETA[i] - WR[i];
        t *= inv_t0;
        t = t * t;
        float a = clip01(1.0f - t);
        a *= 1.0f - TH[i];
        f_o *= a;
        f_e *= a;
        MO[i] = f_o, ME[i] = f_e;
    }
}

/* acc[base[r] + offset[j]] += (double)L (times w[r]) for every raw pair of the pieces in block order, as
 * np.add.at adds them (and into low and high): L the next kept pair's log-odds, 0 for a pair not kept
 * (the numpy path's log(1)); the number of L's not 0. */
static int64_t replay_log_odds(const piece_t *pc, int np_, const int32_t *KEEP, const float *L, const int64_t *base,
                               const int64_t *offset, const double *w, double *acc, double *low, double *high) {
    int64_t nonzero = 0;
    Py_ssize_t k = 0;
    for (int p = 0; p < np_; p++) {
        const Py_ssize_t r = pc[p].row, j0 = pc[p].j0, n = pc[p].j1 - j0;
        const int32_t *keep = KEEP + pc[p].o;
        const int64_t *off = offset + j0;
        double *ar = acc + base[r];
        const double wr = w ? w[r] : 1.0;
        for (Py_ssize_t j = 0; j < n; j++) {
            uint32_t bits; /* L[k] or +0 by a mask, no branch: the flags follow the cells' angles */
            memcpy(&bits, L + k, 4);
            bits &= (uint32_t)0 - (uint32_t)keep[j];
            float l;
            memcpy(&l, &bits, 4);
            k += keep[j];
            double v = (double)l;
            nonzero += l != 0.0f;
            if (w) v *= wr;
            ar[off[j]] += v;
            if (low) low[base[r] + off[j]] += v, high[base[r] + off[j]] += v;
        }
    }
    return nonzero;
}

/* acc[base[r] + offset[j]] += (double)L (times w[r]) for the raw pairs of the pieces, L in raw order (as
 * expand_log_odds gives it), in np.add.at's order; the number of L's not 0. */
static int64_t scatter_log_odds(const piece_t *pc, int np_, const float *L, const int64_t *base, const int64_t *offset,
                                const double *w, double *acc, double *low, double *high) {
    int64_t nonzero = 0;
    for (int p = 0; p < np_; p++) {
        const Py_ssize_t r = pc[p].row, j0 = pc[p].j0, n = pc[p].j1 - j0;
        const float *Lr = L + pc[p].o;
        const int64_t *off = offset + j0;
        double *ar = acc + base[r];
        const double wr = w ? w[r] : 1.0;
        for (Py_ssize_t j = 0; j < n; j++) {
            double v = (double)Lr[j];
            nonzero += Lr[j] != 0.0f;
            if (w) v *= wr;
            ar[off[j]] += v;
            if (low) low[base[r] + off[j]] += v, high[base[r] + off[j]] += v;
        }
    }
    return nonzero;
}

#ifdef CONE_AVX512
/* The kept pairs' log-odds L spread back to the batch's n raw pairs (0 where not kept: log(1)) in Lraw. */
__attribute__((target("avx512f"))) static void expand_log_odds(Py_ssize_t n, const int32_t *restrict KEEP,
                                                               const float *restrict L, float *restrict Lraw) {
    Py_ssize_t k = 0;
    for (Py_ssize_t i = 0; i < n; i += 16) {
        const __mmask16 live = n - i >= 16 ? (__mmask16)0xFFFF : (__mmask16)((1u << (n - i)) - 1);
        const __m512i flags = _mm512_maskz_loadu_epi32(live, KEEP + i);
        const __mmask16 m = _mm512_mask_test_epi32_mask(live, flags, flags);
        const __m512 v = _mm512_loadu_ps(L + k); /* L has 16 slots to spare */
        _mm512_mask_storeu_ps(Lraw + i, live, _mm512_maskz_expand_ps(m, v));
        k += __builtin_popcount(m);
    }
}
#endif

/* acc[CELL[i]] += (double)L[i] (times W[i]) for the n kept pairs in block order (and into low and high);
 * the number of L's not 0. */
static int64_t scatter_kept_log_odds(Py_ssize_t n, const float *L, const int64_t *CELL, const double *W, double *acc,
                                     double *low, double *high) {
    int64_t nonzero = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        double v = (double)L[i];
        nonzero += L[i] != 0.0f;
        if (W) v *= W[i];
        acc[CELL[i]] += v;
        if (low) low[CELL[i]] += v, high[CELL[i]] += v;
    }
    return nonzero;
}

/* The kept pairs' evidence as Evidence._scatter and the calculi's accumulate pick it: every pair with
 * evidence (m_o + m_e > 0, counted in *nev) adds w log(1 - m_e) to the first sum; those with m_e > 0 give
 * their cell, -m_e (float64) and weight (CA, LA, WA): the others' term, log1p(-0) w = -0, changes no sum
 * (x + -0 is x for every x), so it is neither computed nor added.  Every pair with m_o > 0 also gives its
 * cell, -m_o and weight (CB, LB, WB) and for dempster -(m_o / (1 - m_e)) (LR).  Branch-free (a slot past
 * each count is written).  Returns the first count; *nb the second. */
static Py_ssize_t flat_pick(Py_ssize_t n, const float *restrict MO, const float *restrict ME,
                            const int64_t *restrict CELL, const double *restrict W, int dempster,
                            int64_t *restrict CA, double *restrict LA, double *restrict WA, int64_t *restrict CB,
                            double *restrict LB, double *restrict LR, double *restrict WB, Py_ssize_t *nb,
                            Py_ssize_t *nev) {
    Py_ssize_t ka = 0, kb = 0, ke = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        const float f_o = MO[i], f_e = ME[i];
        const int64_t c = CELL[i];
        const double wt = W ? W[i] : 1.0;
        CA[ka] = c, LA[ka] = -(double)f_e, WA[ka] = wt;
        ka += f_e > 0.0f;
        ke += f_o + f_e > 0.0f;
        CB[kb] = c, LB[kb] = -(double)f_o, WB[kb] = wt;
        if (dempster) LR[kb] = -((double)f_o / (1.0 - (double)f_e));
        kb += f_o > 0.0f;
    }
    *nb = kb, *nev = ke;
    return ka;
}

#ifdef CONE_AVX512
/* flat_pick with AVX-512, eight pairs at a time (16 slots to spare past each count); the same values (a
 * float's conversion, negation and the float64 division are exact IEEE operations at every width). */
__attribute__((target("avx512f"))) static Py_ssize_t flat_pick_avx512(
    Py_ssize_t n, const float *restrict MO, const float *restrict ME, const int64_t *restrict CELL,
    const double *restrict W, int dempster, int64_t *restrict CA, double *restrict LA, double *restrict WA,
    int64_t *restrict CB, double *restrict LB, double *restrict LR, double *restrict WB, Py_ssize_t *nb,
    Py_ssize_t *nev) {
    Py_ssize_t ka = 0, kb = 0, ke = 0;
    const __m512 zero = _mm512_setzero_ps();
    const __m512d one = _mm512_set1_pd(1.0);
    const __m512i sign = _mm512_set1_epi64((long long)0x8000000000000000ULL);
    for (Py_ssize_t i = 0; i < n; i += 8) {
        const __mmask8 live = n - i >= 8 ? (__mmask8)0xFF : (__mmask8)((1u << (n - i)) - 1);
        const __m512 fo16 = _mm512_maskz_loadu_ps((__mmask16)live, MO + i);
        const __m512 fe16 = _mm512_maskz_loadu_ps((__mmask16)live, ME + i);
        /* m_o + m_e > 0, m_e > 0 and m_o > 0 in float32, as numpy compares them */
        const __mmask8 em = (__mmask8)_mm512_mask_cmp_ps_mask((__mmask16)live, _mm512_add_ps(fo16, fe16), zero, _CMP_GT_OQ);
        if (!em) continue; /* am and bm lie inside em */
        ke += __builtin_popcount(em);
        const __mmask8 am = (__mmask8)_mm512_mask_cmp_ps_mask((__mmask16)live, fe16, zero, _CMP_GT_OQ);
        const __mmask8 bm = (__mmask8)_mm512_mask_cmp_ps_mask((__mmask16)live, fo16, zero, _CMP_GT_OQ);
        const __m512d d = _mm512_cvtps_pd(_mm512_castps512_ps256(fo16)), e = _mm512_cvtps_pd(_mm512_castps512_ps256(fe16));
        const __m512i c = _mm512_maskz_loadu_epi64(live, CELL + i);
        const __m512d wt = W ? _mm512_maskz_loadu_pd(live, W + i) : one;
        const __m512d ne = _mm512_castsi512_pd(_mm512_xor_si512(_mm512_castpd_si512(e), sign));
        _mm512_storeu_si512((void *)(CA + ka), _mm512_maskz_compress_epi64(am, c));
        _mm512_storeu_pd(LA + ka, _mm512_maskz_compress_pd(am, ne));
        if (W) _mm512_storeu_pd(WA + ka, _mm512_maskz_compress_pd(am, wt));
        ka += __builtin_popcount(am);
        if (!bm) continue;
        const __m512d nd = _mm512_castsi512_pd(_mm512_xor_si512(_mm512_castpd_si512(d), sign));
        _mm512_storeu_si512((void *)(CB + kb), _mm512_maskz_compress_epi64(bm, c));
        _mm512_storeu_pd(LB + kb, _mm512_maskz_compress_pd(bm, nd));
        if (dempster) {
            const __m512d q = _mm512_div_pd(d, _mm512_sub_pd(one, e));
            const __m512d nq = _mm512_castsi512_pd(_mm512_xor_si512(_mm512_castpd_si512(q), sign));
            _mm512_storeu_pd(LR + kb, _mm512_maskz_compress_pd(bm, nq));
        }
        if (W) _mm512_storeu_pd(WB + kb, _mm512_maskz_compress_pd(bm, wt));
        kb += __builtin_popcount(bm);
    }
    *nb = kb, *nev = ke;
    return ka;
}
#endif

/* s[c[k]] += l[k] (times w[k]), in order, as np.add.at adds. */
static void add_at(double *s, const int64_t *c, const double *l, const double *w, Py_ssize_t n) {
    if (w)
        for (Py_ssize_t k = 0; k < n; k++) s[c[k]] += l[k] * w[k];
    else
        for (Py_ssize_t k = 0; k < n; k++) s[c[k]] += l[k];
}

/* s[c[k]] += l[k] and t[c[k]] += m[k] (times w[k]), in order, as np.add.at adds each: one pass over the
 * cells and weights for dempster's two band sums (each sum gets its terms in the same order as apart). */
static void add_at2(double *s, double *t, const int64_t *c, const double *l, const double *m, const double *w,
                    Py_ssize_t n) {
    if (w)
        for (Py_ssize_t k = 0; k < n; k++) {
            const int64_t ck = c[k];
            const double wk = w[k];
            s[ck] += l[k] * wk;
            t[ck] += m[k] * wk;
        }
    else
        for (Py_ssize_t k = 0; k < n; k++) {
            const int64_t ck = c[k];
            s[ck] += l[k];
            t[ck] += m[k];
        }
}

/* f(args...) for its side effect (out= given): 0, or -1 with the exception set. */
static int call(PyObject *f, PyObject **argv, size_t n) {
    PyObject *r = PyObject_Vectorcall(f, argv, n, NULL);
    if (!r) return -1;
    Py_DECREF(r);
    return 0;
}

/* a[:n] (a new reference). */
static PyObject *head(PyObject *a, Py_ssize_t n) {
    PyObject *stop = PyLong_FromSsize_t(n);
    if (!stop) return NULL;
    PyObject *sl = PySlice_New(NULL, stop, NULL);
    Py_DECREF(stop);
    if (!sl) return NULL;
    PyObject *v = PyObject_GetItem(a, sl);
    Py_DECREF(sl);
    return v;
}

#ifdef CONE_PROFILE
#include <time.h>
static double prof_t[8];
static double prof_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}
#define PROF(i) (t1 = prof_now(), prof_t[i] += t1 - t0, t0 = t1)
static PyObject *cone_profile(PyObject *self, PyObject *args) {
    (void)self, (void)args;
    PyObject *r = Py_BuildValue("dddddddd", prof_t[0], prof_t[1], prof_t[2], prof_t[3], prof_t[4], prof_t[5],
                                prof_t[6], prof_t[7]);
    memset(prof_t, 0, sizeof prof_t);
    return r;
}
#else
#define PROF(i) ((void)0)
#endif

enum { CONE_BAYES = 0, CONE_DEMPSTER = 1, CONE_FUZZY = 2 };
enum { ANGLE_UFUNC = 0, ANGLE_POLY = 1, ANGLE_CALL = 2 };

/* cones(kind, angle, angle_fn, tanh, log, tiles, template, rows, (need, pairs), params, sums[, simd, zeros]) -> (count,
 * pairs): the blocks (geometry._row_blocks of need and pairs) of a heading class (certgrid.fusion.kernel.cone_log_odds, cone_sums).  Its pairs go in block order, in
 * batches of at most T kept pairs (T the tiles' length): C computes each pair's geometry and keeps the
 * pairs that may change a sum; numpy's arctan2 (or the polynomial, in C), tanh and log / log1p run on the
 * whole tiles (their unused tails hold harmless values); C computes the model and adds in block order. */
static PyObject *cones(PyObject *self, PyObject *args) {
    (void)self;
    int kind, angle;
    PyObject *angle_fn, *tanh_fn, *log_fn, *tiles, *tmpl, *rowt, *oblocks, *params, *sums;
    int simd = 1, zeros = 1; /* simd 0: the portable loops only (tests); zeros 0: the sums hold no -0 */
    if (!PyArg_ParseTuple(args, "iiOOOO!O!O!OO!O!|pp", &kind, &angle, &angle_fn, &tanh_fn, &log_fn, &PyTuple_Type,
                          &tiles, &PyTuple_Type, &tmpl, &PyTuple_Type, &rowt, &oblocks, &PyTuple_Type, &params,
                          &PyTuple_Type, &sums, &simd, &zeros))
        return NULL;
    const Py_ssize_t nsums = PyTuple_GET_SIZE(sums);
    const int sums_ok = kind == CONE_BAYES ? (nsums == 1 || nsums == 3) : nsums == (kind == CONE_DEMPSTER ? 3 : 2);
    if (kind < 0 || kind > 2 || angle < 0 || angle > 2 || !sums_ok || PyTuple_GET_SIZE(tiles) != 5 ||
        PyTuple_GET_SIZE(tmpl) != 3 || PyTuple_GET_SIZE(rowt) != 7 ||
        PyTuple_GET_SIZE(params) != (kind == CONE_BAYES ? 8 : 5)) {
        PyErr_SetString(PyExc_ValueError, "cones: bad kind, angle or tuple sizes");
        return NULL;
    }
    double prm[8];
    for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(params); i++) {
        prm[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(params, i));
        if (prm[i] == -1.0 && PyErr_Occurred()) return NULL;
    }
    const int evidence = kind != CONE_BAYES;
    buffers_t bs = {.n = 0};
    piece_t *pc = NULL;
    void *scratch = NULL;
    int64_t *blocks = NULL;
    int64_t count = 0;
    /* tiles: dx, dy, theta, th (float32, T each) and lg (float64, 3 T + 48: evidence's logs) */
    PyObject **tl = &PyTuple_GET_ITEM(tiles, 0);
    Py_buffer *b = &bs.b[bs.n];
    if (PyObject_GetBuffer(tl[0], b, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0) return NULL;
    bs.n++;
    const Py_ssize_t T = b->len / 4;
    float *DXc = b->buf;
    float *DYc = get(&bs, tl[1], T, 4, 1, "dy");
    float *THETAc = DYc ? get(&bs, tl[2], T, 4, 1, "theta") : NULL;
    float *THc = THETAc ? get(&bs, tl[3], T, 4, 1, "th") : NULL;
    double *LG = THc && evidence ? get(&bs, tl[4], 3 * T + 48, 8, 1, "lg") : NULL; /* 16 spare a list */
    if (!THc || (evidence && !LG)) goto fail;
    if (T < 64) {
        PyErr_SetString(PyExc_ValueError, "cones: tiles of at least 64 pairs");
        goto fail;
    }
    /* template: ox, oy (float32), offset (int64), M cells */
    PyObject **tp = &PyTuple_GET_ITEM(tmpl, 0);
    b = &bs.b[bs.n];
    if (PyObject_GetBuffer(tp[0], b, PyBUF_C_CONTIGUOUS) < 0) goto fail;
    bs.n++;
    const Py_ssize_t M = b->len / 4;
    const float *ox = b->buf, *oy = get(&bs, tp[1], M, 4, 0, "oy");
    const int64_t *offset = oy ? get(&bs, tp[2], M, 8, 0, "offset") : NULL;
    if (!offset) goto fail;
    /* rows: px, py, within, base, R, bo / fo, weight or None */
    PyObject **rw = &PyTuple_GET_ITEM(rowt, 0);
    b = &bs.b[bs.n];
    if (PyObject_GetBuffer(rw[0], b, PyBUF_C_CONTIGUOUS) < 0) goto fail;
    bs.n++;
    const Py_ssize_t rows = b->len / 4;
    const float *px = b->buf, *py = get(&bs, rw[1], rows, 4, 0, "py");
    const float *within = py ? get(&bs, rw[2], rows, 4, 0, "within") : NULL;
    const int64_t *base = within ? get(&bs, rw[3], rows, 8, 0, "base") : NULL;
    const float *R = base ? get(&bs, rw[4], rows, 4, 0, "R") : NULL;
    const float *rowv = R ? get(&bs, rw[5], rows, 4, 0, "row value") : NULL;
    if (!rowv) goto fail;
    const double *w = NULL;
    if (rw[6] != Py_None && !(w = get(&bs, rw[6], rows, 8, 0, "weight"))) goto fail;
    /* blocks: (need, pairs), cut as geometry._row_blocks cuts them */
    Py_ssize_t block_pairs;
    PyObject *oneed;
    if (!PyArg_ParseTuple(oblocks, "On;blocks: (need, pairs)", &oneed, &block_pairs)) goto fail;
    const int64_t *need = get(&bs, oneed, rows, 8, 0, "need");
    if (!need) goto fail;
    if (block_pairs < 1) {
        PyErr_SetString(PyExc_ValueError, "cones: blocks of at least one pair");
        goto fail;
    }
    blocks = PyMem_Malloc((size_t)(rows + 1) * 3 * sizeof(int64_t));
    if (!blocks) {
        PyErr_NoMemory();
        goto fail;
    }
    Py_ssize_t nblocks = 0;
    int64_t total = 0;
    for (Py_ssize_t lo = 0; lo < rows;) {
        const int64_t n0 = need[lo] > 1 ? need[lo] : 1, q0 = block_pairs / n0;
        Py_ssize_t hi = lo + (q0 > 1 ? q0 : 1);
        hi = hi < rows ? hi : rows;
        const int64_t n1 = need[hi - 1] > 1 ? need[hi - 1] : 1, q1 = block_pairs / n1;
        hi = lo + (q1 > 1 ? q1 : 1) < hi ? lo + (q1 > 1 ? q1 : 1) : hi;
        blocks[3 * nblocks] = lo, blocks[3 * nblocks + 1] = hi, blocks[3 * nblocks + 2] = need[hi - 1];
        total += (hi - lo) * need[hi - 1];
        nblocks++, lo = hi;
    }
    /* sums: float64 accumulators of one size */
    double *acc[3] = {NULL, NULL, NULL};
    Py_ssize_t size = 0;
    for (Py_ssize_t i = 0; i < nsums; i++) {
        b = &bs.b[bs.n];
        if (PyObject_GetBuffer(PyTuple_GET_ITEM(sums, i), b, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0) goto fail;
        bs.n++;
        if (i == 0) size = b->len / 8;
        if (b->len != size * 8) {
            PyErr_SetString(PyExc_ValueError, "cones: the sums must be float64 arrays of one size");
            goto fail;
        }
        acc[i] = b->buf;
    }
    /* every block inside the rows and the template, every cell inside the sums */
    for (Py_ssize_t k = 0; k < nblocks; k++) {
        const int64_t lo = blocks[3 * k], hi = blocks[3 * k + 1], m = blocks[3 * k + 2];
        if (lo < 0 || hi < lo || hi > rows || m < 0 || m > M) {
            PyErr_SetString(PyExc_ValueError, "cones: a block lies outside the rows or the template");
            goto fail;
        }
        int64_t omin = 0, omax = 0;
        for (int64_t j = 0; j < m; j++) omin = offset[j] < omin ? offset[j] : omin, omax = offset[j] > omax ? offset[j] : omax;
        for (int64_t r = lo; r < hi && m; r++)
            if (base[r] + omin < 0 || base[r] + omax >= size) {
                PyErr_SetString(PyExc_ValueError, "a cone's cell lies outside the grid's frame");
                goto fail;
            }
    }
    int K = 0;
    const float *poly = NULL;
    if (angle == ANGLE_POLY) {
        b = &bs.b[bs.n];
        if (PyObject_GetBuffer(angle_fn, b, PyBUF_C_CONTIGUOUS) < 0) goto fail;
        bs.n++;
        K = (int)(b->len / 4) - 1;
        poly = b->buf;
        if (K < 1) {
            PyErr_SetString(PyExc_ValueError, "cones: the polynomial needs a limit and a coefficient");
            goto fail;
        }
    }
    /* scratch: a piece's raw pairs (PMAX), the batch's flags (RAWMAX) and pieces, the kept pairs' g, heading,
     * row value, cells and weights (T) and evidence's lists (T + 16 each) */
    const Py_ssize_t PMAX = T / 4 < 512 ? T / 4 : 512, RAWMAX = 4 * T, T16 = evidence ? T + 16 : 0;
    pc = PyMem_Malloc((size_t)(RAWMAX + 1) * sizeof(piece_t));
    const size_t floats = 4 * (size_t)(PMAX + 16) + 3 * (size_t)T + (size_t)(RAWMAX + 16);
    const size_t bytes = 4 * (size_t)(RAWMAX + PMAX + 32);
    const size_t wide = 2 * (size_t)T + 4 * (size_t)T16; /* 8-byte slots */
    scratch = PyMem_Malloc(8 * wide + 4 * floats + bytes);
    if (!pc || !scratch) {
        PyErr_NoMemory();
        goto fail;
    }
    int64_t *CELLc = scratch, *CA = CELLc + T, *CB = CA + T16;
    double *Wc = (double *)(CB + T16), *WA = Wc + T, *WB = WA + T16;
    float *DXr = (float *)(WB + T16), *DYr = DXr + PMAX + 16, *Gr = DYr + PMAX + 16, *THr = Gr + PMAX + 16;
    float *Gc = THr + PMAX + 16, *WRc = Gc + T, *Bc = WRc + T;
    float *Lraw = Bc + T; /* bayes's log-odds in raw order */
    int32_t *KEEP = (int32_t *)(Lraw + RAWMAX + 16);
#ifdef CONE_AVX512
    const int avx512 = simd && __builtin_cpu_supports("avx512f");
#else
    const int avx512 = 0;
    (void)simd;
#endif
    const float two_rho_v = (float)prm[3], inv_dr = (float)prm[1], inv_t0 = (float)prm[2];
    const double tanm_ = kind == CONE_BAYES ? prm[7] : prm[4];
    const int lobe = tanm_ > 0.0;
    const float tanm = (float)tanm_;
    /* Bayes: a pair not kept adds +0, which changes only a -0 (to +0); where the caller knows the sums hold
     * no -0 (zeros 0; none can arise: x + y is -0 only for two -0s) those adds are left out */
    const int negzero = kind == CONE_BAYES && zeros;
#ifdef CONE_PROFILE
    double t0 = prof_now(), t1;
#endif
    batch_t bt = {.blocks = blocks, .nblocks = nblocks, .bi = 0, .r = nblocks ? blocks[0] : 0, .j = 0, .ox = ox,
                  .oy = oy, .px = px, .py = py, .R = R, .within = within, .rowv = rowv,
                  .offset = offset, .base = base, .w = w, .lobe = lobe, .cells = evidence || !negzero, .tanm = tanm,
                  .inv_dr = inv_dr, .two_rho_v = two_rho_v, .T = T, .PMAX = PMAX, .RAWMAX = RAWMAX, .DXr = DXr,
                  .DYr = DYr, .Gr = Gr, .THr = THr, .DXc = DXc, .DYc = DYc, .Gc = Gc, .THc = THc, .WRc = WRc,
                  .Bc = Bc, .CELLc = CELLc, .Wc = Wc, .KEEP = KEEP, .pc = pc};
    for (;;) {
#ifdef CONE_AVX512
        if (avx512)
            batch_fill_avx512(&bt);
        else
#endif
            batch_fill(&bt);
        const int np_ = bt.np_;
        const Py_ssize_t nc = bt.nc;
        if (np_ == 0) break;
        PROF(0);
        if (nc > 0) {
            for (Py_ssize_t i = nc; i < T; i++) DXc[i] = 1.0f, DYc[i] = 0.0f, THc[i] = 0.0f; /* harmless tails */
            if (angle == ANGLE_POLY) {
                tile_cone_arctan(nc, DXc, DYc, poly, K, THETAc);
            } else if (angle == ANGLE_UFUNC) {
                PyObject *av[3] = {tl[1], tl[0], tl[2]}; /* arctan2(dy, dx, out=theta) */
                if (call(angle_fn, av, 3) < 0) goto fail;
            } else {
                PyObject *av[2] = {tl[1], tl[0]};
                PyObject *res = PyObject_Vectorcall(angle_fn, av, 2, NULL);
                if (!res) goto fail;
                Py_buffer rb;
                int ok = PyObject_GetBuffer(res, &rb, PyBUF_C_CONTIGUOUS) == 0;
                Py_DECREF(res);
                if (!ok) goto fail;
                if (rb.len != T * 4) {
                    PyBuffer_Release(&rb);
                    PyErr_SetString(PyExc_ValueError, "cones: the angle function gave the wrong size");
                    goto fail;
                }
                memcpy(THETAc, rb.buf, (size_t)nc * 4);
                PyBuffer_Release(&rb);
            }
            PROF(2);
            PyObject *tv[2] = {tl[3], tl[3]}; /* tanh(th, out=th) */
            if (call(tanh_fn, tv, 2) < 0) goto fail;
            PROF(3);
        }
        if (kind == CONE_BAYES) {
            if (nc > 0) {
                const int clip = prm[6] != 0.0;
                const float lo = clip ? (float)prm[4] : -INFINITY, hi = clip ? (float)prm[5] : INFINITY;
                flat_odds(nc, Gc, THETAc, THc, WRc, Bc, (float)prm[0], inv_t0, lo, hi, DXc); /* tail: 1 */
                PROF(4);
                PyObject *lv[2] = {tl[0], tl[0]}; /* log(odds, out=odds) */
                if (call(log_fn, lv, 2) < 0) goto fail;
                PROF(5);
            }
            if (!negzero)
                count += scatter_kept_log_odds(nc, DXc, CELLc, w ? Wc : NULL, acc[0], acc[1], acc[2]);
            else
#ifdef CONE_AVX512
            if (avx512) {
                expand_log_odds(bt.raw, KEEP, DXc, Lraw);
                count += scatter_log_odds(pc, np_, Lraw, base, offset, w, acc[0], acc[1], acc[2]);
            } else
#endif
                count += replay_log_odds(pc, np_, KEEP, DXc, base, offset, w, acc[0], acc[1], acc[2]);
            PROF(6);
        } else if (nc > 0) {
            Py_ssize_t nb = 0, ne = 0;
            const int dempster = kind == CONE_DEMPSTER;
            flat_masses(nc, Gc, THETAc, THc, WRc, Bc, (float)prm[0], inv_t0, DXc, DYc);
            PROF(4);
            Py_ssize_t na =
#ifdef CONE_AVX512
                avx512 ? flat_pick_avx512(nc, DXc, DYc, CELLc, w ? Wc : NULL, dempster, CA, LG, WA, CB, LG + T + 16,
                                          LG + 2 * T + 32, WB, &nb, &ne) :
#endif
                       flat_pick(nc, DXc, DYc, CELLc, w ? Wc : NULL, dempster, CA, LG, WA, CB, LG + T + 16,
                                 LG + 2 * T + 32, WB, &nb, &ne);
            PROF(7);
            memmove(LG + na, LG + T + 16, (size_t)nb * sizeof(double));
            if (dempster) memmove(LG + na + nb, LG + 2 * T + 32, (size_t)nb * sizeof(double));
            PyObject *lg = head(tl[4], na + (dempster ? 2 : 1) * nb);
            if (!lg) goto fail;
            PyObject *lv[2] = {lg, lg}; /* log1p(-m, out=...) */
            int bad = call(log_fn, lv, 2);
            Py_DECREF(lg);
            if (bad < 0) goto fail;
            PROF(5);
            add_at(acc[0], CA, LG, w ? WA : NULL, na);
            if (dempster)
                add_at2(acc[1], acc[2], CB, LG + na, LG + na + nb, w ? WB : NULL, nb);
            else
                add_at(acc[1], CB, LG + na, w ? WB : NULL, nb);
            count += ne;
            PROF(6);
        }
    }
    PyMem_Free(pc);
    PyMem_Free(scratch);
    PyMem_Free(blocks);
    release(&bs);
    return Py_BuildValue("LL", (long long)count, (long long)total);
fail:
    PyMem_Free(pc);
    PyMem_Free(scratch);
    PyMem_Free(blocks);
    release(&bs);
    return NULL;
}

/* -- sonar cones: the readings of a group in heading-class order (geometry.cone_classes) ---------- */

/* The readings' order by key (22 bits: heading class << 16 | quantised reach), ties in reading order: two
 * stable counting sorts of 11 bits (LSD radix), the same order as numpy's stable sort by reach, then by class. */
static void key_order(Py_ssize_t n, const uint32_t *key, uint32_t *idx1, uint32_t *key1, int64_t *order) {
    int64_t cnt[2048];
    memset(cnt, 0, sizeof cnt);
    for (Py_ssize_t i = 0; i < n; i++) cnt[key[i] & 2047]++;
    for (int64_t k = 0, at = 0; k < 2048; k++) {
        const int64_t c = cnt[k];
        cnt[k] = at, at += c;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        const int64_t at = cnt[key[i] & 2047]++;
        idx1[at] = (uint32_t)i, key1[at] = key[i];
    }
    memset(cnt, 0, sizeof cnt);
    for (Py_ssize_t i = 0; i < n; i++) cnt[key[i] >> 11]++;
    for (int64_t k = 0, at = 0; k < 2048; k++) {
        const int64_t c = cnt[k];
        cnt[k] = at, at += c;
    }
    for (Py_ssize_t i = 0; i < n; i++) order[cnt[key1[i] >> 11]++] = idx1[i];
}

/* cone_rows(n, sx, sy, yaw, reach, (origin_x, origin_y, res, wp, pad, pi, width), cos, sin, order, base, px, py,
 * within, cells, counts, scratch) -> whether it ran: geometry._class_rows's numpy operations in C (the same
 * float64 operations in the same order), the readings sorted by heading class, then by reach quantised to 16
 * bits (numpy's two stable sorts: the same order); counts (64, zeroed here) gets each class's readings.  False where a value lies
 * outside the domain these loops cover (not finite, a negative reach, a cell index past 2^52): numpy's path runs.
 * scratch: at least 40 n bytes, 8-byte aligned. */
static PyObject *cone_rows(PyObject *self, PyObject *args) {
    (void)self;
    Py_ssize_t n;
    PyObject *o[14];
    double gox, goy, res, pi, width;
    long long wp, pad;
    if (!PyArg_ParseTuple(args, "nOOOO(dddLLdd)OOOOOOOOOO", &n, &o[0], &o[1], &o[2], &o[3], &gox, &goy, &res, &wp,
                          &pad, &pi, &width, &o[4], &o[5], &o[6], &o[7], &o[8], &o[9], &o[10], &o[11], &o[12], &o[13]))
        return NULL;
    buffers_t bs = {.n = 0};
    const int nc = 64;
    const double *sx = get(&bs, o[0], n, 8, 0, "sx"), *sy = sx ? get(&bs, o[1], n, 8, 0, "sy") : NULL;
    const double *yaw = sy ? get(&bs, o[2], n, 8, 0, "yaw") : NULL, *reach = yaw ? get(&bs, o[3], n, 8, 0, "reach") : NULL;
    const double *cs = reach ? get(&bs, o[4], nc, 8, 0, "cos") : NULL, *sn = cs ? get(&bs, o[5], nc, 8, 0, "sin") : NULL;
    int64_t *order = sn ? get(&bs, o[6], n, 8, 1, "order") : NULL, *base = order ? get(&bs, o[7], n, 8, 1, "base") : NULL;
    float *px = base ? get(&bs, o[8], n, 4, 1, "px") : NULL, *py = px ? get(&bs, o[9], n, 4, 1, "py") : NULL;
    float *within = py ? get(&bs, o[10], n, 4, 1, "within") : NULL;
    double *cells = within ? get(&bs, o[11], n, 8, 1, "cells") : NULL;
    int64_t *counts = cells ? get(&bs, o[12], nc, 8, 1, "counts") : NULL;
    Py_buffer *sb = &bs.b[bs.n];
    if (!counts || PyObject_GetBuffer(o[13], sb, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0) {
        release(&bs);
        return NULL;
    }
    bs.n++;
    if (sb->len < 40 * n || ((uintptr_t)sb->buf & 7) || n >= ((Py_ssize_t)1 << 31)) {
        release(&bs);
        PyErr_SetString(PyExc_ValueError, "cone_rows: scratch of at least 40 n bytes, 8-byte aligned, n < 2^31");
        return NULL;
    }
    /* scratch: the values in reading order (base, reach; px, py, within), then the sort's keys and indices */
    int64_t *B = sb->buf;
    double *C = (double *)(B + n);
    float *PX = (float *)(C + n), *PY = PX + n, *WI = PY + n;
    uint32_t *key = (uint32_t *)(WI + n), *idx1 = key + n, *key1 = idx1 + n;
    int ok = 1;
    const double lim = 4503599627370496.0; /* 2^52 */
    Py_BEGIN_ALLOW_THREADS
    for (int k = 0; k < nc; k++) counts[k] = 0;
    double top = 0.0;
    for (Py_ssize_t i = 0; i < n; i++) {
        const double c = reach[i] / res, gx = (sx[i] - gox) / res, gy = (sy[i] - goy) / res, t = (yaw[i] + pi) / width;
        if (!(c >= 0.0 && c <= DBL_MAX) || !(fabs(gx) < lim) || !(fabs(gy) < lim) || !(fabs(t) < lim)) {
            ok = 0;
            break;
        }
        C[i] = c;
        top = c > top ? c : top;
        const double ci = floor(gy), cj = floor(gx);
        const double fx = (gx - cj) * res, fy = (gy - ci) * res;
        B[i] = ((int64_t)ci + pad) * wp + ((int64_t)cj + pad);
        const double whole = floor(t);
        WI[i] = (float)((t - whole - 0.5) * width);
        const int64_t r = (int64_t)whole % nc;
        const int h = (int)(r < 0 ? r + nc : r);
        key[i] = (uint32_t)h << 16;
        counts[h]++;
        PX[i] = (float)(fx * cs[h] + fy * sn[h]);
        PY[i] = (float)(fy * cs[h] - fx * sn[h]);
    }
    if (ok) {
        if (top > 0.0) {
            const double scale = 65535.0 / top;
            for (Py_ssize_t i = 0; i < n; i++) key[i] |= (uint16_t)(C[i] * scale);
        }
        key_order(n, key, idx1, key1, order);
        for (Py_ssize_t j = 0; j < n; j++) {
            const int64_t i = order[j];
            base[j] = B[i], cells[j] = C[i], px[j] = PX[i], py[j] = PY[i], within[j] = WI[i];
        }
    }
    Py_END_ALLOW_THREADS
    release(&bs);
    return PyBool_FromLong(ok);
}

/* cone_needs(cells, starts, leasts, need): for each class c (rows starts[c]:starts[c + 1] of the float64 reaches
 * cells, its template's nondecreasing least distances leasts[c]), each row's template cells needed: the running
 * maximum of searchsorted(least, cells[r], "right") (geometry.cone_classes), by one merge a class (a running
 * maximum never goes back, so the count of least <= cell only needs extending).  The reaches hold no NaN. */
static PyObject *cone_needs(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *ocells, *ostarts, *leasts, *oneed;
    if (!PyArg_ParseTuple(args, "OOO!O", &ocells, &ostarts, &PyTuple_Type, &leasts, &oneed)) return NULL;
    buffers_t bs = {.n = 0};
    Py_ssize_t n;
    const Py_ssize_t nc = PyTuple_GET_SIZE(leasts);
    const double *cells = sized(&bs, ocells, 8, &n);
    if (!cells) return NULL;
    const int64_t *starts = get(&bs, ostarts, nc + 1, 8, 0, "starts");
    int64_t *need = starts ? get(&bs, oneed, n, 8, 1, "need") : NULL;
    if (!need) {
        release(&bs);
        return NULL;
    }
    if (nc >= 0 && (starts[0] != 0 || starts[nc] != n)) goto bad;
    for (Py_ssize_t c = 0; c < nc; c++)
        if (starts[c + 1] < starts[c]) goto bad;
    for (Py_ssize_t c = 0; c < nc; c++) {
        Py_buffer lb;
        if (PyObject_GetBuffer(PyTuple_GET_ITEM(leasts, c), &lb, PyBUF_C_CONTIGUOUS) < 0) {
            release(&bs);
            return NULL;
        }
        const double *least = lb.buf;
        const int64_t M = lb.len / 8;
        int64_t j = 0;
        for (int64_t r = starts[c]; r < starts[c + 1]; r++) {
            const double v = cells[r];
            while (j < M && least[j] <= v) j++;
            need[r] = j;
        }
        PyBuffer_Release(&lb);
    }
    release(&bs);
    Py_RETURN_NONE;
bad:
    release(&bs);
    PyErr_SetString(PyExc_ValueError, "cone_needs: the classes' rows must be consecutive and cover the reaches");
    return NULL;
}

/* numpy's (a + pi) % tau - pi (npy_divmod: fmod, then tau added to a remainder of the other sign, +0 for a
 * zero one), tau > 0.  For x = a + pi in [0, 2 tau) fmod is x or x - tau (exact: Sterbenz), for x in (-tau, 0)
 * x itself: no call; fmod (exact in any C library) elsewhere. */
static inline double np_wrap(double a, double pi, double tau) {
    const double x = a + pi;
    double m;
    if (x >= 0.0 && x < tau)
        m = x;
    else if (x >= tau && x < 2.0 * tau)
        m = x - tau;
    else if (x < 0.0 && x > -tau)
        m = x;
    else
        m = fmod(x, tau);
    if (m != 0.0) {
        if (m < 0.0) m += tau; /* tau > 0: the signs differ */
    } else
        m = 0.0; /* copysign(0, tau) */
    return m - pi;
}

/* origins(n, rx, ry, ryaw, sensor, mx, my, sx, sy) -> whether it ran: each reading's sensor origin, pipeline._place's
 * rx + c mx - s my, ry + s mx + c my (c, s the cosine and sine of ryaw as cos_sin takes them; mx, my the
 * mount of the reading's sensor, int32 indices into the tables).  False where a yaw is not finite (numpy's path:
 * the C library's cos and sin are checked against numpy's on finite angles, kernel.same_trig). */
static PyObject *origins(PyObject *self, PyObject *args) {
    (void)self;
    Py_ssize_t n;
    PyObject *o[8];
    if (!PyArg_ParseTuple(args, "nOOOOOOOO", &n, &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7])) return NULL;
    buffers_t bs = {.n = 0};
    Py_ssize_t ns;
    const double *mx = sized(&bs, o[4], 8, &ns);
    if (!mx) return NULL;
    const double *my = get(&bs, o[5], ns, 8, 0, "my");
    const double *rx = my ? get(&bs, o[0], n, 8, 0, "rx") : NULL, *ry = rx ? get(&bs, o[1], n, 8, 0, "ry") : NULL;
    const double *ryaw = ry ? get(&bs, o[2], n, 8, 0, "ryaw") : NULL;
    const int32_t *sensor = ryaw ? get(&bs, o[3], n, 4, 0, "sensor") : NULL;
    double *sx = sensor ? get(&bs, o[6], n, 8, 1, "sx") : NULL, *sy = sx ? get(&bs, o[7], n, 8, 1, "sy") : NULL;
    if (!sy) {
        release(&bs);
        return NULL;
    }
    if (!within(sensor, n, ns)) {
        release(&bs);
        PyErr_SetString(PyExc_ValueError, "origins: a sensor index outside the tables");
        return NULL;
    }
    int ok = 1;
    Py_BEGIN_ALLOW_THREADS
    /* pipeline.cos_sin: once a run of equal values (== : 0 and -0 are one run) where the runs are fewer than
     * half the values (readers.base.equal_runs), else value by value */
    Py_ssize_t runs = n > 0;
    for (Py_ssize_t i = 1; i < n; i++) runs += ryaw[i] != ryaw[i - 1];
    const int by_run = n >= 2 && 2 * runs <= n;
    double c = 0.0, sn = 0.0;
    for (Py_ssize_t i = 0; i < n; i++) {
        const double a = ryaw[i];
        if (!isfinite(a)) {
            ok = 0;
            break;
        }
        if (i == 0 || !by_run || a != ryaw[i - 1]) c = cos(a), sn = sin(a);
        const double x = mx[sensor[i]], y = my[sensor[i]];
        sx[i] = rx[i] + c * x - sn * y;
        sy[i] = ry[i] + sn * x + c * y;
    }
    Py_END_ALLOW_THREADS
    release(&bs);
    return PyBool_FromLong(ok);
}

/* headings(idx, ryaw, sensor, myaw, bearing, out, pi, tau): out[j] = np_wrap(ryaw[i] + myaw[sensor[i]] + bearing[i])
 * for i = idx[j] (pipeline._place's beam headings; bearing float32, as a float64). */
static PyObject *headings(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[6];
    double pi, tau;
    if (!PyArg_ParseTuple(args, "OOOOOOdd", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &pi, &tau)) return NULL;
    if (!(tau > 0.0 && tau <= DBL_MAX)) {
        PyErr_SetString(PyExc_ValueError, "headings: a positive finite period");
        return NULL;
    }
    buffers_t bs = {.n = 0};
    Py_ssize_t m, n = 0, ns = 0;
    const int64_t *idx = sized(&bs, o[0], 8, &m);
    const double *ryaw = idx ? sized(&bs, o[1], 8, &n) : NULL;
    const int32_t *sensor = ryaw ? get(&bs, o[2], n, 4, 0, "sensor") : NULL;
    const double *myaw = sensor ? sized(&bs, o[3], 8, &ns) : NULL;
    const float *bearing = myaw ? get(&bs, o[4], n, 4, 0, "bearing") : NULL;
    double *out = bearing ? get(&bs, o[5], m, 8, 1, "out") : NULL;
    if (!out) {
        release(&bs);
        return NULL;
    }
    int ok = within(sensor, n, ns);
    for (Py_ssize_t j = 0; j < m && ok; j++) ok = idx[j] >= 0 && idx[j] < n;
    if (!ok) {
        release(&bs);
        PyErr_SetString(PyExc_ValueError, "headings: an index outside the readings or the table");
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t j = 0; j < m; j++) {
        const Py_ssize_t i = idx[j];
        out[j] = np_wrap(ryaw[i] + myaw[sensor[i]] + (double)bearing[i], pi, tau);
    }
    Py_END_ALLOW_THREADS
    release(&bs);
    Py_RETURN_NONE;
}

/* range_flags(r, inside, sensor, rmin, rmax, clear, rmax_out, beyond, keep, of_sensor) -> (below, beyond, dropped)
 * or None: pipeline._checked's range checks in one pass (comparisons of the float32 ranges with their sensor's
 * float32 limits: numpy's booleans): rmax_out the reading's max range, beyond its no-returns (inside the pose span,
 * not below min range, at or beyond max range), keep the readings kept (no-returns only where the sensor clears),
 * of_sensor each sensor's readings (np.bincount); the numbers below min range, beyond and no-returns dropped.
 * None (nothing counted) for a sensor index outside the tables: numpy's path. */
static PyObject *range_flags(PyObject *self, PyObject *args) {
    (void)self;
    PyObject *o[10];
    if (!PyArg_ParseTuple(args, "OOOOOOOOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7], &o[8], &o[9]))
        return NULL;
    buffers_t bs = {.n = 0};
    Py_ssize_t n, ns = 0;
    const float *r = sized(&bs, o[0], 4, &n);
    const float *rmin = r ? sized(&bs, o[3], 4, &ns) : NULL;
    const float *rmax = rmin ? get(&bs, o[4], ns, 4, 0, "rmax") : NULL;
    const uint8_t *clear = rmax ? get(&bs, o[5], ns, 1, 0, "clear") : NULL;
    const uint8_t *inside = clear ? get(&bs, o[1], n, 1, 0, "inside") : NULL;
    const int32_t *sensor = inside ? get(&bs, o[2], n, 4, 0, "sensor") : NULL;
    float *rmax_out = sensor ? get(&bs, o[6], n, 4, 1, "rmax_out") : NULL;
    uint8_t *beyond = rmax_out ? get(&bs, o[7], n, 1, 1, "beyond") : NULL;
    uint8_t *keep = beyond ? get(&bs, o[8], n, 1, 1, "keep") : NULL;
    int64_t *of_sensor = keep ? get(&bs, o[9], ns, 8, 1, "of_sensor") : NULL;
    if (!of_sensor) {
        release(&bs);
        return NULL;
    }
    if (!within(sensor, n, ns)) {
        release(&bs);
        Py_RETURN_NONE;
    }
    long long nbelow = 0, nbeyond = 0, ndrop = 0;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t k = 0; k < ns; k++) of_sensor[k] = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        const int32_t s = sensor[i];
        const float v = r[i], hi = rmax[s];
        const int in = inside[i] != 0, below = in && v < rmin[s], far = in && !below && v >= hi;
        const int dropped = far && !clear[s];
        rmax_out[i] = hi, beyond[i] = (uint8_t)far, keep[i] = (uint8_t)(in && !below && !dropped);
        of_sensor[s]++, nbelow += below, nbeyond += far, ndrop += dropped;
    }
    Py_END_ALLOW_THREADS
    release(&bs);
    return Py_BuildValue("LLL", nbelow, nbeyond, ndrop);
}

/* wrap(n, a, out, pi, tau): out = (a + pi) % tau - pi as numpy computes it (readers.base.wrap_angle; tau = 2 pi;
 * np_wrap). */
static PyObject *wrap(PyObject *self, PyObject *args) {
    (void)self;
    Py_ssize_t n;
    PyObject *oa, *oo;
    double pi, tau;
    if (!PyArg_ParseTuple(args, "nOOdd", &n, &oa, &oo, &pi, &tau)) return NULL;
    if (!(tau > 0.0 && tau <= DBL_MAX)) {
        PyErr_SetString(PyExc_ValueError, "wrap: a positive finite period");
        return NULL;
    }
    buffers_t bs = {.n = 0};
    const double *a = get(&bs, oa, n, 8, 0, "a");
    double *out = a ? get(&bs, oo, n, 8, 1, "out") : NULL;
    if (!out) {
        release(&bs);
        return NULL;
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++) out[i] = np_wrap(a[i], pi, tau);
    Py_END_ALLOW_THREADS
    release(&bs);
    Py_RETURN_NONE;
}

/* negative_zero(a, ...) -> whether any of the float64 buffers holds a -0. */
static PyObject *negative_zero(PyObject *self, PyObject *args) {
    (void)self;
    int found = 0;
    for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(args) && !found; i++) {
        Py_buffer b;
        if (PyObject_GetBuffer(PyTuple_GET_ITEM(args, i), &b, PyBUF_C_CONTIGUOUS) < 0) return NULL;
        const uint64_t *v = b.buf, neg = (uint64_t)1 << 63;
        for (Py_ssize_t c = 0; c < b.len / 8; c++) found |= v[c] == neg;
        PyBuffer_Release(&b);
    }
    return PyBool_FromLong(found);
}

static PyMethodDef methods[] = {
    {"walk", walk, METH_VARARGS, "walk(n, x0, y0, x1, y1, grid) -> (ray, cell, last) bytearrays"},
#ifdef CONE_PROFILE
    {"cone_profile", cone_profile, METH_NOARGS, "seconds per stage since the last call"},
#endif
    {"cone_rows", cone_rows, METH_VARARGS,
     "cone_rows(n, sx, sy, yaw, reach, grid, cos, sin, order, base, px, py, within, cells, counts) -> whether it ran: a "
     "group's cone readings in heading-class order (geometry.cone_classes)."},
    {"wrap", wrap, METH_VARARGS, "wrap(n, a, out, pi, tau): out = (a + pi) % tau - pi, numpy's floats."},
    {"cone_needs", cone_needs, METH_VARARGS,
     "cone_needs(cells, starts, leasts, need): each class's running maximum of searchsorted(least, cells, 'right')."},
    {"origins", origins, METH_VARARGS,
     "origins(n, rx, ry, ryaw, sensor, mx, my, sx, sy) -> whether it ran: the readings' sensor origins."},
    {"headings", headings, METH_VARARGS,
     "headings(idx, ryaw, sensor, myaw, bearing, out, pi, tau): the beams' wrapped headings."},
    {"range_flags", range_flags, METH_VARARGS,
     "range_flags(r, inside, sensor, rmin, rmax, clear, rmax_out, beyond, keep, of_sensor) -> (below, beyond, "
     "dropped) or None: the readings' range checks."},
    {"cones", cones, METH_VARARGS,
     "cones(kind, angle, angle_fn, tanh, log, tiles, template, rows, (need, pairs), params, sums[, simd, zeros]) -> (count, "
     "pairs)"},
    {"negative_zero", negative_zero, METH_VARARGS, "negative_zero(a, ...) -> whether a float64 buffer holds a -0"},
    {"ends", ends, METH_VARARGS, "ends(n, x, y, range, yaw, ex, ey): ex = x + range cos(yaw), ey = y + range sin(yaw)"},
    {"scans", scans, METH_VARARGS,
     "scans(n, n_scans, x0, y0, x1, y1, occupied, starts, grid, stamp) -> (hit, hit_starts, free, "
     "free_starts)"},
    {"bayes", bayes, METH_VARARGS,
     "bayes(n, n_scans, x0, y0, x1, y1, occupied, starts, grid, stamp, acc, hit_value, miss_value, lo, hi"
     "[, low, high]) -> cells updated"},
    {"sums", sums, METH_VARARGS,
     "sums(n, n_scans, x0, y0, x1, y1, occupied, starts, grid, stamp, free_sum, free_value, hit_sum, hit_value, "
     "hit_count, free_count[, hit_sum2])"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_raykernel", "Compiled laser kernel of certgrid.", -1,
                                    methods};

PyMODINIT_FUNC PyInit__raykernel(void) { return PyModule_Create(&module); }
