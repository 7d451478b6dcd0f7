/* Compiled voxel kernel: the exact 3-D traversal of certgrid.fusion.voxels.voxel_walk, the
 * once-per-scan rule and the per-scan update of its numpy store, in one pass over a chunk of rays.
 *
 * Every float64 operation of the numpy path is repeated here in the same order with the same
 * operands (build with -ffp-contract=off: no fused multiply-add), so every voxel and every value
 * is the same and the maps are bit-identical.  The store (blocks of 8^3 voxels, a hash table of
 * their keys) lives in C memory behind a capsule.  Plain C over the CPython buffer protocol: no
 * numpy headers.  The Python side (certgrid.fusion.voxels) checks dtypes and contiguity.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define BLOCK 8
#define BLOCK_VOXELS 512
#define LIMIT (1LL << 20)

typedef struct {
    int layers;
    double initial;
    int64_t nblocks, cap_blocks;
    int64_t *block_key; /* per slot */
    double *values;     /* cap_blocks * 512 * layers */
    uint32_t *stamp;    /* cap_blocks * 512: 0 never updated, else the last scan's hit (odd) or free (even) mark */
    int64_t *tkey;      /* hash table: block key + 1, 0 empty */
    int64_t *tslot;
    int64_t tcap; /* a power of two */
    int tbits;
    int64_t scans;
    int64_t cached_key, cached_slot; /* the last block looked up (a ray's next voxel is mostly in it) */
} store_t;

static void store_free(store_t *s) {
    if (!s) return;
    free(s->block_key), free(s->values), free(s->stamp), free(s->tkey), free(s->tslot);
    free(s);
}

static void capsule_free(PyObject *cap) { store_free((store_t *)PyCapsule_GetPointer(cap, "voxelstore")); }

static inline uint64_t hash_of(int64_t key, int bits) {
    return ((uint64_t)key * 0x9E3779B97F4A7C15ULL) >> (64 - bits);
}

static int table_resize(store_t *s, int bits) {
    int64_t cap = (int64_t)1 << bits;
    int64_t *k = calloc((size_t)cap, sizeof(int64_t)), *v = malloc((size_t)cap * sizeof(int64_t));
    if (!k || !v) {
        free(k), free(v);
        return -1;
    }
    for (int64_t slot = 0; slot < s->nblocks; slot++) {
        uint64_t h = hash_of(s->block_key[slot], bits);
        while (k[h]) h = (h + 1) & (uint64_t)(cap - 1);
        k[h] = s->block_key[slot] + 1, v[h] = slot;
    }
    free(s->tkey), free(s->tslot);
    s->tkey = k, s->tslot = v, s->tcap = cap, s->tbits = bits;
    return 0;
}

/* The slot of block ``key``, allocated if new: -1 over max_cells, -2 out of memory. */
static int64_t block_slot(store_t *s, int64_t key, int64_t max_cells) {
    if (key == s->cached_key) return s->cached_slot;
    uint64_t h = hash_of(key, s->tbits);
    while (s->tkey[h]) {
        if (s->tkey[h] == key + 1) {
            s->cached_key = key, s->cached_slot = s->tslot[h];
            return s->tslot[h];
        }
        h = (h + 1) & (uint64_t)(s->tcap - 1);
    }
    if ((s->nblocks + 1) * BLOCK_VOXELS > max_cells) return -1;
    if (s->nblocks == s->cap_blocks) {
        int64_t cap = s->cap_blocks * 2;
        int64_t *bk = realloc(s->block_key, (size_t)cap * sizeof(int64_t));
        if (!bk) return -2;
        s->block_key = bk;
        double *v = realloc(s->values, (size_t)cap * BLOCK_VOXELS * s->layers * sizeof(double));
        if (!v) return -2;
        s->values = v;
        uint32_t *st = realloc(s->stamp, (size_t)cap * BLOCK_VOXELS * sizeof(uint32_t));
        if (!st) return -2;
        s->stamp = st;
        s->cap_blocks = cap;
    }
    int64_t slot = s->nblocks++;
    s->block_key[slot] = key;
    double *v = s->values + slot * BLOCK_VOXELS * s->layers;
    for (int64_t i = 0; i < (int64_t)BLOCK_VOXELS * s->layers; i++) v[i] = s->initial;
    memset(s->stamp + slot * BLOCK_VOXELS, 0, BLOCK_VOXELS * sizeof(uint32_t));
    s->tkey[h] = key + 1, s->tslot[h] = slot;
    if (2 * s->nblocks > s->tcap && table_resize(s, s->tbits + 1) < 0) return -2;
    s->cached_key = key, s->cached_slot = slot;
    return slot;
}

