/* The compiled estimator: the common case of AttitudeEstimator.feed() in C.
 *
 * Hand-written: the binding only. It holds the compiled estimator's state (the ring of
 * samples, the node sets, the work copy a sample runs on) and its Python type; every rule
 * it applies is a translation of satphase/core/rules.py (the sr_* functions, generated into
 * satphase/core/_rkmk.c before this file is included, with the FP_* constants and the L_*,
 * S_* and INTERVAL_* indices of the rules): the sample's checks and fields, the interval's
 * integration (sr_interval_steps), the loop record's sums. Built with -ffp-contract=off and
 * without fast-math, so the results are bit-identical to the interpreted rules.
 *
 * Anything rare is "not handled": the sample is abandoned BEFORE the authoritative state
 * changes (the work is done on a copy, committed only on success) and Python redoes it by
 * the reference path: validation problems, out-of-order stamps, a run's first two samples
 * (the initial state, the first interval's vetting), an interval whose stencil is not
 * known to be well conditioned (Python decides, FP_NODES), a loop closing in a warm-up
 * trial, max_substeps, a gyrostat sample whose frozen orbit is stale (its re-evaluation,
 * satphase/core/gyrostat.py, is Python only), a translated rule that failed (where Python
 * raises). Loop returns and open arcs are found here and their events made by Python (the
 * closer).
 */

#include <stddef.h>
#include <string.h>

#define FP_MAXM 16          /* most stencil nodes */
#define FP_CAP 20           /* most samples kept (interpolation_order <= 10, look-ahead <= 8) */
#define FP_MAXROWS 13       /* most stage rows (dop853: 12 stages + the error stage) */
#define FP_NODESETS 64      /* stencil node sets remembered */
#define FP_RING 256         /* the ring's buffer (>= 2 FP_CAP entries: see fp_sample) */
typedef char fp_ring_is_large_enough[FP_RING >= 2 * FP_CAP ? 1 : -1];

#define FP_OK 0
#define FP_FALLBACK 1       /* Python redoes the sample */
#define FP_NODES 2          /* Python is to say whether pending_nodes are well conditioned */
#define FP_FULL 3           /* the output arrays are full */

/* What one sample may change (copied, changed, committed on success). */
typedef struct {
    double att[4], mom[3], time, step_guess, energy;
    long long count, first_index, next_end, last_stamp;
    long long accepted, n_sub, n_rej, n_gauge;     /* work since the last take_work() */
    int tableau;                                    /* 0 dop853, 1 dopri5 */
    int has_guess;                                  /* step_guess set (Python: not None) */
    int ring_len, ring_base;
    double loop[L_N];
    /* The ring (the deque of samples): ring_len entries from ring_base of the FastPath's
     * buffers, which every copy of the state shares. Nothing a copy uses is changed under
     * it: a sample is appended after the used entries, the oldest dropped by moving
     * ring_base (fp_sample), so a state is copied without its samples. */
    long long *stamp;
    double (*fields)[9], *sep_inv, *int_norm, (*moments)[3];
} fp_core;

static void fp_core_copy(fp_core *dst, const fp_core *src) { *dst = *src; }

typedef struct {
    PyObject_HEAD
    int loaded, has_loop;
    int order, lookahead, cap, integrator;          /* integrator: 0 dop853, 1 dopri5, 2 auto */
    long long max_substeps, origin;
    double tolerance, closure, open_arc, triangle, internal_zero, spatial[3], norm;
    fp_core core;
    fp_core trial;              /* the warm-up's trial interval works on this copy */
    int n_sets, next_set, last_set;
    int set_m[FP_NODESETS];
    double set_nodes[FP_NODESETS][FP_MAXM];
    /* The stencil conditioned_stencil keeps of each set (a gap, or the one-sided stencils
     * of a run's first intervals, lower it): set_km nodes (0: not usable here), their
     * indices in the set and their values; the weights at the stages are over those. */
    int set_km[FP_NODESETS], set_idx[FP_NODESETS][FP_MAXM];
    double set_kx[FP_NODESETS][FP_MAXM];
    double set_w[FP_NODESETS][2][FP_MAXROWS * FP_MAXM];
    int pending_m;
    double pending_nodes[FP_MAXM];
    PyObject *closer;           /* borrowed, during feed/feed_block: closes a loop in Python */
    Py_ssize_t index;           /* the sample being fed (for the closer) */
    long long ring_stamp[FP_RING];      /* the ring's buffers (fp_core) */
    double ring_fields[FP_RING][9], ring_sep_inv[FP_RING], ring_int_norm[FP_RING];
    double ring_moments[FP_RING][3];
} FastPath;

