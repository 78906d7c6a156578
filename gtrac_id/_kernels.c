/* Compiled kernels of the decode path (CPython C API and the buffer protocol only).
 *
 * Built by setup.py as the optional extension gtrac_id._ckernels; gtrac_id/kernels.py
 * wraps it and says whether it is there (HAVE_EXTENSION).  Every kernel has a numpy
 * twin that gives the same numbers; the kernels release the GIL while they run, so
 * the parquet writer thread works at the same time.
 *
 * candump_lines: lines of the `candump -l` layout
 *     (ssssssssss.uuuuuu) IFACE IIIIIIII#<0..16 hex digits>\n   (or \r\n)
 * parsed straight from the file's bytes into the chunk's arrays, one row per line.
 * A line is accepted only when every one of its bytes has been checked; any other
 * line (another shape, bad digits, an identifier out of range, ...) is handed back
 * as (row, start, length) for the per-line parser, exactly like the numpy fast path.
 *
 * decode_signals: every plain signal of one message for all its frames in one pass:
 * payload rows gathered by index, the signal's bits read from a little- or
 * big-endian window of 1..8 bytes, sign-extended, scaled (raw * scale + offset in
 * double, no fused multiply-add: the same rounding as numpy and cantools), NaN where
 * the raw value is in the signal's missing range or the signal lies beyond the
 * row's payload length.
 *
 * assemble_rows: a chunk's channel matrix from its decoded samples (the assembly of
 * gtrac_id.rows.RowParts.build), in the writer process or thread.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#define FLAG_EXTENDED 0x01
#define FLAG_ERROR 0x04
#define CAN_ERR_FLAG 0x20000000u
/* the top 8 of the 10 seconds digits stay below this: microseconds exact in double */
#define HI_MAX 90071992u

static unsigned char HEXV[256]; /* nibble value, 0xFF if not a hex digit */

static void init_tables(void)
{
    memset(HEXV, 0xFF, sizeof HEXV);
    for (int c = '0'; c <= '9'; c++) HEXV[c] = (unsigned char)(c - '0');
    for (int c = 'a'; c <= 'f'; c++) HEXV[c] = (unsigned char)(c - 'a' + 10);
    for (int c = 'A'; c <= 'F'; c++) HEXV[c] = (unsigned char)(c - 'A' + 10);
}