/* The flat voxel number of voxel (i, j, k), its block allocated if new (negative: as block_slot). */
static inline int64_t voxel_at(store_t *s, const int64_t *ijk, int64_t max_cells) {
    int64_t bi = (ijk[0] + LIMIT) >> 3, bj = (ijk[1] + LIMIT) >> 3, bk = (ijk[2] + LIMIT) >> 3;
    int64_t slot = block_slot(s, (bk << 36) | (bj << 18) | bi, max_cells);
    if (slot < 0) return slot;
    int64_t li = ijk[0] & (BLOCK - 1), lj = ijk[1] & (BLOCK - 1), lk = ijk[2] & (BLOCK - 1);
    return slot * BLOCK_VOXELS + (lk * BLOCK + lj) * BLOCK + li;
}

/* One segment's walk, set up as voxel_walk does. */
typedef struct {
    double u0[3], d[3], t[3];
    int64_t k0[3], k1[3], cur[3], step[3], n[3], m[3];
} walk_t;

static inline double plane_t(const walk_t *w, int a) {
    int64_t c = w->step[a] > 0 ? w->k0[a] + w->m[a] : w->k0[a] + (1 - w->m[a]);
    return ((double)c - w->u0[a]) / w->d[a];
}

static void walk_setup(walk_t *w, const double *o, const double *e, double res) {
    for (int a = 0; a < 3; a++) {
        double u0 = o[a] / res, u1 = e[a] / res;
        w->u0[a] = u0;
        w->k0[a] = (int64_t)floor(u0), w->k1[a] = (int64_t)floor(u1);
        w->d[a] = u1 - u0;
        int64_t dk = w->k1[a] - w->k0[a];
        w->step[a] = dk > 0 ? 1 : dk < 0 ? -1 : 0;
        w->n[a] = dk < 0 ? -dk : dk;
        w->m[a] = 1;
        w->cur[a] = w->k0[a];
        if (w->n[a]) w->t[a] = plane_t(w, a);
    }
}

/* The next step's axis (the smallest crossing t, a tie to the higher axis), -1 at the end voxel. */
static inline int walk_next(walk_t *w) {
    int best = -1;
    for (int a = 2; a >= 0; a--) {
        if (w->m[a] > w->n[a]) continue;
        if (best < 0 || w->t[a] < w->t[best]) best = a;
    }
    if (best < 0) return -1;
    w->cur[best] += w->step[best];
    w->m[best]++;
    if (w->m[best] <= w->n[best]) w->t[best] = plane_t(w, best);
    return best;
}

typedef struct {
    Py_buffer b[8];
    int n;
} bufs_t;

static void release(bufs_t *bs) {
    for (int i = 0; i < bs->n; i++) PyBuffer_Release(&bs->b[i]);
    bs->n = 0;
}

static void *buffer_of(bufs_t *bs, PyObject *obj, Py_ssize_t bytes, int writable, const char *name) {
    Py_buffer *b = &bs->b[bs->n];
    if (PyObject_GetBuffer(obj, b, writable ? (PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE) : PyBUF_C_CONTIGUOUS) < 0)
        return NULL;
    bs->n++;
    if (b->len != bytes) {
        PyErr_Format(PyExc_ValueError, "%s: %zd bytes, expected %zd", name, b->len, bytes);
        return NULL;
    }
    return b->buf;
}

