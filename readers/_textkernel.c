/* certgrid.readers._textkernel: decimal numbers of a log's text read in C (optional at install).
 *
 * decimals(tokens, a, b, out) -> bool: tokens[a:b] (a list of str) into out (a writable float64
 * buffer of b - a numbers) where every one is a plain decimal, [+-]digits[.digits][(e|E)[+-]digits],
 * of at most 15 significant digits and a decimal exponent within +-22 once they are an integer M:
 * then M and 10^|e| are exact doubles and one IEEE multiplication or division rounds M * 10^e
 * correctly, as Python's float() does (Clinger's fast path).  False, with out left partly
 * written, as soon as one token is anything else (inf, nan, more digits, an underscore, ...): the
 * caller then reads the tokens as before, and that reading decides.
 *
 * columns(texts, fields, out) -> bool: the whitespace-separated fields numbered ``fields`` (a tuple
 * of distinct field numbers under 64) of each line in texts (a list of str) into the rows of out
 * (float64, len(texts) x len(fields)), each read as decimals reads a token; False as soon as a line
 * has fewer fields or one of those fields is anything else (the caller then reads the lines its own
 * way).  Whitespace is what str.split() splits ASCII text at.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>

static const double POW10[23] = {1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,  1e8,  1e9,  1e10, 1e11,
                                 1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};

/* One token: 1 and *value if it is a decimal the fast path reads exactly, else 0. */
static int fast_decimal(const char *s, Py_ssize_t n, double *value) {
    Py_ssize_t i = 0;
    int negative = 0;
    if (i < n && (s[i] == '+' || s[i] == '-')) negative = s[i++] == '-';
    uint64_t m = 0;
    int digits = 0, seen = 0; /* significant digits in m; any digit at all */
    int scale = 0;            /* decimal exponent of m's last digit */
    for (; i < n && s[i] >= '0' && s[i] <= '9'; i++) {
        seen = 1;
        if (m || s[i] != '0') {
            if (++digits > 15) return 0;
            m = m * 10 + (uint64_t)(s[i] - '0');
        }
    }
    if (i < n && s[i] == '.') {
        for (i++; i < n && s[i] >= '0' && s[i] <= '9'; i++) {
            seen = 1;
            scale--;
            if (m || s[i] != '0') {
                if (++digits > 15) return 0;
                m = m * 10 + (uint64_t)(s[i] - '0');
            }
        }
    }
    if (!seen) return 0;
    if (i < n && (s[i] == 'e' || s[i] == 'E')) {
        i++;
        int minus = 0, e = 0, any = 0;
        if (i < n && (s[i] == '+' || s[i] == '-')) minus = s[i++] == '-';
        for (; i < n && s[i] >= '0' && s[i] <= '9'; i++) {
            any = 1;
            if (e < 1000) e = e * 10 + (s[i] - '0');
        }
        if (!any) return 0;
        scale += minus ? -e : e;
    }
    if (i != n) return 0;
    double v = (double)m; /* exact: m < 10^15 < 2^53 */
    if (m == 0) v = 0.0;
    else if (scale >= 0 && scale <= 22) v *= POW10[scale];
    else if (scale < 0 && scale >= -22) v /= POW10[-scale];
    else return 0;
    *value = negative ? -v : v;
    return 1;
}