/* Point w's ring at entry ``base`` of the buffers. */
static void fp_ring_at(FastPath *fp, fp_core *w, int base)
{
    w->ring_base = base;
    w->stamp = fp->ring_stamp + base;
    w->fields = fp->ring_fields + base;
    w->sep_inv = fp->ring_sep_inv + base;
    w->int_norm = fp->ring_int_norm + base;
    w->moments = fp->ring_moments + base;
}

static const int FP_ROWS[2] = {ROWS_dop853, ROWS_dopri5};
static const double *const FP_C[2] = {FP_C_dop853, FP_C_dopri5};
static const double FP_EXPONENT[2] = {FP_EXPONENT_dop853, FP_EXPONENT_dopri5};

static int fp_doubles(PyObject *seq, double *out, Py_ssize_t n)
{
    PyObject *fast = PySequence_Fast(seq, "expected a sequence");
    Py_ssize_t i;
    int ok = 1;
    if (fast == NULL) {
        PyErr_Clear();
        return 0;
    }
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        ok = 0;
    } else {
        PyObject **items = PySequence_Fast_ITEMS(fast);
        for (i = 0; i < n && ok; i++)
            ok = sp_float(items[i], &out[i]);
    }
    Py_DECREF(fast);
    return ok;
}

static PyObject *fp_doubles_tuple(const double *v, int n)
{
    PyObject *t = PyTuple_New(n);
    int i;
    if (t == NULL)
        return NULL;
    for (i = 0; i < n; i++) {
        PyObject *x = PyFloat_FromDouble(v[i]);
        if (x == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, x);
    }
    return t;
}

/* _inspect (no problem) + _prepare into ring slot k; 0 ok, 1 not handled. */
static int fp_prepare(const FastPath *fp, const double *in, const double *lo, fp_core *w, int k)
{
    int fail = 0;
    sp_t4 problem = sr_sample_problem(in, lo, fp->triangle, &fail);
    sp_t2 more;
    if (fail || problem.v[0] != SR_SAMPLE_OK)
        return 1;
    more = sr_sample_fields(in, lo, problem.v[2], w->fields[k], &fail);
    if (fail)
        return 1;
    w->sep_inv[k] = more.v[0];
    w->int_norm[k] = more.v[1];
    memcpy(w->moments[k], problem.v + 1, 3 * sizeof(double));
    return 0;
}

/* ------------------------------------------------------------------ the rules' glue */
/* _omega_energy (rules.omega_energy): E, and omega_B into omega unless NULL. */
static inline double fp_omega_energy(const double *f, const double *p, double *omega)
{
    int fail = 0;
    sp_t4 r = sr_omega_energy(f, p, &fail);
    if (omega != NULL)
        memcpy(omega, r.v, 3 * sizeof(double));
    return r.v[3];
}

/* LoopRecord.add_sample for ring slot k (rules.sample_period, rules.add_sample); 0 ok, 1
 * where Python raises or where a gyrostat's frozen orbit is to be evaluated again (by the
 * reference: LoopRecord._period_at). */
static int fp_add_sample(double *L, double time, const double *p, double energy,
                         const fp_core *w, int k, double internal_zero)
{
    int fail = 0;
    double period = sr_sample_period(L, time, p, energy, w->fields[k], w->moments[k],
                                     w->int_norm[k], internal_zero, &fail);
    if (fail || period == SR_NEEDS_ORBIT)
        return 1;
    sr_add_sample(L, time, p, energy, w->fields[k], w->moments[k], w->sep_inv[k],
                  w->int_norm[k], internal_zero, period, &fail);
    return fail;
}

/* ------------------------------------------------------------------ interpolation.py */
/* lagrange_weights(nodes, points) into W[P][m]: the same element-wise operations. */
/* The node set's index, or -1 (then pending_nodes holds it for Python). */
static int fp_same_nodes(const FastPath *fp, int n, const double *x, int m)
{
    int i;
    if (fp->set_m[n] != m)
        return 0;
    for (i = 0; i < m; i++) {
        if (fp->set_nodes[n][i] != x[i])
            return 0;
    }
    return 1;
}

static int fp_find_nodes(FastPath *fp, const double *x, int m)
{
    int n;
    /* Regular telemetry meets the same set interval after interval: the last one first. */
    if (fp->last_set < fp->n_sets && fp_same_nodes(fp, fp->last_set, x, m))
        return fp->last_set;
    for (n = 0; n < fp->n_sets; n++) {
        if (fp_same_nodes(fp, n, x, m)) {
            fp->last_set = n;
            return n;
        }
    }
    fp->pending_m = m;
    memcpy(fp->pending_nodes, x, sizeof(double) * (size_t)m);
    return -1;
}

/* ------------------------------------------------------------------ estimator.py */
/* _close_loop in Python: closer(index, kind, loop, attitude, momentum, time, energy,
 * entry) -> the next loop's record (LOOP_LAYOUT), or None (then not handled). */
