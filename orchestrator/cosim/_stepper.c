/* The master's compiled core: the hot loop of orchestrator.cosim.algorithm in C, and a
   per-instance logger proxy that formats an FMU's printf-style message.

   The master (Python, fmpy) reads, extracts, instantiates and initializes every FMU and builds
   the plan (orchestrator.cosim.algorithm.Plan): the stepping order, each component's value
   references and buffers, the transfers into its inputs. This core then runs steps k0 .. k1-1 of that plan by calling each FMU's
   fmi2SetReal, fmi2DoStep and fmi2GetReal through the function pointers of the libraries fmpy
   loaded, exactly as the Python loop does (same order, same arithmetic for time), recording a
   row (time and every output) every `record_every` steps and checking it is finite.

   It does not hold the GIL while stepping: a pythonfmu FMU takes it itself for each call, and a
   logger callback from an FMU (a ctypes callback) takes it too.

   The plan is one object whose flat arrays the Python side builds once per system (see run() below);
   every output value lives in one array `values`, every input buffer in one array `in_val`, and
   each input names the index of its source in `values`. In Jacobi mode inputs read a copy of
   `values` taken at the communication point. */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdarg.h>
#include <stdlib.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

typedef int (*set_real_t)(void *, const unsigned int *, size_t, const double *);
typedef int (*get_real_t)(void *, const unsigned int *, size_t, double *);
typedef int (*do_step_t)(void *, double, double, int);

/* What stopped a run of steps; the Python side turns it into the same failure the Python
   loop reports (component, time, message): orchestrator.cosim.algorithm.FAILURES. */
enum { DONE = 0, SET_FAILED = 1, STEP_FAILED = 2, GET_FAILED = 3, NON_FINITE = 4, PRUNED = 5, DIVERGED = 6 };

#define N_ARRAYS 11
enum { FN, HANDLES, IN_START, IN_VR, IN_SOURCE, IN_VAL, OUT_START, OUT_VR, VALUES, SNAPSHOT, ROWS };
static const Py_ssize_t ITEM_SIZE[N_ARRAYS] = {8, 8, 8, 4, 8, 8, 8, 4, 8, 8, 8};
static const int WRITABLE[N_ARRAYS] = {0, 0, 0, 0, 0, 1, 0, 0, 1, 1, 1};
static const char *ARRAY_NAME[N_ARRAYS] = {"functions", "handles", "in_start", "in_vr", "in_source", "in_val",
                                           "out_start", "out_vr", "values", "snapshot", "rows"};

static void release(Py_buffer *views, int n)
{
    for (int i = 0; i < n; i++)
        PyBuffer_Release(&views[i]);
}

/* run(plan, rows, stint[, watch]) -> (k, row, code, component, index, J, looking_s, terms)

   plan: an object with these arrays (orchestrator.cosim.algorithm.Plan):
     functions: uint64 [C][3] (fmi2SetReal, fmi2GetReal, fmi2DoStep), handles: uint64 [C];
     in_start, out_start: int64 [C + 1], offsets into the inputs and into `values`;
     in_vr: uint32 [I], in_source: int64 [I] (index into values), in_val: float64 [I];
     out_vr: uint32 [V], values: float64 [V], snapshot: float64 [V] (Jacobi's copy);
   rows: float64 [R][1 + V];
   stint: (t0, h, k0, k1, every, jacobi, row, row_stop) (orchestrator.cosim.algorithm.Stint).
   Runs steps k0 .. k1 - 1, writing rows from `row`, and returns after a failure, or when row
   reaches row_stop.

   watch (orchestrator.cosim.observers.Watch, its columns as positions in the rows): the tuning
   objective's pruning monitor, looked at here instead of in Python. Whenever the rows written
   (from row 0) reach a multiple of look_every, it sees the rows since its last look (that look's
   last row included) as the Python monitor does: it ends the run with DIVERGED when |output|
   exceeds the divergence bound in them, else it adds their J (the integrals of cost_integrals,
   weighted: w_itae itae + w_estimation estimation + w_effort effort, left to right) to the run's
   partial J and ends the run with PRUNED once the design's lower bound exceeds `bound`: the partial
   J combined with the finished scenarios' `prior` (worst: max(J, prior); mean: (prior + J) / n).
   J is that lower bound at the last look (0 without looks); terms J's three integrals over all
   the rows written (cost_integrals' of them, to the bit; zeros without a watch); looking_s the
   seconds of the looks and of those integrals. */