static PyObject *new_store(PyObject *self, PyObject *args) {
    int layers;
    double initial;
    if (!PyArg_ParseTuple(args, "id", &layers, &initial)) return NULL;
    if (layers < 1 || layers > 8) return PyErr_Format(PyExc_ValueError, "layers must be 1 to 8");
    store_t *s = calloc(1, sizeof(store_t));
    if (!s) return PyErr_NoMemory();
    s->layers = layers, s->initial = initial, s->cap_blocks = 64, s->cached_key = -1;
    s->block_key = malloc(64 * sizeof(int64_t));
    s->values = malloc((size_t)64 * BLOCK_VOXELS * layers * sizeof(double));
    s->stamp = malloc((size_t)64 * BLOCK_VOXELS * sizeof(uint32_t));
    if (!s->block_key || !s->values || !s->stamp || table_resize(s, 8) < 0) {
        store_free(s);
        return PyErr_NoMemory();
    }
    PyObject *cap = PyCapsule_New(s, "voxelstore", capsule_free);
    if (!cap) store_free(s);
    return cap;
}

static store_t *store_of(PyObject *cap) { return (store_t *)PyCapsule_GetPointer(cap, "voxelstore"); }

static PyObject *allocated(PyObject *self, PyObject *args) {
    PyObject *cap;
    if (!PyArg_ParseTuple(args, "O", &cap)) return NULL;
    store_t *s = store_of(cap);
    if (!s) return NULL;
    return PyLong_FromLongLong(s->nblocks * BLOCK_VOXELS);
}

/* One scan's update of voxel v: bayes's clamped log-odds (method 0), else a term added (1). */
static inline void apply(store_t *s, int method, int64_t v, const double *row, int hit) {
    if (method == 0) {
        double x = s->values[v] + (hit ? row[0] : row[1]);
        x = x < row[2] ? row[2] : x; /* np.clip(x, lo, hi) */
        s->values[v] = x > row[3] ? row[3] : x;
    } else {
        s->values[v * 2 + (hit ? 0 : 1)] += hit ? row[0] : row[1];
    }
}

/* Scans [a, b) of the chunk: hit voxels marked and updated first, then the passed ones. */
static int64_t one_scan(store_t *s, int method, const double *o, const double *e, const uint8_t *hit, int64_t a,
                        int64_t b, const double *row, double res, int64_t max_cells, int64_t *nh, int64_t *nf) {
    s->scans++;
    uint32_t H = (uint32_t)(2 * s->scans - 1), F = (uint32_t)(2 * s->scans);
    walk_t w;
    for (int64_t r = a; r < b; r++) {
        if (!hit[r]) continue;
        int64_t ijk[3];
        for (int c = 0; c < 3; c++) ijk[c] = (int64_t)floor(e[3 * r + c] / res);
        int64_t v = voxel_at(s, ijk, max_cells);
        if (v < 0) return v;
        if (s->stamp[v] != H) {
            s->stamp[v] = H;
            apply(s, method, v, row, 1);
            (*nh)++;
        }
    }
    for (int64_t r = a; r < b; r++) {
        walk_setup(&w, o + 3 * r, e + 3 * r, res);
        int more = 1;
        while (more) {
            int64_t here[3] = {w.cur[0], w.cur[1], w.cur[2]};
            more = walk_next(&w) >= 0;
            if (!more && hit[r]) break; /* a hit's end voxel: marked above */
            int64_t v = voxel_at(s, here, max_cells);
            if (v < 0) return v;
            uint32_t m = s->stamp[v];
            if (m != H && m != F) {
                s->stamp[v] = F;
                apply(s, method, v, row, 0);
                (*nf)++;
            }
        }
    }
    return 0;
}

/* integrate(store, method, n, origin, end, hit, scan, sensor, table, resolution, max_cells)
 * -> (hit voxels, free voxels), or None over max_cells. */