static int fp_close(FastPath *fp, fp_core *w, int kind, int slot)
{
    PyObject *result, *entry;
    int ok;
    if (fp->closer == NULL)
        return 1;
    entry = Py_BuildValue("(LNddN)", w->stamp[slot], fp_doubles_tuple(w->fields[slot], 9),
                          w->sep_inv[slot], w->int_norm[slot],
                          fp_doubles_tuple(w->moments[slot], 3));
    if (entry == NULL) {
        PyErr_Clear();
        return 1;
    }
    result = PyObject_CallFunction(fp->closer, "niNNNddN", fp->index, kind,
                                   fp_doubles_tuple(w->loop, L_N), fp_doubles_tuple(w->att, 4),
                                   fp_doubles_tuple(w->mom, 3), w->time, w->energy, entry);
    if (result == NULL) {
        PyErr_Clear();
        return 1;
    }
    ok = result != Py_None && fp_doubles(result, w->loop, L_N);
    Py_DECREF(result);
    return !ok;
}

/* _integrate_interval(end, last) without its rare branches; writes the state at the
 * interval's end (stamp, attitude, momentum, omega) to *stamp_out and state[10]. */
static int fp_interval(FastPath *fp, fp_core *w, long long end, long long last,
                       long long *stamp_out, double *state)
{
    long long first = last - fp->order + 1, t_left_ns, t_right_ns, span_ns, status;
    int lo, left, m, i, set, tab, km, fail = 0;
    const int *idx;
    const double *kx;
    double x[FP_MAXM], span, t_left, omega[3], speed, st[S_N] = {0.0}, vals[FP_MAXM * 9];
    double *L = fp->has_loop ? w->loop : NULL, no_loop[L_N];
    if (first < 0)
        first = 0;
    lo = (int)(first - w->first_index);
    left = (int)(end - 1 - first);
    m = (int)(last - first + 1);
    if (lo < 0 || m > FP_MAXM || lo + m > w->ring_len || left < 0 || left + 1 >= m)
        return FP_FALLBACK;
    t_left_ns = w->stamp[lo + left];
    t_right_ns = w->stamp[lo + left + 1];
    span_ns = t_right_ns - t_left_ns;
    if (span_ns <= 0 || span_ns >= (1LL << 53))
        return FP_FALLBACK;
    for (i = 0; i < m; i++) {
        long long d = w->stamp[lo + i] - t_left_ns;
        if (d >= (1LL << 53) || d <= -(1LL << 53))
            return FP_FALLBACK;
        x[i] = (double)d / (double)span_ns;
    }
    set = fp_find_nodes(fp, x, m);
    if (set < 0)
        return FP_NODES;
    km = fp->set_km[set];     /* the stencil kept (all of it but after a gap) */
    if (km == 0)
        return FP_FALLBACK;
    idx = fp->set_idx[set];
    kx = fp->set_kx[set];
    for (i = 0; i < km; i++)     /* the kept stencil's (J, v), node by node */
        memcpy(vals + 9 * i, w->fields[lo + idx[i]], 9 * sizeof(double));
    if (t_left_ns - fp->origin >= (1LL << 53) || t_right_ns - fp->origin >= (1LL << 53))
        return FP_FALLBACK;
    span = (double)span_ns * FP_NS;
    t_left = (double)(t_left_ns - fp->origin) * FP_NS;
    speed = sr_interval_speed(w->fields[lo + left], w->mom, &fail);
    if (fp->integrator == 2)
        w->tableau = (int)sr_auto_tableau(span, speed, &fail);
    tab = w->tableau;
    if (!w->has_guess) {        /* the run's first interval: AdaptiveStepper.first_step */
        w->step_guess = sr_first_step(span, speed, &fail);
        w->has_guess = 1;
    }
    if (fail)
        return FP_FALLBACK;
    memcpy(st + S_ATTITUDE, w->att, sizeof w->att);
    memcpy(st + S_MOMENTUM, w->mom, sizeof w->mom);
    st[S_TIME] = w->time;
    st[S_ENERGY] = w->energy;
    st[S_STEP_GUESS] = w->step_guess;
    for (;;) {      /* rules.interval_steps, and the loops it returns to close (in Python) */
        status = sr_interval_steps(
            st, L != NULL ? L : no_loop, L != NULL, kx, km, vals, fp->set_w[set][tab],
            FP_C[tab], FP_ROWS[tab], tab, FP_EXPONENT[tab], span, t_left,
            (double)(t_right_ns - fp->origin) * FP_NS, fp->tolerance, fp->closure,
            fp->max_substeps, fp->norm != 0.0 ? fp->norm : 1.0, fp->spatial, 0, &fail);
        if (fail)
            return FP_FALLBACK;
        memcpy(w->att, st + S_ATTITUDE, sizeof w->att);
        memcpy(w->mom, st + S_MOMENTUM, sizeof w->mom);
        w->time = st[S_TIME];
        w->energy = st[S_ENERGY];
        w->step_guess = st[S_STEP_GUESS];
        w->n_sub += (long long)st[S_ACCEPTED];
        w->n_rej += (long long)st[S_REJECTED];
        w->n_gauge += (long long)st[S_GAUGE_CHANGES];
        st[S_ACCEPTED] = st[S_REJECTED] = st[S_GAUGE_CHANGES] = 0.0;
        if (status == INTERVAL_DONE)
            break;
        if (status != INTERVAL_RETURNED || fp_close(fp, w, 0, lo + left + 1))
            return FP_FALLBACK;
    }
    {
        int right = lo + left + 1;
        double energy = fp_omega_energy(w->fields[right], w->mom, omega);
        if (L != NULL) {
            if (fp_add_sample(L, w->time, w->mom, energy, w, right, fp->internal_zero))
                return FP_FALLBACK;
            if (sr_open_arc_due(L, fp->open_arc, &fail) && fp_close(fp, w, 1, right))
                return FP_FALLBACK;               /* an open arc, closed in Python */
        }
    }
    *stamp_out = t_right_ns;
    memcpy(state, w->att, 4 * sizeof(double));
    memcpy(state + 4, w->mom, 3 * sizeof(double));
    memcpy(state + 7, omega, 3 * sizeof(double));
    return FP_OK;
}