static double pairwise_sum(const double *a, Py_ssize_t n);
static void trapezoids(const double *r, Py_ssize_t width, const long long *col, Py_ssize_t pairs, Py_ssize_t from,
                       Py_ssize_t to, double *pieces, Py_ssize_t stride);

/* A pruning monitor's looks (run's watch argument): what it checks and what it has seen. */
typedef struct {
    int active, worst;
    long long look_every, output, seen, n_scenarios;
    double divergence, weights[3], prior, bound, J, partial, looking_s;
    Py_buffer columns; /* int64: time, reference, output, input, (state, estimate) pairs */
    Py_ssize_t pairs, stride, computed; /* trapezoids computed: those between rows 0 .. computed */
    double *pieces;                     /* the run's trapezoids, pieces[k * stride + i], k the integrand */
    double terms[3];                    /* J's integrals over the rows written, at the run's end */
} watch;

static void release_watch(watch *w)
{
    if (w->active) {
        PyBuffer_Release(&w->columns);
        PyMem_Free(w->pieces);
        w->active = 0;
    }
}

/* watch: (look_every, output, divergence, columns, (w_itae, w_estimation, w_effort), worst, prior,
   n_scenarios, bound); 0 with an exception set when it is malformed. */
static int take_watch(PyObject *object, watch *w)
{
    PyObject *columns;
    if (!PyArg_ParseTuple(object, "LLdO(ddd)pdLd", &w->look_every, &w->output, &w->divergence, &columns,
                          &w->weights[0], &w->weights[1], &w->weights[2], &w->worst, &w->prior, &w->n_scenarios,
                          &w->bound))
        return 0;
    if (PyObject_GetBuffer(columns, &w->columns, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0)
        return 0;
    const Py_ssize_t n_cols = w->columns.len / 8;
    w->pairs = (n_cols - 4) / 2;
    w->active = 1;
    if (w->columns.itemsize != 8 || n_cols < 4 || n_cols % 2 || w->look_every < 1 ||
        w->n_scenarios < 1) {
        release_watch(w);
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "watch: (look_every >= 1, output, divergence, int64 columns "
                                              "(4 + 2k), weights, worst, prior, n_scenarios >= 1, bound)");
        return 0;
    }
    return 1;
}

/* Room for the trapezoids of n_rows rows; 0 with an exception set when there is none. */
static int watch_room(watch *w, Py_ssize_t n_rows)
{
    w->stride = n_rows;
    w->pieces = PyMem_Malloc(3 * (size_t)(n_rows > 0 ? n_rows : 1) * sizeof(double));
    if (w->pieces == NULL)
        PyErr_NoMemory();
    return w->pieces != NULL;
}

/* Whether every column the watch reads is inside rows of `width` values (true without a watch). */
static int watch_fits(const watch *w, Py_ssize_t width)
{
    const long long *col = w->columns.buf;
    int fits = !w->active || (w->output >= 0 && w->output < width);
    for (Py_ssize_t k = 0; fits && w->active && k < w->columns.len / 8; k++)
        fits = col[k] >= 0 && col[k] < width;
    return fits;
}

static double seconds_since(const struct timespec *started)
{
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (double)(now.tv_sec - started->tv_sec) + 1e-9 * (double)(now.tv_nsec - started->tv_nsec);
}

/* The trapezoids between rows `computed` .. row - 1 into the watch's pieces. */
static void watch_trapezoids(watch *w, const double *rows, long long row, Py_ssize_t width)
{
    trapezoids(rows, width, w->columns.buf, w->pairs, w->computed, row - 1, w->pieces, w->stride);
    if (row - 1 > w->computed)
        w->computed = row - 1;
}

/* One look at rows[seen - 1 .. row - 1] (from row 0 at the first look): DIVERGED, PRUNED or DONE.
   Its J is the pairwise sums of those rows' trapezoids, as cost_integrals of those rows. */