static PyObject *integrate(PyObject *self, PyObject *args) {
    PyObject *cap, *oo, *oe, *oh, *os, *osen, *ot;
    int method;
    Py_ssize_t n;
    double res;
    long long max_cells;
    if (!PyArg_ParseTuple(args, "OinOOOOOOdL", &cap, &method, &n, &oo, &oe, &oh, &os, &osen, &ot, &res, &max_cells))
        return NULL;
    store_t *s = store_of(cap);
    if (!s) return NULL;
    if ((method == 0) != (s->layers == 1)) return PyErr_Format(PyExc_ValueError, "method and store layers differ");
    bufs_t bs = {.n = 0};
    const double *o = buffer_of(&bs, oo, n * 24, 0, "origin");
    const double *e = o ? buffer_of(&bs, oe, n * 24, 0, "end") : NULL;
    const uint8_t *hit = e ? buffer_of(&bs, oh, n, 0, "hit") : NULL;
    const int64_t *scan = hit ? buffer_of(&bs, os, n * 8, 0, "scan") : NULL;
    const int32_t *sensor = scan ? buffer_of(&bs, osen, n * 4, 0, "sensor") : NULL;
    if (!sensor) {
        release(&bs);
        return NULL;
    }
    Py_buffer *tb = &bs.b[bs.n];
    if (PyObject_GetBuffer(ot, tb, PyBUF_C_CONTIGUOUS) < 0) {
        release(&bs);
        return NULL;
    }
    bs.n++;
    const double *table = tb->buf;
    Py_ssize_t rows = tb->len / 32;
    for (Py_ssize_t r = 0; r < n; r++)
        if (sensor[r] < 0 || sensor[r] >= rows) {
            release(&bs);
            return PyErr_Format(PyExc_ValueError, "ray %zd: sensor %d has no table row", r, (int)sensor[r]);
        }
    int64_t nh = 0, nf = 0, status = 0;
    Py_BEGIN_ALLOW_THREADS;
    for (int64_t a = 0; a < n && status == 0;) {
        int64_t b = a + 1;
        while (b < n && scan[b] == scan[a]) b++;
        status = one_scan(s, method, o, e, hit, a, b, table + 4 * sensor[a], res, max_cells, &nh, &nf);
        a = b;
    }
    Py_END_ALLOW_THREADS;
    release(&bs);
    if (status == -1) Py_RETURN_NONE;
    if (status == -2) return PyErr_NoMemory();
    return Py_BuildValue("LL", (long long)nh, (long long)nf);
}