/* feed() of one sample on the work copy; up to max_out states written. */
static int fp_sample(FastPath *fp, fp_core *w, long long stamp, const double *inertia,
                     const double *internal, long long *stamps, double *states, int max_out,
                     int *n_out)
{
    int k, status;
    if (stamp <= w->last_stamp)
        return FP_FALLBACK;
    if (w->ring_len == fp->cap) {     /* the deque drops its oldest sample */
        fp_ring_at(fp, w, w->ring_base + 1);
        w->ring_len--;
        w->first_index++;
    }
    if (w->ring_base + w->ring_len >= FP_RING) {
        /* The buffers' end: the entries move to their start. With FP_RING >= 2 FP_CAP the
         * two places do not overlap, so the committed state (if this sample is not
         * handled) still finds its entries where they were. */
        size_t n = (size_t)w->ring_len;
        memcpy(fp->ring_stamp, w->stamp, n * sizeof(long long));
        memcpy(fp->ring_fields, w->fields, n * sizeof(w->fields[0]));
        memcpy(fp->ring_sep_inv, w->sep_inv, n * sizeof(double));
        memcpy(fp->ring_int_norm, w->int_norm, n * sizeof(double));
        memcpy(fp->ring_moments, w->moments, n * sizeof(w->moments[0]));
        fp_ring_at(fp, w, 0);
    }
    k = w->ring_len;
    if (fp_prepare(fp, inertia, internal, w, k))
        return FP_FALLBACK;
    w->stamp[k] = stamp;
    w->ring_len++;
    w->accepted++;
    w->last_stamp = stamp;
    w->count++;
    *n_out = 0;
    if (w->count < fp->order) {
        /* Warm-up (_vet_newest_interval): the newest interval over the samples there are,
         * tried on a copy and forgotten; a loop closing in it is left to Python. */
        if (w->next_end == 1) {
            PyObject *closer = fp->closer;
            long long trial_stamp;
            double trial_state[10];
            fp_core *t = &fp->trial;
            fp_core_copy(t, w);
            fp->closer = NULL;
            status = fp_interval(fp, t, w->count - 1, w->count - 1, &trial_stamp,
                                 trial_state);
            fp->closer = closer;
            if (status != FP_OK)
                return status == FP_NODES ? FP_NODES : FP_FALLBACK;
            if (!isfinite(t->att[0] + t->att[1] + t->att[2] + t->att[3] + t->mom[0]
                          + t->mom[1] + t->mom[2] + t->energy))
                return FP_FALLBACK;
            w->tableau = t->tableau;    /* as Python's: the trial's choice is kept */
        }
    }
    while (w->count >= fp->order && w->next_end <= w->count - 1 - fp->lookahead) {
        if (*n_out >= max_out)
            return FP_FALLBACK;   /* cannot happen: at most FP_CAP - 1 intervals wait */
        status = fp_interval(fp, w, w->next_end, w->count - 1, stamps + *n_out,
                             states + 10 * *n_out);
        if (status != FP_OK)
            return status;
        (*n_out)++;
        w->next_end++;
    }
    /* _check_finite */
    if (!isfinite(w->att[0] + w->att[1] + w->att[2] + w->att[3] + w->mom[0] + w->mom[1]
                  + w->mom[2] + w->energy))
        return FP_FALLBACK;
    return FP_OK;
}