static int look(watch *w, const double *rows, long long row, Py_ssize_t width)
{
    struct timespec started;
    clock_gettime(CLOCK_MONOTONIC, &started);
    const long long first = w->seen > 0 ? w->seen - 1 : 0;
    int code = DONE;
    for (long long i = first; i < row && code == DONE; i++)
        if (fabs(rows[i * width + w->output]) > w->divergence)
            code = DIVERGED;
    if (code == DONE) {
        double terms[3] = {0., 0., 0.};
        watch_trapezoids(w, rows, row, width);
        for (int k = 0; k < 3 && row - first >= 2; k++)
            terms[k] = pairwise_sum(w->pieces + k * w->stride + first, row - 1 - first);
        w->partial = w->partial + (w->weights[0] * terms[0] + w->weights[1] * terms[1] + w->weights[2] * terms[2]);
        w->seen = row;
        if (w->worst)
            w->J = w->prior > w->partial ? w->prior : w->partial;
        else
            w->J = (w->prior + w->partial) / (double)w->n_scenarios;
        if (w->bound < w->J)
            code = PRUNED;
    }
    w->looking_s += seconds_since(&started);
    return code;
}

/* At the run's end: J's integrals over all `row` rows written, from the trapezoids the looks
   computed and the rest (cost_integrals of those rows, to the bit: the same trapezoids summed the
   same way). */
static void watch_end(watch *w, const double *rows, long long row, Py_ssize_t width)
{
    struct timespec started;
    clock_gettime(CLOCK_MONOTONIC, &started);
    watch_trapezoids(w, rows, row, width);
    for (int k = 0; k < 3; k++)
        w->terms[k] = row >= 2 ? pairwise_sum(w->pieces + k * w->stride, row - 1) : 0.;
    w->looking_s += seconds_since(&started);
}

/* The plan's arrays and rows (objects[ROWS], given) as buffers in views; 0 with an exception set
   if one is missing or of the wrong item size. */
static int take_views(PyObject *plan, PyObject *objects[N_ARRAYS], Py_buffer views[N_ARRAYS])
{
    for (int i = 0; i < ROWS; i++) {
        objects[i] = PyObject_GetAttrString(plan, ARRAY_NAME[i]);
        if (objects[i] == NULL) {
            for (int j = 0; j < i; j++)
                Py_DECREF(objects[j]);
            return 0;
        }
    }
    int got = 0;
    for (; got < N_ARRAYS; got++) {
        int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (WRITABLE[got] ? PyBUF_WRITABLE : 0);
        if (PyObject_GetBuffer(objects[got], &views[got], flags) != 0)
            break;
        if (views[got].itemsize != ITEM_SIZE[got]) {
            PyErr_Format(PyExc_TypeError, "%s: items of %zd bytes expected, not %zd", ARRAY_NAME[got],
                         ITEM_SIZE[got], views[got].itemsize);
            PyBuffer_Release(&views[got]);
            break;
        }
    }
    for (int i = 0; i < ROWS; i++) /* the views keep the arrays alive */
        Py_DECREF(objects[i]);
    if (got < N_ARRAYS) {
        release(views, got);
        return 0;
    }
    return 1;
}