static int by_key(const void *a, const void *b) {
    int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

/* export(store) -> (index int32 (m, 3), values float64 (m, layers)) bytearrays of the updated voxels,
 * in C order of (k, j, i): the blocks sorted by key (bk, bj, bi), then k = 8 bk + lk, j = 8 bj + lj,
 * i = 8 bi + li taken in the order (bk, lk, bj, lj, bi, li). */
static PyObject *export(PyObject *self, PyObject *args) {
    PyObject *cap;
    if (!PyArg_ParseTuple(args, "O", &cap)) return NULL;
    store_t *s = store_of(cap);
    if (!s) return NULL;
    int64_t m = 0, total = s->nblocks * BLOCK_VOXELS;
    for (int64_t v = 0; v < total; v++) m += s->stamp[v] != 0;
    int64_t *order = malloc((size_t)(2 * s->nblocks + 1) * sizeof(int64_t)); /* (key, slot) pairs */
    if (!order) return PyErr_NoMemory();
    for (int64_t b = 0; b < s->nblocks; b++) order[2 * b] = s->block_key[b], order[2 * b + 1] = b;
    qsort(order, (size_t)s->nblocks, 2 * sizeof(int64_t), by_key);
    PyObject *index = PyByteArray_FromStringAndSize(NULL, (Py_ssize_t)(m * 12));
    PyObject *values = PyByteArray_FromStringAndSize(NULL, (Py_ssize_t)(m * 8 * s->layers));
    if (!index || !values) {
        free(order);
        Py_XDECREF(index), Py_XDECREF(values);
        return NULL;
    }
    int32_t *ix = (int32_t *)PyByteArray_AS_STRING(index);
    double *vx = (double *)PyByteArray_AS_STRING(values);
    int64_t q = 0;
    for (int64_t a = 0; a < s->nblocks;) { /* blocks [a, b): one bk */
        int64_t bk = order[2 * a] >> 36, b = a;
        while (b < s->nblocks && (order[2 * b] >> 36) == bk) b++;
        for (int lk = 0; lk < BLOCK; lk++) {
            for (int64_t c = a; c < b;) { /* blocks [c, d): one bj */
                int64_t bj = (order[2 * c] >> 18) & 0x3FFFF, d = c;
                while (d < b && ((order[2 * d] >> 18) & 0x3FFFF) == bj) d++;
                for (int lj = 0; lj < BLOCK; lj++) {
                    for (int64_t e = c; e < d; e++) {
                        int64_t key = order[2 * e], slot = order[2 * e + 1];
                        int64_t base = slot * BLOCK_VOXELS + (lk * BLOCK + lj) * BLOCK;
                        for (int li = 0; li < BLOCK; li++) {
                            int64_t v = base + li;
                            if (!s->stamp[v]) continue;
                            ix[3 * q + 0] = (int32_t)(((key & 0x3FFFF) << 3) + li - LIMIT);
                            ix[3 * q + 1] = (int32_t)((bj << 3) + lj - LIMIT);
                            ix[3 * q + 2] = (int32_t)((bk << 3) + lk - LIMIT);
                            for (int l = 0; l < s->layers; l++) vx[q * s->layers + l] = s->values[v * s->layers + l];
                            q++;
                        }
                    }
                }
                c = d;
            }
        }
        a = b;
    }
    free(order);
    return Py_BuildValue("NN", index, values);
}

/* walk(n, origin, end, resolution) -> (ray int64, index int64 (m, 3), last uint8) bytes, as voxel_walk. */
static PyObject *walk(PyObject *self, PyObject *args) {
    PyObject *oo, *oe;
    Py_ssize_t n;
    double res;
    if (!PyArg_ParseTuple(args, "nOOd", &n, &oo, &oe, &res)) return NULL;
    bufs_t bs = {.n = 0};
    const double *o = buffer_of(&bs, oo, n * 24, 0, "origin");
    const double *e = o ? buffer_of(&bs, oe, n * 24, 0, "end") : NULL;
    if (!e) {
        release(&bs);
        return NULL;
    }
    walk_t w;
    int64_t m = 0;
    for (Py_ssize_t r = 0; r < n; r++) {
        walk_setup(&w, o + 3 * r, e + 3 * r, res);
        m += w.n[0] + w.n[1] + w.n[2] + 1;
    }
    PyObject *ray = PyBytes_FromStringAndSize(NULL, (Py_ssize_t)(m * 8));
    PyObject *index = PyBytes_FromStringAndSize(NULL, (Py_ssize_t)(m * 24));
    PyObject *last = PyBytes_FromStringAndSize(NULL, (Py_ssize_t)m);
    if (!ray || !index || !last) {
        Py_XDECREF(ray), Py_XDECREF(index), Py_XDECREF(last);
        release(&bs);
        return NULL;
    }
    int64_t *rp = (int64_t *)PyBytes_AS_STRING(ray), *ip = (int64_t *)PyBytes_AS_STRING(index);
    uint8_t *lp = (uint8_t *)PyBytes_AS_STRING(last);
    int64_t q = 0;
    for (Py_ssize_t r = 0; r < n; r++) {
        walk_setup(&w, o + 3 * r, e + 3 * r, res);
        int more = 1;
        while (more) {
            rp[q] = r;
            memcpy(ip + 3 * q, w.cur, 3 * sizeof(int64_t));
            more = walk_next(&w) >= 0;
            lp[q++] = !more;
        }
    }
    release(&bs);
    return Py_BuildValue("NNN", ray, index, last);
}

static PyMethodDef methods[] = {
    {"new", new_store, METH_VARARGS, "new(layers, initial) -> an empty voxel store"},
    {"allocated", allocated, METH_VARARGS, "allocated(store) -> voxels allocated"},
    {"integrate", integrate, METH_VARARGS,
     "integrate(store, method, n, origin, end, hit, scan, sensor, table, resolution, max_cells) -> (hits, frees) "
     "or None over max_cells"},
    {"export", export, METH_VARARGS, "export(store) -> (index, values) bytearrays of the updated voxels, in C order of (k, j, i)"},
    {"walk", walk, METH_VARARGS, "walk(n, origin, end, resolution) -> (ray, index, last) bytes"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_voxelkernel", "Compiled voxel kernel of certgrid.", -1,
                                    methods};

PyMODINIT_FUNC PyInit__voxelkernel(void) { return PyModule_Create(&module); }