/* ------------------------------------------------------------------ the Python type */
static void fp_dealloc(PyObject *self) { PyObject_Free(self); }

static PyTypeObject FastPathType;

/* new(order, lookahead, integrator, tolerance, max_substeps, closure, open_arc, triangle,
 *     internal_zero) */
static PyObject *fp_new(PyObject *mod, PyObject *args)
{
    FastPath *fp;
    int order, lookahead, integrator;
    long long max_substeps;
    double tolerance, closure, open_arc, triangle, internal_zero;
    (void)mod;
    if (!PyArg_ParseTuple(args, "iiidLdddd", &order, &lookahead, &integrator, &tolerance,
                          &max_substeps, &closure, &open_arc, &triangle, &internal_zero))
        return NULL;
    if (order < 2 || order > FP_MAXM || lookahead < 0 || order + lookahead + 1 > FP_CAP ||
            integrator < 0 || integrator > 2) {
        Py_RETURN_NONE;         /* outside what the fast path supports: Python only */
    }
    fp = PyObject_New(FastPath, &FastPathType);
    if (fp == NULL)
        return NULL;
    memset((char *)fp + sizeof(PyObject), 0, sizeof(FastPath) - sizeof(PyObject));
    fp->order = order;
    fp->lookahead = lookahead;
    fp->cap = order + lookahead + 1;
    fp->integrator = integrator;
    fp->tolerance = tolerance;
    fp->max_substeps = max_substeps;
    fp->closure = closure;
    fp->open_arc = open_arc;
    fp->triangle = triangle;
    fp->internal_zero = internal_zero;
    return (PyObject *)fp;
}

/* load(origin, spatial, norm, (att4, mom3, time, step_guess, energy),
 *      (count, first_index, next_end, last_stamp, tableau, has_guess),
 *      [(stamp, fields9, separatrix_inverse, internal_norm, moments3)], loop or None) */
static PyObject *fp_load(PyObject *self, PyObject *args)
{
    FastPath *fp = (FastPath *)self;
    long long origin, ints[6];
    PyObject *spatial, *dstate, *istate, *ring, *loop;
    double norm, d[10];
    fp_core *w = &fp->core;
    Py_ssize_t i, n;
    fp->loaded = 0;
    if (!PyArg_ParseTuple(args, "LOdOOOO", &origin, &spatial, &norm, &dstate, &istate, &ring,
                          &loop))
        return NULL;
    if (!fp_doubles(spatial, fp->spatial, 3) || !fp_doubles(dstate, d, 10) ||
            !PyArg_ParseTuple(istate, "LLLLLL", &ints[0], &ints[1], &ints[2], &ints[3],
                              &ints[4], &ints[5]) || !PyList_Check(ring)) {
        PyErr_SetString(PyExc_ValueError, "load: bad state");
        return NULL;
    }
    n = PyList_GET_SIZE(ring);
    if (n > fp->cap) {
        PyErr_SetString(PyExc_ValueError, "load: too many samples");
        return NULL;
    }
    memset(w, 0, sizeof *w);
    fp_ring_at(fp, w, 0);
    fp->origin = origin;
    fp->norm = norm;
    memcpy(w->att, d, 4 * sizeof(double));
    memcpy(w->mom, d + 4, 3 * sizeof(double));
    w->time = d[7]; w->step_guess = d[8]; w->energy = d[9];
    w->count = ints[0]; w->first_index = ints[1]; w->next_end = ints[2];
    w->last_stamp = ints[3]; w->tableau = (int)ints[4]; w->has_guess = ints[5] != 0;
    for (i = 0; i < n; i++) {
        PyObject *fields, *moments;
        if (!PyArg_ParseTuple(PyList_GET_ITEM(ring, i), "LOddO", &w->stamp[i], &fields,
                              &w->sep_inv[i], &w->int_norm[i], &moments) ||
                !fp_doubles(fields, w->fields[i], 9) || !fp_doubles(moments, w->moments[i], 3)) {
            PyErr_SetString(PyExc_ValueError, "load: bad sample");
            return NULL;
        }
    }
    w->ring_len = (int)n;
    fp->has_loop = loop != Py_None;
    if (fp->has_loop && !fp_doubles(loop, w->loop, L_N)) {
        PyErr_SetString(PyExc_ValueError, "load: bad loop record");
        return NULL;
    }
    fp->loaded = 1;
    Py_RETURN_NONE;
}