static PyObject *run(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *plan, *objects[N_ARRAYS], *stint, *watch_object = Py_None;
    double t0, h;
    long long k0, k1, every, row, row_stop;
    int jacobi;
    if (!PyArg_ParseTuple(args, "OOO!|O", &plan, &objects[ROWS], &PyTuple_Type, &stint, &watch_object))
        return NULL;
    if (!PyArg_ParseTuple(stint, "ddLLLpLL", &t0, &h, &k0, &k1, &every, &jacobi, &row, &row_stop))
        return NULL;
    watch w = {0};
    if (watch_object != Py_None && !take_watch(watch_object, &w))
        return NULL;
    Py_buffer views[N_ARRAYS];
    if (!take_views(plan, objects, views)) {
        release_watch(&w);
        return NULL;
    }
    const Py_ssize_t n_components = views[HANDLES].len / 8, n_values = views[VALUES].len / 8;
    const Py_ssize_t width = 1 + n_values, n_rows = views[ROWS].len / 8 / width;
    const unsigned long long *fn = views[FN].buf, *handles = views[HANDLES].buf;
    const long long *in_start = views[IN_START].buf, *in_source = views[IN_SOURCE].buf;
    const long long *out_start = views[OUT_START].buf;
    const unsigned int *in_vr = views[IN_VR].buf, *out_vr = views[OUT_VR].buf;
    double *in_val = views[IN_VAL].buf, *values = views[VALUES].buf, *snapshot = views[SNAPSHOT].buf;
    double *rows = views[ROWS].buf;
    if (views[FN].len != 24 * n_components || views[IN_START].len != 8 * (n_components + 1) ||
        views[OUT_START].len != 8 * (n_components + 1) || views[SNAPSHOT].len != views[VALUES].len ||
        views[OUT_VR].len / 4 != n_values || views[IN_VR].len / 4 != views[IN_VAL].len / 8 ||
        views[IN_SOURCE].len / 8 != views[IN_VAL].len / 8 || row_stop > n_rows || every < 1 ||
        !watch_fits(&w, width)) {
        release(views, N_ARRAYS);
        release_watch(&w);
        PyErr_SetString(PyExc_ValueError, "inconsistent stepping plan");
        return NULL;
    }
    if (w.active && !watch_room(&w, n_rows)) {
        release(views, N_ARRAYS);
        release_watch(&w);
        return NULL;
    }
    const double *source = jacobi ? snapshot : values;
    long long k = k0, failed_component = -1, index = -1;
    int code = DONE;
    Py_BEGIN_ALLOW_THREADS
    for (; k < k1 && row < row_stop; k++) {
        const double t = t0 + (double)k * h;
        if (jacobi)
            memcpy(snapshot, values, (size_t)n_values * sizeof(double));
        for (Py_ssize_t c = 0; c < n_components && code == DONE; c++) {
            set_real_t set_real = (set_real_t)(uintptr_t)fn[3 * c];
            get_real_t get_real = (get_real_t)(uintptr_t)fn[3 * c + 1];
            do_step_t do_step = (do_step_t)(uintptr_t)fn[3 * c + 2];
            void *handle = (void *)(uintptr_t)handles[c];
            const long long i0 = in_start[c], n_in = in_start[c + 1] - i0;
            const long long o0 = out_start[c], n_out = out_start[c + 1] - o0;
            for (long long i = i0; i < i0 + n_in; i++)
                in_val[i] = source[in_source[i]];
            if (n_in && set_real(handle, in_vr + i0, (size_t)n_in, in_val + i0) > 1)
                code = SET_FAILED;
            else if (do_step(handle, t, h, 1) > 1)
                code = STEP_FAILED;
            else if (get_real(handle, out_vr + o0, (size_t)n_out, values + o0) > 1)
                code = GET_FAILED;
            if (code != DONE)
                failed_component = c;
        }
        if (code != DONE)
            break;
        if ((k + 1) % every == 0) {
            double total = 0.0;
            for (Py_ssize_t v = 0; v < n_values; v++)
                total += values[v];
            if (total - total != 0.0) { /* NaN or inf somewhere, or an overflowing sum */
                for (Py_ssize_t v = 0; v < n_values && index < 0; v++)
                    if (values[v] - values[v] != 0.0)
                        index = v;
                if (index >= 0) {
                    code = NON_FINITE;
                    break;
                }
            }
            double *out = rows + row * width;
            out[0] = t0 + (double)(k + 1) * h;
            memcpy(out + 1, values, (size_t)n_values * sizeof(double));
            row++;
            if (w.active && row % w.look_every == 0 && (code = look(&w, rows, row, width)) != DONE) {
                k++; /* the step that wrote the row is done */
                break;
            }
        }
    }
    if (w.active)
        watch_end(&w, rows, row, width);
    Py_END_ALLOW_THREADS
    release(views, N_ARRAYS);
    release_watch(&w);
    return Py_BuildValue("LLiLLdd(ddd)", k, row, code, failed_component, index, w.J, w.looking_s, w.terms[0],
                         w.terms[1], w.terms[2]);
}

/* initial_exchange's calls (below) on the plan's views, without the GIL: 0, or the pass that refused
   (1 the reading, 2 the exchange) with the component's position in *at and its status in *status. */
static int move_values(Py_buffer views[N_ARRAYS], int exchange, Py_ssize_t *at, int *status)
{
    const Py_ssize_t n_components = views[HANDLES].len / 8;
    const unsigned long long *fn = views[FN].buf, *handles = views[HANDLES].buf;
    const long long *in_start = views[IN_START].buf, *in_source = views[IN_SOURCE].buf;
    const long long *out_start = views[OUT_START].buf;
    const unsigned int *in_vr = views[IN_VR].buf, *out_vr = views[OUT_VR].buf;
    double *in_val = views[IN_VAL].buf, *values = views[VALUES].buf;
    for (int pass = 1; pass <= (exchange ? 2 : 1); pass++) {
        for (Py_ssize_t c = 0; c < n_components; c++) {
            set_real_t set_real = (set_real_t)(uintptr_t)fn[3 * c];
            get_real_t get_real = (get_real_t)(uintptr_t)fn[3 * c + 1];
            void *handle = (void *)(uintptr_t)handles[c];
            const long long i0 = in_start[c], n_in = in_start[c + 1] - i0;
            const long long o0 = out_start[c], n_out = out_start[c + 1] - o0;
            int worst = 0;
            if (pass == 2) {
                for (long long i = i0; i < i0 + n_in; i++)
                    in_val[i] = values[in_source[i]];
                if (n_in)
                    worst = set_real(handle, in_vr + i0, (size_t)n_in, in_val + i0);
            }
            const int got = get_real(handle, out_vr + o0, (size_t)n_out, values + o0);
            worst = got > worst ? got : worst;
            if (worst > 1) {
                *at = c, *status = worst;
                return pass;
            }
        }
    }
    return 0;
}