static PyObject *decimals(PyObject *self, PyObject *args) {
    PyObject *tokens, *out;
    Py_ssize_t a, b;
    if (!PyArg_ParseTuple(args, "O!nnO", &PyList_Type, &tokens, &a, &b, &out)) return NULL;
    if (a < 0 || b < a || b > PyList_GET_SIZE(tokens)) {
        PyErr_SetString(PyExc_IndexError, "decimals: a:b outside the tokens");
        return NULL;
    }
    Py_buffer view;
    if (PyObject_GetBuffer(out, &view, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0) return NULL;
    if (view.len != (b - a) * (Py_ssize_t)sizeof(double)) {
        PyBuffer_Release(&view);
        PyErr_SetString(PyExc_ValueError, "decimals: out must hold b - a float64 numbers");
        return NULL;
    }
    double *v = (double *)view.buf;
    int ok = 1;
    for (Py_ssize_t k = a; k < b && ok; k++) {
        PyObject *t = PyList_GET_ITEM(tokens, k);
        if (!PyUnicode_Check(t) || !PyUnicode_IS_ASCII(t)) ok = 0;
        else ok = fast_decimal((const char *)PyUnicode_1BYTE_DATA(t), PyUnicode_GET_LENGTH(t), &v[k - a]);
    }
    PyBuffer_Release(&view);
    return PyBool_FromLong(ok);
}

/* ASCII whitespace as str.split() takes it: \t \n \v \f \r, the separators \x1c-\x1f, and space. */
static int is_space(unsigned char c) { return c == ' ' || (c >= '\t' && c <= '\r') || (c >= 0x1c && c <= 0x1f); }

#define MAX_COLUMN 64

static PyObject *columns(PyObject *self, PyObject *args) {
    PyObject *texts, *wanted, *out;
    if (!PyArg_ParseTuple(args, "O!O!O", &PyList_Type, &texts, &PyTuple_Type, &wanted, &out)) return NULL;
    Py_ssize_t n = PyList_GET_SIZE(texts), k = PyTuple_GET_SIZE(wanted), last = -1;
    Py_ssize_t slot[MAX_COLUMN]; /* field -> its place in a row of out, -1: not wanted */
    for (Py_ssize_t f = 0; f < MAX_COLUMN; f++) slot[f] = -1;
    for (Py_ssize_t j = 0; j < k; j++) {
        Py_ssize_t f = PyLong_AsSsize_t(PyTuple_GET_ITEM(wanted, j));
        if (f == -1 && PyErr_Occurred()) return NULL;
        if (f < 0 || f >= MAX_COLUMN || slot[f] >= 0) {
            PyErr_SetString(PyExc_ValueError, "columns: fields must be distinct, from 0 to 63");
            return NULL;
        }
        slot[f] = j;
        if (f > last) last = f;
    }
    Py_buffer view;
    if (PyObject_GetBuffer(out, &view, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0) return NULL;
    if (view.len != n * k * (Py_ssize_t)sizeof(double)) {
        PyBuffer_Release(&view);
        PyErr_SetString(PyExc_ValueError, "columns: out must hold len(texts) * len(fields) float64 numbers");
        return NULL;
    }
    double *v = (double *)view.buf;
    int ok = k > 0;
    for (Py_ssize_t i = 0; i < n && ok; i++) {
        PyObject *t = PyList_GET_ITEM(texts, i);
        if (!PyUnicode_Check(t) || !PyUnicode_IS_ASCII(t)) {
            ok = 0;
            break;
        }
        const unsigned char *s = PyUnicode_1BYTE_DATA(t);
        Py_ssize_t len = PyUnicode_GET_LENGTH(t), at = 0, field = 0;
        while (field <= last && ok) {
            while (at < len && is_space(s[at])) at++;
            if (at == len) {
                ok = 0; /* fewer fields than wanted */
                break;
            }
            Py_ssize_t start = at;
            while (at < len && !is_space(s[at])) at++;
            if (slot[field] >= 0) ok = fast_decimal((const char *)s + start, at - start, &v[i * k + slot[field]]);
            field++;
        }
    }
    PyBuffer_Release(&view);
    return PyBool_FromLong(ok);
}

static PyMethodDef methods[] = {
    {"decimals", decimals, METH_VARARGS, "decimals(tokens, a, b, out) -> bool"},
    {"columns", columns, METH_VARARGS, "columns(texts, fields, out) -> bool"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_textkernel",
                                    "Decimal numbers of a log's text read in C.", -1, methods};

PyMODINIT_FUNC PyInit__textkernel(void) { return PyModule_Create(&module); }