/* dump() -> the load() arguments after the origin, spatial and norm, as tuples. */
static PyObject *fp_dump(PyObject *self, PyObject *noargs)
{
    FastPath *fp = (FastPath *)self;
    fp_core *w = &fp->core;
    double d[10];
    PyObject *ring, *dstate, *istate, *loop;
    int i;
    (void)noargs;
    memcpy(d, w->att, 4 * sizeof(double));
    memcpy(d + 4, w->mom, 3 * sizeof(double));
    d[7] = w->time; d[8] = w->step_guess; d[9] = w->energy;
    ring = PyList_New(w->ring_len);
    if (ring == NULL)
        return NULL;
    for (i = 0; i < w->ring_len; i++) {
        PyObject *item = Py_BuildValue("(LNddN)", w->stamp[i],
                                       fp_doubles_tuple(w->fields[i], 9), w->sep_inv[i],
                                       w->int_norm[i], fp_doubles_tuple(w->moments[i], 3));
        if (item == NULL) {
            Py_DECREF(ring);
            return NULL;
        }
        PyList_SET_ITEM(ring, i, item);
    }
    dstate = fp_doubles_tuple(d, 10);
    istate = Py_BuildValue("(LLLLii)", w->count, w->first_index, w->next_end, w->last_stamp,
                           w->tableau, w->has_guess);
    if (fp->has_loop) {
        loop = fp_doubles_tuple(w->loop, L_N);
    } else {
        Py_INCREF(Py_None);
        loop = Py_None;
    }
    return Py_BuildValue("(NNNN)", dstate, istate, ring, loop);
}

/* take_work() -> (accepted, substeps, rejected substeps, gauge changes) since the last
 * call (then zeroed). */
static PyObject *fp_take_work(PyObject *self, PyObject *noargs)
{
    fp_core *w = &((FastPath *)self)->core;
    PyObject *out = Py_BuildValue("(LLLL)", w->accepted, w->n_sub, w->n_rej, w->n_gauge);
    (void)noargs;
    w->accepted = w->n_sub = w->n_rej = w->n_gauge = 0;
    return out;
}

/* pending_nodes() -> the stencil nodes last met that are not known yet. */
static PyObject *fp_pending(PyObject *self, PyObject *noargs)
{
    FastPath *fp = (FastPath *)self;
    (void)noargs;
    return fp_doubles_tuple(fp->pending_nodes, fp->pending_m);
}

/* add_nodes(nodes, kept): remember a node set and the indices of the nodes Python's
 * conditioned_stencil keeps of it (all of them where it is well conditioned); the [0, 1]
 * weights over those are computed here. A kept stencil without the interval's ends (0 and
 * 1) is not used (the reference then runs). */
static PyObject *fp_add_nodes(PyObject *self, PyObject *args)
{
    FastPath *fp = (FastPath *)self;
    PyObject *nodes, *kept, *fast;
    int slot, tab, km, k, ends = 0;
    Py_ssize_t m;
    if (!PyArg_ParseTuple(args, "OO", &nodes, &kept))
        return NULL;
    m = PySequence_Size(nodes);
    if (m < 2 || m > FP_MAXM) {
        PyErr_SetString(PyExc_ValueError, "add_nodes: bad node count");
        return NULL;
    }
    if (fp->n_sets < FP_NODESETS) {
        slot = fp->n_sets++;
    } else {
        slot = fp->next_set;
        fp->next_set = (fp->next_set + 1) % FP_NODESETS;
    }
    fp->set_m[slot] = 0;  /* invalid until filled */
    if (!fp_doubles(nodes, fp->set_nodes[slot], m)) {
        PyErr_SetString(PyExc_ValueError, "add_nodes: nodes must be floats");
        return NULL;
    }
    fast = PySequence_Fast(kept, "add_nodes: kept must be a sequence");
    if (fast == NULL)
        return NULL;
    km = (int)PySequence_Fast_GET_SIZE(fast);
    if (km < 2 || km > m) {
        Py_DECREF(fast);
        PyErr_SetString(PyExc_ValueError, "add_nodes: bad kept count");
        return NULL;
    }
    for (k = 0; k < km; k++) {
        long i = PyLong_AsLong(PySequence_Fast_GET_ITEM(fast, k));
        if ((i == -1 && PyErr_Occurred()) || i < 0 || i >= m ||
                (k > 0 && i <= fp->set_idx[slot][k - 1])) {
            Py_DECREF(fast);
            PyErr_Clear();
            PyErr_SetString(PyExc_ValueError, "add_nodes: kept must be increasing indices");
            return NULL;
        }
        fp->set_idx[slot][k] = (int)i;
        fp->set_kx[slot][k] = fp->set_nodes[slot][i];
        ends += fp->set_kx[slot][k] == 0.0 || fp->set_kx[slot][k] == 1.0;
    }
    Py_DECREF(fast);
    for (tab = 0; tab < 2; tab++) {
        int fail = 0;
        sr_lagrange_weights(fp->set_kx[slot], km, FP_C[tab], FP_ROWS[tab], fp->set_w[slot][tab],
                            &fail);
        if (fail) {
            PyErr_SetString(PyExc_ValueError, "add_nodes: the weights failed");
            return NULL;
        }
    }
    fp->set_km[slot] = ends == 2 ? km : 0;
    fp->set_m[slot] = (int)m;
    Py_RETURN_NONE;
}