/* The plan's arrays as views (take_views, `values` standing in for the rows), checked: 0 with an
   exception set if one is missing or inconsistent. */
static int take_plan_views(PyObject *plan, Py_buffer views[N_ARRAYS])
{
    PyObject *objects[N_ARRAYS];
    objects[ROWS] = PyObject_GetAttrString(plan, ARRAY_NAME[VALUES]);
    if (objects[ROWS] == NULL)
        return 0;
    int ok = take_views(plan, objects, views);
    Py_DECREF(objects[ROWS]);
    if (!ok)
        return 0;
    const Py_ssize_t n_components = views[HANDLES].len / 8;
    if (views[FN].len != 24 * n_components || views[IN_START].len != 8 * (n_components + 1) ||
        views[OUT_START].len != 8 * (n_components + 1)) {
        release(views, N_ARRAYS);
        PyErr_SetString(PyExc_ValueError, "inconsistent stepping plan");
        return 0;
    }
    return 1;
}

/* initial_exchange(plan, exchange) -> (code, component, status)

   Initialization's moves of values (orchestrator.cosim.master: CoSimulation._exchange_initial_values),
   the calls the Python side makes, in the same order: fmi2GetReal of every component's outputs
   into `values` in stepping order; then, with `exchange`, each component in stepping order sets
   its inputs from `values` (fmi2SetReal, when it has inputs) and reads its outputs again (both
   calls made, their worse status kept). Returns (0, -1, 0), or the first component whose status
   exceeds fmi2Warning, the status, and code 1 (the reading) or 2 (the exchange). The plan's rows
   argument is unused here: `values` stands in for it. */
static PyObject *initial_exchange(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *plan;
    int exchange;
    if (!PyArg_ParseTuple(args, "Op", &plan, &exchange))
        return NULL;
    Py_buffer views[N_ARRAYS];
    if (!take_plan_views(plan, views))
        return NULL;
    int code, status = 0;
    Py_ssize_t at = -1;
    Py_BEGIN_ALLOW_THREADS
    code = move_values(views, exchange, &at, &status);
    Py_END_ALLOW_THREADS
    release(views, N_ARRAYS);
    return Py_BuildValue("inn", code, at, (Py_ssize_t)status);
}

typedef int (*instance_call_t)(void *);
typedef int (*setup_t)(void *, int, double, double, int, double);
enum { RESET_FAILED = 3, SETUP_FAILED = 4, PARAMETER_FAILED = 5, ENTER_FAILED = 6, EXIT_REFUSED = 7 };

/* The per-instance target of the logger proxy (logger_proxy, below): it counts the Error and Fatal
   messages, which refuse an initialization even where fmi2ExitInitializationMode returns fmi2OK. */
typedef void (*formatted_logger_t)(void *, const char *, int, const char *, const char *);
typedef struct {
    formatted_logger_t target;
    void *environment;
    unsigned long long errors;
} logger_target;

/* reset_initialize(plan, start, stop, settings) -> (code, position, status)

   A run's whole reset and initialization (orchestrator.cosim.master: CoSimulation.initialize), the
   calls the Python side makes, in the same order: each component's fmi2Reset and then
   fmi2SetupExperiment(fmi2False, 0.0, start, fmi2True, stop); one fmi2SetReal per setting
   ((component position, value reference, value), in their order); each component's
   fmi2EnterInitializationMode; initial_exchange(plan, True); each component's
   fmi2ExitInitializationMode, refused above fmi2Warning or where the instance logged an Error or
   Fatal message since this call began; initial_exchange(plan, False). plan.init_functions: uint64 [C][4]
   (fmi2Reset, fmi2SetupExperiment, fmi2EnterInitializationMode, fmi2ExitInitializationMode);
   plan.targets: uint64 [C], each instance's logger_target. Returns (0, -1, 0), or the first refusal:
   its code (1-2 as initial_exchange's, RESET_FAILED .. EXIT_REFUSED), position (the component's,
   a setting's for PARAMETER_FAILED) and status. */