/* Get a contiguous buffer of at least `need` bytes; 0 on success. */
static int get_buf(PyObject *obj, Py_buffer *view, int writable, Py_ssize_t need, const char *what)
{
    if (PyObject_GetBuffer(obj, view, (writable ? PyBUF_WRITABLE : 0) | PyBUF_C_CONTIGUOUS) < 0)
        return -1;
    if (view->len < need) {
        PyErr_Format(PyExc_ValueError, "%s: buffer of %zd bytes, %zd needed", what, view->len, need);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------------ candump lines */

static inline int is_name_byte(unsigned char c)
{
    return c > 32 && c < 127 && c != '(' && c != ')' && c != '#';
}

static inline uint64_t load64(const unsigned char *p)
{
    uint64_t v;
    memcpy(&v, p, 8);
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
    v = __builtin_bswap64(v);
#endif
    return v; /* byte 0 in the low bits */
}

#define ONES8 0x0101010101010101ull

static inline uint64_t bswap64(uint64_t x)
{
    x = ((x & 0x00FF00FF00FF00FFull) << 8) | ((x >> 8) & 0x00FF00FF00FF00FFull);
    x = ((x & 0x0000FFFF0000FFFFull) << 16) | ((x >> 16) & 0x0000FFFF0000FFFFull);
    return (x << 32) | (x >> 32);
}

/* 8 ASCII bytes (first in the low byte): all decimal digits? */
static inline int all_digits(uint64_t w)
{
    return (w & 0xF0F0F0F0F0F0F0F0ull) == 0x3030303030303030ull &&
           ((w + 0x0606060606060606ull) & 0xF0F0F0F0F0F0F0F0ull) == 0x3030303030303030ull;
}

/* 8 decimal digits (first, most significant, in the low byte) -> their value */
static inline uint64_t dec8(uint64_t w)
{
    uint64_t x = w - 0x3030303030303030ull;
    x = (x * 10 + (x >> 8)) & 0x00FF00FF00FF00FFull;
    x = (x * 100 + (x >> 16)) & 0x0000FFFF0000FFFFull;
    return (x * 10000 + (x >> 32)) & 0xFFFFFFFFull;
}

/* 8 ASCII bytes (first in the low byte) -> nibble values (one per byte); *ok = 0
 * unless all 8 are hex digits (0-9, A-F, a-f).  Bit 7 of (x + 0x50) ^ (x + 0x46) is set
 * iff '0' <= x <= '9', of (y + 0x1F) ^ (y + 0x19) on y = x | 0x20 iff 'a' <= y <= 'f'
 * (no carry crosses a byte: bytes >= 0x80 are refused first). */
static inline uint64_t hex_nibbles(uint64_t w, int *ok)
{
    const uint64_t H = 0x8080808080808080ull;
    uint64_t dig = (w + 0x5050505050505050ull) ^ (w + 0x4646464646464646ull);
    uint64_t y = w | 0x2020202020202020ull;
    uint64_t let = (y + 0x1F1F1F1F1F1F1F1Full) ^ (y + 0x1919191919191919ull);
    *ok = !(w & H) && ((dig | let) & H) == H;
    return (w & 0x0F0F0F0F0F0F0F0Full) + 9 * ((w >> 6) & ONES8);
}

/* 8 nibbles (first, the high nibble of the first byte, in the low byte) -> 4 bytes in
 * memory order (the first in the low byte) */
static inline uint32_t pack4(uint64_t n)
{
    uint64_t p = ((n << 4) | (n >> 8)) & 0x00FF00FF00FF00FFull;
    p = (p | (p >> 8)) & 0x0000FFFF0000FFFFull;
    return (uint32_t)(p | (p >> 16));
}

static inline uint32_t bswap32(uint32_t x)
{
    return (x >> 24) | ((x >> 8) & 0xFF00u) | ((x << 8) & 0xFF0000u) | (x << 24);
}

/* Parse one line at b (avail bytes to the block's end).  Returns its length without
 * the terminator when accepted (the outputs are written), -1 when refused. */
static inline Py_ssize_t parse_one(const unsigned char *b, Py_ssize_t avail, int k,
                                   uint64_t tmpl, double *ts, uint32_t *id,
                                   uint8_t *flags, uint8_t *dlc, uint8_t *data,
                                   int *other, uint64_t *word)
{
    const Py_ssize_t P = 30 + k; /* bytes up to and including '#' */
    if (avail < P + 1)
        return -1;
    if (b[0] != '(' || b[11] != '.' || b[18] != ')' || b[19] != ' ' || b[20 + k] != ' ' ||
        b[29 + k] != '#')
        return -1;
    /* seconds digits 1-8, then digits 9-10 and the six of the microseconds */
    uint64_t w_hi = load64(b + 1);
    uint64_t w_lo = ((load64(b + 8) >> 8) & 0xFFFFull) | (load64(b + 10) & 0xFFFFFFFFFFFF0000ull);
    if (!all_digits(w_hi) || !all_digits(w_lo))
        return -1;
    uint64_t hi = dec8(w_hi), lo = dec8(w_lo);
    if (hi >= HI_MAX)
        return -1;
    /* interface: the template's name, or another valid name (looked up by the caller) */
    const uint64_t kmask = (((uint64_t)1) << (8 * k)) - 1;
    uint64_t iw = load64(b + 20) & kmask;
    if (iw != tmpl) {
        for (int i = 0; i < k; i++)
            if (!is_name_byte(b[20 + i]))
                return -1;
        *other = 1;
        *word = iw;
    } else {
        *other = 0;
    }
    int ok;
    uint32_t v = bswap32(pack4(hex_nibbles(load64(b + 21 + k), &ok)));
    if (!ok || v > 0x3FFFFFFFu)
        return -1;
    /* data digits, then the terminator */
    const unsigned char *d = b + P;
    Py_ssize_t nd;
    if (avail > P + 16 && (d[16] == '\n' || (d[16] == '\r' && avail > P + 17 && d[17] == '\n'))) {
        nd = 16; /* the usual 8 data bytes: no scan */
    } else {
        Py_ssize_t j = 0, lim = avail - P < 17 ? avail - P : 17;
        while (j < lim && HEXV[d[j]] != 0xFF)
            j++;
        nd = j;
        if (nd > 16 || (nd & 1))
            return -1;
        if (!(P + j < avail && d[j] == '\n') &&
            !(P + j + 1 < avail && d[j] == '\r' && d[j + 1] == '\n'))
            return -1;
    }
    uint64_t payload = 0;
    if (nd == 16) {
        int ok1, ok2;
        uint64_t lo4 = pack4(hex_nibbles(load64(d), &ok1));
        uint64_t hi4 = pack4(hex_nibbles(load64(d + 8), &ok2));
        if (!ok1 || !ok2)
            return -1;
        payload = lo4 | (hi4 << 32);
    } else {
        /* the scan checked the digits */
        for (Py_ssize_t i = 0; i < nd / 2; i++)
            payload |= (uint64_t)((HEXV[d[2 * i]] << 4) | HEXV[d[2 * i + 1]]) << (8 * i);
    }
    *ts = (double)(hi * 100000000u + lo) / 1e6;
    *id = v & 0x1FFFFFFFu;
    *flags = (v & CAN_ERR_FLAG) ? FLAG_ERROR : FLAG_EXTENDED;
    *dlc = (uint8_t)(nd / 2);
    for (int i = 0; i < 8; i++) /* byte order independent */
        data[i] = (uint8_t)(payload >> (8 * i));
    return P + nd;
}

static PyObject *candump_lines(PyObject *self, PyObject *args)
{
    PyObject *o_buf, *o_ts, *o_ids, *o_flags, *o_dlc, *o_data, *o_fast;
    PyObject *o_srow, *o_sstart, *o_slen, *o_orow, *o_oword;
    Py_ssize_t p, end, row0, cap;
    int k;
    const char *name;
    Py_ssize_t name_len;
    if (!PyArg_ParseTuple(args, "Onniy#nnOOOOOOOOOOO", &o_buf, &p, &end, &k, &name, &name_len,
                          &row0, &cap, &o_ts, &o_ids, &o_flags, &o_dlc, &o_data, &o_fast,
                          &o_srow, &o_sstart, &o_slen, &o_orow, &o_oword))
        return NULL;
    if (k < 1 || k > 7 || name_len != k) {
        PyErr_SetString(PyExc_ValueError, "interface name must be 1..7 bytes");
        return NULL;
    }
    if (p < 0 || end < p || row0 < 0 || cap < row0) {
        PyErr_SetString(PyExc_ValueError, "bad positions");
        return NULL;
    }
    Py_buffer vb, vts, vids, vfl, vdlc, vdat, vfast, vsr, vss, vsl, vor, vow;
    Py_buffer *views[12] = {&vb, &vts, &vids, &vfl, &vdlc, &vdat, &vfast, &vsr, &vss, &vsl, &vor, &vow};
    int got = 0;
    Py_ssize_t nrow = cap - row0;
    struct { PyObject *o; int w; Py_ssize_t need; const char *what; } spec[12] = {
        {o_buf, 0, end, "buf"},
        {o_ts, 1, cap * 8, "ts"},
        {o_ids, 1, cap * 4, "ids"},
        {o_flags, 1, cap, "flags"},
        {o_dlc, 1, cap, "dlc"},
        {o_data, 1, cap * 8, "data"},
        {o_fast, 1, cap, "fast"},
        {o_srow, 1, nrow * 8, "slow rows"},
        {o_sstart, 1, nrow * 8, "slow starts"},
        {o_slen, 1, nrow * 8, "slow lengths"},
        {o_orow, 1, nrow * 8, "other rows"},
        {o_oword, 1, nrow * 8, "other words"},
    };
    for (; got < 12; got++)
        if (get_buf(spec[got].o, views[got], spec[got].w, spec[got].need, spec[got].what) < 0)
            goto fail;

    const unsigned char *base = (const unsigned char *)vb.buf;
    double *ts = (double *)vts.buf;
    uint32_t *ids = (uint32_t *)vids.buf;
    uint8_t *flags = (uint8_t *)vfl.buf, *dlc = (uint8_t *)vdlc.buf, *data = (uint8_t *)vdat.buf;
    uint8_t *fast = (uint8_t *)vfast.buf;
    int64_t *srow = (int64_t *)vsr.buf, *sstart = (int64_t *)vss.buf, *slen = (int64_t *)vsl.buf;
    int64_t *orow = (int64_t *)vor.buf;
    uint64_t *oword = (uint64_t *)vow.buf;
    uint64_t tmpl = 0; /* the template's name as the low bytes of a word */
    for (int i = 0; i < k; i++)
        tmpl |= (uint64_t)(unsigned char)name[i] << (8 * i);
    Py_ssize_t row = row0, ns = 0, no = 0;

    Py_BEGIN_ALLOW_THREADS
    while (p < end && row < cap) {
        const unsigned char *b = base + p;
        Py_ssize_t avail = end - p;
        int other = 0;
        uint64_t word = 0;
        Py_ssize_t W = parse_one(b, avail, k, tmpl, ts + row, ids + row, flags + row, dlc + row,
                                 data + 8 * row, &other, &word);
        if (W >= 0) {
            fast[row] = 1;
            if (other) {
                orow[no] = row;
                oword[no++] = word;
            }
            p += W + (b[W] == '\r' ? 2 : 1);
        } else {
            const unsigned char *nl = memchr(b, '\n', (size_t)avail);
            Py_ssize_t L = nl ? (Py_ssize_t)(nl - b) : avail;
            Py_ssize_t len = (L > 0 && b[L - 1] == '\r') ? L - 1 : L;
            fast[row] = 0;
            srow[ns] = row;
            sstart[ns] = p;
            slen[ns++] = len;
            p += nl ? L + 1 : L;
        }
        row++;
    }
    Py_END_ALLOW_THREADS

    for (int i = 0; i < 12; i++)
        PyBuffer_Release(views[i]);
    return Py_BuildValue("nnnn", p, row, ns, no);
fail:
    for (int i = 0; i < got; i++)
        PyBuffer_Release(views[i]);
    return NULL;
}

/* ---------------------------------------------------------------- signal decoding */

/* One signal's plan (float64 fields, in this order, 12 per signal):
 *   first byte, window bytes W (1..8), big-endian (0/1), right shift, length L,
 *   signed (0/1), scale, offset, has missing range (0/1), missing lo, missing hi,
 *   last byte of the signal (NaN where the row's length <= it).
 * L is at most 52, so raw values and the missing lo/hi are exact in a double. */
#define PLAN_FIELDS 12

static PyObject *decode_signals(PyObject *self, PyObject *args)
{
    PyObject *o_data, *o_idx, *o_len, *o_plan, *o_out;
    Py_ssize_t width, nsig, n;
    if (!PyArg_ParseTuple(args, "OnOOOnO", &o_data, &width, &o_idx, &o_len, &o_plan, &nsig, &o_out))
        return NULL;
    Py_buffer vd, vi, vl, vp, vo;
    if (PyObject_GetBuffer(o_idx, &vi, PyBUF_C_CONTIGUOUS) < 0)
        return NULL;
    n = vi.len / 8;
    if (get_buf(o_data, &vd, 0, 0, "data") < 0)
        goto f1;
    if (get_buf(o_len, &vl, 0, n * 8, "lengths") < 0)
        goto f2;
    if (get_buf(o_plan, &vp, 0, nsig * PLAN_FIELDS * 8, "plan") < 0)
        goto f3;
    if (get_buf(o_out, &vo, 1, nsig * n * 8, "out") < 0)
        goto f4;
    if (width < 1 || width > 64) {
        PyErr_SetString(PyExc_ValueError, "payload width must be 1..64");
        goto f5;
    }
    const uint8_t *data = (const uint8_t *)vd.buf;
    const int64_t *idx = (const int64_t *)vi.buf;
    const int64_t *len = (const int64_t *)vl.buf;
    const double *plan = (const double *)vp.buf;
    double *out = (double *)vo.buf;
    Py_ssize_t rows = vd.len / width;
    for (Py_ssize_t i = 0; i < n; i++) {
        if (idx[i] < 0 || idx[i] >= rows) {
            PyErr_SetString(PyExc_IndexError, "row index out of range");
            goto f5;
        }
    }
    for (Py_ssize_t s = 0; s < nsig; s++) {
        const double *q = plan + s * PLAN_FIELDS;
        if (q[0] < 0 || q[1] < 1 || q[1] > 8 || q[0] + q[1] > width || q[4] < 1 || q[4] > 52 ||
            q[3] < 0 || q[3] + q[4] > 8 * q[1]) {
            PyErr_SetString(PyExc_ValueError, "bad signal plan");
            goto f5;
        }
    }

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t s = 0; s < nsig; s++) {
        const double *q = plan + s * PLAN_FIELDS;
        const int b0 = (int)q[0], W = (int)q[1], big = q[2] != 0, sh = (int)q[3], L = (int)q[4];
        const int sgn = q[5] != 0, has_missing = q[8] != 0;
        const double scale = q[6], offset = q[7];
        const int identity = scale == 1.0 && offset == 0.0;
        const uint64_t mlo = (uint64_t)q[9], mhi = (uint64_t)q[10];
        const int64_t last = (int64_t)q[11];
        const uint64_t mask = (((uint64_t)1) << L) - 1, half = (uint64_t)1 << (L - 1);
        /* one 8-byte load per row, inside the row: at b0, or ending at the row's end */
        const int wide = width >= 8;
        const Py_ssize_t base = !wide ? 0 : (b0 + 8 <= width ? b0 : width - 8);
        const int shift = !wide ? 0 : big ? 8 * (int)(base + 8 - b0 - W) + sh : 8 * (int)(b0 - base) + sh;
        double *o = out + s * n;
        for (Py_ssize_t i = 0; i < n; i++) {
            const uint8_t *row = data + idx[i] * width;
            uint64_t v;
            if (wide) {
                v = load64(row + base);
                if (big)
                    v = bswap64(v);
                v = (v >> shift) & mask;
            } else {
                const uint8_t *r = row + b0;
                v = 0;
                if (big)
                    for (int j = 0; j < W; j++) v = (v << 8) | r[j];
                else
                    for (int j = W - 1; j >= 0; j--) v = (v << 8) | r[j];
                v = (v >> sh) & mask;
            }
            double x;
            if ((has_missing && v >= mlo && v <= mhi) || len[i] <= last) {
                x = NAN;
            } else {
                double f = sgn ? (double)((int64_t)(v ^ half) - (int64_t)half) : (double)v;
                if (identity) {
                    x = f;
                } else {
                    x = f * scale; /* built with -ffp-contract=off: rounded, then added */
                    if (offset != 0.0)
                        x += offset;
                }
            }
            o[i] = x;
        }
    }
    Py_END_ALLOW_THREADS

    PyBuffer_Release(&vo);
    PyBuffer_Release(&vp);
    PyBuffer_Release(&vl);
    PyBuffer_Release(&vd);
    PyBuffer_Release(&vi);
    Py_RETURN_NONE;
f5:
    PyBuffer_Release(&vo);
f4:
    PyBuffer_Release(&vp);
f3:
    PyBuffer_Release(&vl);
f2:
    PyBuffer_Release(&vd);
f1:
    PyBuffer_Release(&vi);
    return NULL;
}


/* ------------------------------------------------------------------ row assembly */

/* assemble_rows(frames, parts, time_out, pgn_out, sa_out, matrix, stride) -> rows
 *
 * A chunk's (channels x rows) matrix from its decoded samples (gtrac_id.rows.RowParts):
 * ``parts`` is a tuple of (t, pgn, sa, fi, cis, values) per message: sample times
 * (float64, n), the PGN (int), sources (uint8, n), the index in the chunk of each
 * sample's frame (int64, n, below ``frames``), the channel indices (int64, k) and a
 * tuple of k float64 arrays of n values.  A sample's row is the rank of its frame
 * among the frames that carry a sample, so rows are in bus order without a sort.
 * Every cell of rows [0, rows) is written: each channel's row of the matrix is set to
 * NaN and then given its samples, one channel at a time, so that a channel's values
 * (512 kB for 65,536 rows) stay in the core's cache between the two passes and the
 * matrix needs no reset between chunks.  GIL released for the passes.
 */
#define MAX_PARTS 4096
#define MAX_VALUES 64

typedef struct {
    Py_buffer t, sa, fi, cis;
    Py_buffer v[MAX_VALUES];
    int nv, got;
    uint32_t pgn;
    Py_ssize_t n;
} part_view;

static void release_part(part_view *pv)
{
    Py_buffer *fixed[4] = {&pv->t, &pv->sa, &pv->fi, &pv->cis};
    for (int i = 0; i < pv->got && i < 4; i++)
        PyBuffer_Release(fixed[i]);
    for (int i = 0; i < pv->nv; i++)
        PyBuffer_Release(&pv->v[i]);
}

static int get_part(PyObject *item, part_view *pv)
{
    PyObject *o_t, *o_sa, *o_fi, *o_cis, *o_vals;
    unsigned long pgn;
    pv->got = pv->nv = 0;
    if (!PyTuple_Check(item) || !PyArg_ParseTuple(item, "OkOOOO", &o_t, &pgn, &o_sa, &o_fi, &o_cis, &o_vals)) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "assemble_rows: a part must be (t, pgn, sa, fi, cis, values)");
        return -1;
    }
    pv->pgn = (uint32_t)pgn;
    PyObject *objs[4] = {o_t, o_sa, o_fi, o_cis};
    Py_buffer *fixed[4] = {&pv->t, &pv->sa, &pv->fi, &pv->cis};
    for (; pv->got < 4; pv->got++)
        if (get_buf(objs[pv->got], fixed[pv->got], 0, 0, "assemble_rows") < 0)
            return -1;
    pv->n = pv->fi.len / 8;
    if (!PyTuple_Check(o_vals) || PyTuple_GET_SIZE(o_vals) != pv->cis.len / 8 || PyTuple_GET_SIZE(o_vals) > MAX_VALUES) {
        PyErr_SetString(PyExc_ValueError, "assemble_rows: values must be a tuple of one array per channel index (at most 64)");
        return -1;
    }
    if (pv->t.len < pv->n * 8 || pv->sa.len < pv->n) {
        PyErr_SetString(PyExc_ValueError, "assemble_rows: times, sources and frame indices differ in length");
        return -1;
    }
    for (Py_ssize_t c = 0; c < PyTuple_GET_SIZE(o_vals); c++) {
        if (get_buf(PyTuple_GET_ITEM(o_vals, c), &pv->v[c], 0, pv->n * 8, "assemble_rows values") < 0)
            return -1;
        pv->nv++;
    }
    return 0;
}