/* feed(stamp_ns, inertia, internal, closer) -> a tuple of states (stamp, attitude, momentum,
 * omega), or FP_FALLBACK / FP_NODES (an int: nothing changed). */
static PyObject *fp_feed(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    FastPath *fp = (FastPath *)self;
    long long stamp, stamps[FP_CAP];
    double inertia[6], internal[3], states[10 * FP_CAP];
    int status, n_out = 0, i;
    fp_core *w;
    PyObject *out;
    if (nargs != 4 || !fp->loaded)
        return PyLong_FromLong(FP_FALLBACK);
    stamp = PyLong_AsLongLong(args[0]);
    if (stamp == -1 && PyErr_Occurred()) {
        PyErr_Clear();
        return PyLong_FromLong(FP_FALLBACK);
    }
    if (!fp_doubles(args[1], inertia, 6) || !fp_doubles(args[2], internal, 3))
        return PyLong_FromLong(FP_FALLBACK);
    w = PyMem_Malloc(sizeof(fp_core));
    if (w == NULL)
        return PyErr_NoMemory();
    fp_core_copy(w, &fp->core);
    fp->closer = args[3];
    fp->index = -1;
    status = fp_sample(fp, w, stamp, inertia, internal, stamps, states, FP_CAP, &n_out);
    fp->closer = NULL;
    if (status != FP_OK) {
        PyMem_Free(w);
        return PyLong_FromLong(status == FP_NODES ? FP_NODES : FP_FALLBACK);
    }
    fp_core_copy(&fp->core, w);
    PyMem_Free(w);
    out = PyTuple_New(n_out);
    if (out == NULL)
        return NULL;
    for (i = 0; i < n_out; i++) {
        const double *v = states + 10 * i;
        PyObject *item = Py_BuildValue("(LNNN)", stamps[i], fp_doubles_tuple(v, 4),
                                       fp_doubles_tuple(v + 4, 3), fp_doubles_tuple(v + 7, 3));
        if (item == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyTuple_SET_ITEM(out, i, item);
    }
    return out;
}

static int fp_buffer(PyObject *o, Py_buffer *view, const char *format, Py_ssize_t width,
                     Py_ssize_t *rows)
{
    if (PyObject_GetBuffer(o, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0)
        return 0;
    if (view->itemsize != 8 || view->format == NULL || strcmp(view->format, format) != 0 ||
            view->len % (8 * width) != 0) {
        PyBuffer_Release(view);
        PyErr_SetString(PyExc_ValueError, "feed_block: arrays of the wrong type or shape");
        return 0;
    }
    *rows = view->len / (8 * width);
    return 1;
}

/* feed_block(stamps, inertia, internal, start, out_stamp, out_att, out_mom, out_omega,
 *            out_index, out_pos, closer) -> (next sample, next output row, status)
 * Feeds samples from ``start`` while they are handled; stops at the first that is not
 * (status FP_FALLBACK or FP_NODES: nothing of it changed), at the end (FP_OK) or when the
 * outputs are full (FP_FULL). */
static PyObject *fp_feed_block(PyObject *self, PyObject *args)
{
    FastPath *fp = (FastPath *)self;
    PyObject *objs[8], *closer;
    Py_buffer views[8];
    static const char *const formats[8] = {"l", "d", "d", "l", "d", "d", "d", "l"};
    static const Py_ssize_t widths[8] = {1, 6, 3, 1, 4, 3, 3, 1};
    Py_ssize_t rows[8], start, pos, i;
    int k, got = 0, status = FP_OK;
    fp_core *w;
    if (!PyArg_ParseTuple(args, "OOOnOOOOOnO", &objs[0], &objs[1], &objs[2], &start, &objs[3],
                          &objs[4], &objs[5], &objs[6], &objs[7], &pos, &closer))
        return NULL;
    for (k = 0; k < 8; k++) {
        const char *format = formats[k];
        if (format[0] == 'l' && sizeof(long) != 8)
            format = "q";
        if (!fp_buffer(objs[k], &views[k], format, widths[k], &rows[k]))
            goto done;
        got++;
    }
    if (rows[1] != rows[0] || rows[2] != rows[0] || rows[4] != rows[3] || rows[5] != rows[3] ||
            rows[6] != rows[3] || rows[7] != rows[3]) {
        PyErr_SetString(PyExc_ValueError, "feed_block: arrays of different lengths");
        goto done;
    }
    if (!fp->loaded) {
        status = FP_FALLBACK;
        goto done;
    }
    w = PyMem_Malloc(sizeof(fp_core));
    if (w == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    {
        const long long *stamps = views[0].buf;
        const double *inertia = views[1].buf, *internal = views[2].buf;
        long long *o_stamp = views[3].buf, *o_index = views[7].buf;
        double *o_att = views[4].buf, *o_mom = views[5].buf, *o_omega = views[6].buf;
        long long st[FP_CAP];
        double states[10 * FP_CAP];
        /* Two buffers: the state (cur) and the work copy; a handled sample swaps them. */
        fp_core *cur = &fp->core, *work = w, *swap;
        for (i = start; i < rows[0]; i++) {
            int n_out = 0, j;
            fp_core_copy(work, cur);
            fp->closer = closer;
            fp->index = i;
            status = fp_sample(fp, work, stamps[i], inertia + 6 * i, internal + 3 * i, st,
                               states, FP_CAP, &n_out);
            fp->closer = NULL;
            if (status == FP_OK && pos + n_out > rows[3])
                status = FP_FULL;
            if (status != FP_OK)
                break;
            swap = cur;
            cur = work;
            work = swap;
            for (j = 0; j < n_out; j++, pos++) {
                const double *v = states + 10 * j;
                o_stamp[pos] = st[j];
                o_index[pos] = i;
                memcpy(o_att + 4 * pos, v, 4 * sizeof(double));
                memcpy(o_mom + 3 * pos, v + 4, 3 * sizeof(double));
                memcpy(o_omega + 3 * pos, v + 7, 3 * sizeof(double));
            }
        }
        if (cur != &fp->core)
            fp_core_copy(&fp->core, cur);
        start = i;
    }
    PyMem_Free(w);
done:
    for (k = 0; k < got; k++)
        PyBuffer_Release(&views[k]);
    if (PyErr_Occurred())
        return NULL;
    return Py_BuildValue("(nni)", start, pos, status);
}

static PyMethodDef fp_methods[] = {
    {"load", fp_load, METH_VARARGS, "Load the estimator state (Python -> C)."},
    {"dump", fp_dump, METH_NOARGS, "The estimator state (C -> Python)."},
    {"take_work", fp_take_work, METH_NOARGS, "Counters since the last call."},
    {"pending_nodes", fp_pending, METH_NOARGS, "The stencil nodes to be vetted."},
    {"add_nodes", fp_add_nodes, METH_VARARGS, "Remember a vetted stencil node set."},
    {"feed", (PyCFunction)(void (*)(void))fp_feed, METH_FASTCALL, "Feed one sample."},
    {"feed_block", fp_feed_block, METH_VARARGS, "Feed samples from arrays."},
    {NULL, NULL, 0, NULL}
};

static PyTypeObject FastPathType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "satphase.core._rkmk.FastPath",
    .tp_basicsize = sizeof(FastPath),
    .tp_dealloc = fp_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The compiled estimator's state (see satphase.core.estimator).",
    .tp_methods = fp_methods,
};

static int fp_exec(PyObject *module)
{
    PyObject *layout;
    int i;
    if (PyType_Ready(&FastPathType) < 0)
        return -1;
    layout = PyTuple_New(L_N);
    if (layout == NULL)
        return -1;
    for (i = 0; i < L_N; i++) {
        PyObject *name = PyUnicode_FromString(LOOP_LAYOUT[i]);
        if (name == NULL) {
            Py_DECREF(layout);
            return -1;
        }
        PyTuple_SET_ITEM(layout, i, name);
    }
    if (PyModule_AddObject(module, "LOOP_LAYOUT", layout) < 0) {
        Py_DECREF(layout);
        return -1;
    }
    if (PyModule_AddIntConstant(module, "FALLBACK", FP_FALLBACK) < 0 ||
            PyModule_AddIntConstant(module, "NODES", FP_NODES) < 0 ||
            PyModule_AddIntConstant(module, "FULL", FP_FULL) < 0)
        return -1;
    return 0;
}

/* stage_rows(nodes, values, points) -> interpolate(lagrange_weights(nodes, points), values)
 * as a list of lists: the same arithmetic (values: float64[m, 9], C-contiguous). */
#define FASTPATH_METHODS \
    {"new_fast_path", fp_new, METH_VARARGS, \
     "new_fast_path(order, lookahead, integrator, tolerance, max_substeps, closure, " \
     "open_arc, triangle): the compiled estimator's state, or None if unsupported."},