static PyObject *reset_initialize(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *plan, *settings;
    double start, stop;
    if (!PyArg_ParseTuple(args, "OddO!", &plan, &start, &stop, &PyList_Type, &settings))
        return NULL;
    const Py_ssize_t n_settings = PyList_GET_SIZE(settings);
    long long *position = PyMem_Malloc(sizeof(long long) * (size_t)(n_settings + 1));
    unsigned int *vr = PyMem_Malloc(sizeof(unsigned int) * (size_t)(n_settings + 1));
    double *value = PyMem_Malloc(sizeof(double) * (size_t)(n_settings + 1));
    PyObject *objects[2] = {PyObject_GetAttrString(plan, "init_functions"), PyObject_GetAttrString(plan, "targets")};
    Py_buffer views[N_ARRAYS], own[2] = {{0}, {0}};
    int ok = position && vr && value && objects[0] && objects[1];
    if (ok)
        ok = PyObject_GetBuffer(objects[0], &own[0], PyBUF_C_CONTIGUOUS) == 0;
    if (ok)
        ok = PyObject_GetBuffer(objects[1], &own[1], PyBUF_C_CONTIGUOUS) == 0;
    for (Py_ssize_t i = 0; ok && i < n_settings; i++)
        ok = PyArg_ParseTuple(PyList_GET_ITEM(settings, i), "LId", &position[i], &vr[i], &value[i]);
    int viewed = ok && take_plan_views(plan, views);
    const Py_ssize_t n_components = viewed ? views[HANDLES].len / 8 : 0;
    ok = viewed && own[0].len == 32 * n_components && own[1].len == 8 * n_components;
    for (Py_ssize_t i = 0; ok && i < n_settings; i++)
        ok = position[i] >= 0 && position[i] < n_components;
    if (viewed && !ok)
        PyErr_SetString(PyExc_ValueError, "inconsistent initialization plan or settings");
    int code = 0, status = 0;
    Py_ssize_t at = -1;
    if (ok) {
        const unsigned long long *fn = views[FN].buf, *handles = views[HANDLES].buf, *init = own[0].buf;
        logger_target *const *targets = own[1].buf;
        for (Py_ssize_t c = 0; c < n_components; c++) /* as the Python side clears their messages */
            if (targets[c])
                targets[c]->errors = 0;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t c = 0; c < n_components && !code; c++) {
            void *handle = (void *)(uintptr_t)handles[c];
            if ((status = ((instance_call_t)(uintptr_t)init[4 * c])(handle)) > 1)
                code = RESET_FAILED, at = c;
            else if ((status = ((setup_t)(uintptr_t)init[4 * c + 1])(handle, 0, 0.0, start, 1, stop)) > 1)
                code = SETUP_FAILED, at = c;
        }
        for (Py_ssize_t i = 0; i < n_settings && !code; i++) {
            set_real_t set_real = (set_real_t)(uintptr_t)fn[3 * position[i]];
            if ((status = set_real((void *)(uintptr_t)handles[position[i]], &vr[i], 1, &value[i])) > 1)
                code = PARAMETER_FAILED, at = i;
        }
        for (Py_ssize_t c = 0; c < n_components && !code; c++)
            if ((status = ((instance_call_t)(uintptr_t)init[4 * c + 2])((void *)(uintptr_t)handles[c])) > 1)
                code = ENTER_FAILED, at = c;
        if (!code)
            code = move_values(views, 1, &at, &status);
        for (Py_ssize_t c = 0; c < n_components && !code; c++) {
            status = ((instance_call_t)(uintptr_t)init[4 * c + 3])((void *)(uintptr_t)handles[c]);
            if (status > 1 || (targets[c] && targets[c]->errors))
                code = EXIT_REFUSED, at = c;
        }
        if (!code)
            code = move_values(views, 0, &at, &status);
        Py_END_ALLOW_THREADS
    }
    if (viewed)
        release(views, N_ARRAYS);
    for (int i = 0; i < 2; i++) {
        if (own[i].obj)
            PyBuffer_Release(&own[i]);
        Py_XDECREF(objects[i]);
    }
    PyMem_Free(position);
    PyMem_Free(vr);
    PyMem_Free(value);
    if (!ok)
        return PyErr_Occurred() ? NULL : PyErr_NoMemory();
    return Py_BuildValue("inn", code, code ? at : (Py_ssize_t)-1, (Py_ssize_t)(code ? status : 0));
}