static PyObject *assemble_rows(PyObject *self, PyObject *args)
{
    Py_ssize_t frames, stride;
    PyObject *o_parts, *o_tout, *o_pout, *o_saout, *o_mat;
    if (!PyArg_ParseTuple(args, "nOOOOOn", &frames, &o_parts, &o_tout, &o_pout, &o_saout, &o_mat, &stride))
        return NULL;
    if (!PyTuple_Check(o_parts) || PyTuple_GET_SIZE(o_parts) > MAX_PARTS || frames < 0 || stride < 0) {
        PyErr_SetString(PyExc_ValueError, "assemble_rows: parts must be a tuple of at most 4096, frames and stride >= 0");
        return NULL;
    }
    Py_ssize_t np_ = PyTuple_GET_SIZE(o_parts), got = 0, rows = 0;
    part_view *pv = PyMem_Calloc(np_ ? np_ : 1, sizeof(part_view));
    int64_t *rank = PyMem_Malloc((frames ? frames : 1) * sizeof(int64_t));
    Py_buffer vto, vpo, vso, vm;
    Py_buffer *outs[4] = {&vto, &vpo, &vso, &vm};
    PyObject *oobjs[4] = {o_tout, o_pout, o_saout, o_mat};
    int gotout = 0;
    if (pv == NULL || rank == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    for (; got < np_; got++)
        if (get_part(PyTuple_GET_ITEM(o_parts, got), &pv[got]) < 0) {
            got++;
            goto done;
        }
    for (; gotout < 4; gotout++)
        if (get_buf(oobjs[gotout], outs[gotout], 1, 0, "assemble_rows out") < 0)
            goto done;
    memset(rank, 0, (frames ? frames : 1) * sizeof(int64_t));
    for (Py_ssize_t p = 0; p < np_; p++) {
        const int64_t *fi = (const int64_t *)pv[p].fi.buf;
        for (Py_ssize_t j = 0; j < pv[p].n; j++) {
            if (fi[j] < 0 || fi[j] >= frames) {
                PyErr_SetString(PyExc_IndexError, "assemble_rows: frame index out of range");
                goto done;
            }
            rank[fi[j]] = 1; /* two samples of one frame (none are): the later one's row */
        }
    }
    for (Py_ssize_t f = 0; f < frames; f++) { /* carried -> rank (-1: no sample) */
        int64_t c = rank[f];
        rank[f] = c ? rows : -1;
        rows += c;
    }
    Py_ssize_t nchan = stride ? vm.len / 8 / stride : 0;
    if (rows > stride || vto.len < rows * 8 || vpo.len < rows * 4 || vso.len < rows || (rows && nchan == 0)) {
        PyErr_SetString(PyExc_ValueError, "assemble_rows: the outputs are smaller than the chunk's rows");
        goto done;
    }
    for (Py_ssize_t p = 0; p < np_; p++) {
        const int64_t *cis = (const int64_t *)pv[p].cis.buf;
        for (int c = 0; c < pv[p].nv; c++)
            if (cis[c] < 0 || cis[c] >= nchan) {
                PyErr_SetString(PyExc_ValueError, "assemble_rows: channel index out of range");
                goto done;
            }
    }
    {
        double *tout = (double *)vto.buf, *mat = (double *)vm.buf;
        uint32_t *pout = (uint32_t *)vpo.buf;
        uint8_t *saout = (uint8_t *)vso.buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t p = 0; p < np_; p++) {
            const int64_t *fi = (const int64_t *)pv[p].fi.buf;
            const double *t = (const double *)pv[p].t.buf;
            const uint8_t *sa = (const uint8_t *)pv[p].sa.buf;
            for (Py_ssize_t j = 0; j < pv[p].n; j++) {
                int64_t r = rank[fi[j]];
                tout[r] = t[j];
                pout[r] = pv[p].pgn;
                saout[r] = sa[j];
            }
        }
        for (Py_ssize_t ch = 0; ch < nchan; ch++) {
            double *dst = mat + ch * stride;
            for (Py_ssize_t r = 0; r < rows; r++)
                dst[r] = NAN;
            for (Py_ssize_t p = 0; p < np_; p++) {
                const int64_t *cis = (const int64_t *)pv[p].cis.buf;
                for (int c = 0; c < pv[p].nv; c++) {
                    if (cis[c] != ch)
                        continue;
                    const int64_t *fi = (const int64_t *)pv[p].fi.buf;
                    const double *src = (const double *)pv[p].v[c].buf;
                    for (Py_ssize_t j = 0; j < pv[p].n; j++)
                        dst[rank[fi[j]]] = src[j];
                }
            }
        }
        Py_END_ALLOW_THREADS
    }
done:
    for (int i = 0; i < gotout; i++)
        PyBuffer_Release(outs[i]);
    for (Py_ssize_t p = 0; p < got; p++)
        release_part(&pv[p]);
    PyMem_Free(pv);
    PyMem_Free(rank);
    if (PyErr_Occurred())
        return NULL;
    return PyLong_FromSsize_t(rows);
}