/* numpy's pairwise summation of a[0 .. n-1] (DOUBLE_pairwise_sum in numpy's loops_utils.h.src), the
   order numpy's sum of a contiguous float64 row adds in: under 8 values one by one; up to 128 in 8
   accumulators combined in pairs, the rest one by one; above, the two halves (the first a multiple
   of 8) summed apart and added. The same order gives the same rounding, so the same bits. */
static double pairwise_sum(const double *a, Py_ssize_t n)
{
    if (n < 8) {
        double res = 0.;
        for (Py_ssize_t i = 0; i < n; i++)
            res += a[i];
        return res;
    }
    if (n <= 128) {
        double r[8];
        Py_ssize_t i;
        for (int j = 0; j < 8; j++)
            r[j] = a[j];
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; j++)
                r[j] += a[i + j];
        double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; i++)
            res += a[i];
        return res;
    }
    Py_ssize_t n2 = n / 2;
    n2 -= n2 % 8;
    return pairwise_sum(a, n2) + pairwise_sum(a + n2, n - n2);
}

/* J's integrands at one row (see cost_integrals): t |r - y|, the estimates' distance, u^2. */
static void integrands(const double *row, const long long *col, Py_ssize_t pairs, double y[3])
{
    double distance = 0.;
    y[0] = row[col[0]] * fabs(row[col[1]] - row[col[2]]);
    for (Py_ssize_t p = 0; p < pairs; p++) {
        const double e = row[col[4 + 2 * p]] - row[col[5 + 2 * p]];
        distance = p == 0 ? (pairs == 1 ? fabs(e) : e) : hypot(distance, e);
    }
    y[1] = distance;
    y[2] = row[col[3]] * row[col[3]];
}

/* The trapezoids between rows i and i + 1 of r (rows of `width` values), for i in [from, to), into
   pieces[k * stride + i], k the integrand: (dt * (y[i + 1] + y[i])) / 2, numpy.trapezoid's terms. */
static void trapezoids(const double *r, Py_ssize_t width, const long long *col, Py_ssize_t pairs, Py_ssize_t from,
                       Py_ssize_t to, double *pieces, Py_ssize_t stride)
{
    if (to <= from)
        return;
    double previous[3], y[3];
    integrands(r + from * width, col, pairs, previous);
    for (Py_ssize_t i = from + 1; i <= to; i++) {
        const double *row = r + i * width;
        integrands(row, col, pairs, y);
        const double dt = row[col[0]] - (row - width)[col[0]];
        for (int k = 0; k < 3; k++) {
            pieces[k * stride + i - 1] = dt * (y[k] + previous[k]) / 2.0;
            previous[k] = y[k];
        }
    }
}

/* J's three trapezoid integrals over rows r[0 .. n-1] of `width` values (see cost_integrals) into
   totals, with `pieces` room for 3 (n - 1) trapezoids; 0 for fewer than two rows. */
static void integrate(const double *r, Py_ssize_t n, Py_ssize_t width, const long long *col, Py_ssize_t pairs,
                      double *pieces, double totals[3])
{
    totals[0] = totals[1] = totals[2] = 0.;
    if (n < 2)
        return;
    trapezoids(r, width, col, pairs, 0, n - 1, pieces, n - 1);
    for (int k = 0; k < 3; k++)
        totals[k] = pairwise_sum(pieces + k * (n - 1), n - 1);
}

/* cost_integrals(rows, columns) -> (itae, estimation, effort)

   J's three integrals over recorded rows (float64 [n][w], C-contiguous), the trapezoid rule with
   numpy's arithmetic (orchestrator.objective.cost_terms: the same operations in the same order,
   each trapezoid's (dt * (y[i+1] + y[i])) / 2, summed pairwise as numpy sums): columns (int64)
   are time, reference, output, input, then (state, estimate) pairs; the integrands t |r - y|,
   the estimates' distance (|x - xhat| for one pair, hypot of the differences folded left for
   more, 0 without) and u^2. */
static PyObject *cost_integrals(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *rows_object, *columns_object;
    if (!PyArg_ParseTuple(args, "OO", &rows_object, &columns_object))
        return NULL;
    Py_buffer rows, columns;
    if (PyObject_GetBuffer(rows_object, &rows, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_ND) != 0)
        return NULL;
    if (PyObject_GetBuffer(columns_object, &columns, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) {
        PyBuffer_Release(&rows);
        return NULL;
    }
    const long long *col = columns.buf;
    const Py_ssize_t n_cols = columns.len / 8, width = rows.ndim == 2 ? rows.shape[1] : 0;
    const Py_ssize_t n = width ? rows.shape[0] : 0, pairs = (n_cols - 4) / 2;
    int valid = rows.itemsize == 8 && rows.ndim == 2 && columns.itemsize == 8 && n_cols >= 4 && n_cols % 2 == 0;
    for (Py_ssize_t k = 0; valid && k < n_cols; k++)
        valid = col[k] >= 0 && col[k] < width;
    if (!valid) {
        PyBuffer_Release(&rows);
        PyBuffer_Release(&columns);
        PyErr_SetString(PyExc_ValueError, "cost_integrals: float64 rows [n][w] and int64 columns (4 + 2k, < w)");
        return NULL;
    }
    double totals[3] = {0., 0., 0.};
    double *pieces = n >= 2 ? malloc(3 * (size_t)(n - 1) * sizeof(double)) : NULL;
    if (n >= 2 && pieces == NULL) {
        PyBuffer_Release(&rows);
        PyBuffer_Release(&columns);
        return PyErr_NoMemory();
    }
    integrate(rows.buf, n, width, col, pairs, pieces, totals);
    free(pieces);
    PyBuffer_Release(&rows);
    PyBuffer_Release(&columns);
    return Py_BuildValue("ddd", totals[0], totals[1], totals[2]);
}

/* The FMI logger is variadic (a printf format and its arguments), which ctypes cannot receive.
   fmpy's proxy formats the message but hands it to one process-wide Python logger, so with several
   FMUs loaded the messages of all of them reached the last one registered. This proxy keeps the
   target per instance: the instance's componentEnvironment points at a logger_target, which names
   the Python logger (a ctypes callback taking the formatted message) and its own environment. */
/* logger_target: see reset_initialize. */

static void logger_proxy(void *environment, const char *instance, int status, const char *category,
                         const char *format, ...)
{
    logger_target *target = environment;
    if (target && status >= 3) /* fmi2Error, fmi2Fatal */
        target->errors++;
    char message[4096];
    va_list args;
    va_start(args, format);
    vsnprintf(message, sizeof message, format ? format : "", args);
    va_end(args);
    if (target && target->target)
        target->target(target->environment, instance, status, category, message);
}

static PyObject *logger_proxy_address(PyObject *self, PyObject *unused)
{
    (void)self;
    (void)unused;
    return PyLong_FromVoidPtr((void *)(uintptr_t)&logger_proxy);
}

static PyMethodDef methods[] = {
    {"run", run, METH_VARARGS, "run(plan, rows, stint[, watch]): steps k0..k1-1 of a co-simulation plan (see the source)."},
    {"initial_exchange", initial_exchange, METH_VARARGS,
     "initial_exchange(plan, exchange): initialization's reading and exchange of values (see the source)."},
    {"reset_initialize", reset_initialize, METH_VARARGS,
     "reset_initialize(plan, start, stop, settings): a run's reset and initialization (see the source)."},
    {"cost_integrals", cost_integrals, METH_VARARGS,
     "cost_integrals(rows, columns): J's three trapezoid integrals, numpy's arithmetic (see the source)."},
    {"logger_proxy_address", logger_proxy_address, METH_NOARGS,
     "The address of the variadic FMI logger that formats a message for a per-instance target."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_stepper", "The master's compiled core: stepping and logging.", -1,
                                    methods, NULL, NULL, NULL, NULL};

/* The calling convention's version: orchestrator.cosim.instances.STEPPER_INTERFACE must match it, so
   that an extension built from an older _stepper.c (an install not redone after a pull) is refused by
   name instead of failing inside a run. */
#define STEPPER_INTERFACE 6

PyMODINIT_FUNC PyInit__stepper(void)
{
    PyObject *m = PyModule_Create(&module);
    if (m != NULL && PyModule_AddIntConstant(m, "INTERFACE", STEPPER_INTERFACE) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