/* epoch_ns(time_s, out): epoch seconds (float64) -> int64 nanoseconds to the
 * microsecond, as gtrac_id.rows.epoch_ns: floor(t) * 1e9 + rint((t - floor(t)) * 1e6) * 1000
 * (rint: round half to even, as numpy.rint).  One pass, GIL released. */
static PyObject *epoch_ns(PyObject *self, PyObject *args)
{
    PyObject *o_t, *o_out;
    if (!PyArg_ParseTuple(args, "OO", &o_t, &o_out))
        return NULL;
    Py_buffer vt, vo;
    if (get_buf(o_t, &vt, 0, 0, "time_s") < 0)
        return NULL;
    Py_ssize_t n = vt.len / 8;
    if (get_buf(o_out, &vo, 1, n * 8, "out") < 0) {
        PyBuffer_Release(&vt);
        return NULL;
    }
    const double *t = (const double *)vt.buf;
    int64_t *out = (int64_t *)vo.buf;
    int bad = 0;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++) {
        double whole = floor(t[i]);
        if (!(whole > -9.2e9 && whole < 9.2e9)) { /* not finite, or past int64 nanoseconds */
            bad = 1;
            break;
        }
        out[i] = (int64_t)whole * 1000000000 + (int64_t)rint((t[i] - whole) * 1e6) * 1000;
    }
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&vo);
    PyBuffer_Release(&vt);
    if (bad) {
        PyErr_SetString(PyExc_ValueError, "epoch_ns: a time is not finite or out of range");
        return NULL;
    }
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"candump_lines", candump_lines, METH_VARARGS,
     "candump_lines(buf, p, end, k, name, row0, cap, ts, ids, flags, dlc, data, fast, "
     "slow_row, slow_start, slow_len, other_row, other_word) -> (p, row, n_slow, n_other)"},
    {"decode_signals", decode_signals, METH_VARARGS,
     "decode_signals(data, width, idx, lengths, plan, nsig, out) -> None"},
    {"epoch_ns", epoch_ns, METH_VARARGS, "epoch_ns(time_s, out) -> None"},
    {"assemble_rows", assemble_rows, METH_VARARGS,
     "assemble_rows(frames, parts, time_out, pgn_out, sa_out, matrix, stride) -> rows"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_ckernels", "Compiled kernels of gtrac-id's decode path.", -1, methods,
};

PyMODINIT_FUNC PyInit__ckernels(void)
{
    init_tables();
    return PyModule_Create(&module);
}
