/* Compiled steps of acc_ctrl: the same double operations, in the same order, as the
 * numpy code they stand in for (acc_ctrl/plant.py HevPlant.step's sub-step), so that a
 * run gives the same numbers to the last bit with or without them.
 *
 * Built as the optional extension acc_ctrl._kernels (pyproject.toml); where it is
 * missing, or HEV_ACC_KERNELS=0, the numpy code runs.  Compiled with
 * -ffp-contract=off: a fused multiply-add would round once where numpy rounds twice.
 *
 * A kernel object binds the plant's own arrays once (their buffers stay exported while
 * it lives, so numpy cannot reallocate them); a call is then one pass over the
 * vehicles with no temporaries.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

/* Bumped with every change of a kernel's arguments or behaviour (acc_ctrl/kernels.py
 * holds the same number). */
#define KERNELS_VERSION 1

/* ---------------------------------------------------------------- the HEV plant */

enum {
    /* written */
    P_V, P_X, P_F, P_FORCE_CMD, P_SATURATED,
    /* read: the step's rolling + grade force, and per-vehicle constants */
    P_STATIC, P_GAIN, P_INV_MEQ, P_DRAG_PER_MEQ, P_HEADWIND, P_DECAY, P_DECAY_HALF,
    P_BRAKE_U, P_MAX_POWER, P_MAX_FORCE,
    P_NBUF
};

static const char *plant_names[P_NBUF] = {
    "speed_mps", "position_m", "traction_force_n", "force_cmd_n", "saturated",
    "static_n", "gain", "inv_meq", "drag_per_meq", "headwind_mps", "lag_decay",
    "lag_decay_half", "brake_u", "max_power_w", "max_traction_force_n",
};

typedef struct {
    PyObject_HEAD
    Py_ssize_t n;
    int has_wind;
    int nbound;
    double floor_mps, h, half_h, sixth_h;
    Py_buffer buf[P_NBUF];
} PlantKernel;

static void
PlantKernel_dealloc(PlantKernel *self)
{
    for (int i = 0; i < self->nbound; i++) {
        PyBuffer_Release(&self->buf[i]);
    }
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* Bind one array: C-contiguous, n items of double (or of bool for `saturated`). */
static int
bind(Py_buffer *view, PyObject *obj, const char *name, Py_ssize_t n, int is_bool,
     int writable)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    const char *what = is_bool ? "bools" : "doubles";
    if (PyObject_GetBuffer(obj, view, flags) < 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_ValueError, "%s: %zd contiguous%s %s expected", name, n,
                     writable ? ", writable" : "", what);
        return -1;
    }
    Py_ssize_t item = is_bool ? 1 : (Py_ssize_t)sizeof(double);
    const char *fmt = view->format ? view->format : "B";
    int ok_fmt = is_bool ? (strcmp(fmt, "?") == 0) : (strcmp(fmt, "d") == 0);
    if (!ok_fmt || view->itemsize != item || view->len != n * item) {
        PyErr_Format(PyExc_ValueError, "%s: %zd contiguous %s expected", name, n, what);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static int
PlantKernel_init(PlantKernel *self, PyObject *args, PyObject *kwds)
{
    PyObject *arrays;
    Py_ssize_t n;
    int has_wind;
    double floor_mps, h, sixth_h, half_h;
    static char *kwlist[] = {"arrays", "n", "has_wind", "floor_mps", "h", "half_h",
                             "sixth_h", NULL};
    if (self->nbound) {
        PyErr_SetString(PyExc_RuntimeError, "PlantKernel is bound once");
        return -1;
    }
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "O!npdddd", kwlist, &PyDict_Type, &arrays,
                                     &n, &has_wind, &floor_mps, &h, &half_h, &sixth_h)) {
        return -1;
    }
    for (int i = 0; i < P_NBUF; i++) {
        PyObject *obj = PyDict_GetItemString(arrays, plant_names[i]);
        if (obj == NULL) {
            PyErr_Format(PyExc_KeyError, "%s", plant_names[i]);
            return -1;
        }
        if (bind(&self->buf[i], obj, plant_names[i], n, i == P_SATURATED,
                 i <= P_SATURATED) < 0) {
            return -1;
        }
        self->nbound = i + 1;
    }
    self->n = n;
    self->has_wind = has_wind;
    self->floor_mps = floor_mps;
    self->h = h;
    self->half_h = half_h;
    self->sixth_h = sixth_h;
    return 0;
}

#define D(i) ((double *)self->buf[(i)].buf)

/* The aerodynamic deceleration of `_drag_into`: (c_d / M_eq) * air * |air|. */
static inline double
drag(double c, double air)
{
    double d = c * air;
    return d * fabs(air);
}

/* substep(u_delayed, first): one RK4 sub-step of HevPlant.step with the delayed control
 * `u_delayed` (n doubles); `first` starts the step's saturation flags. */
static PyObject *
PlantKernel_substep(PlantKernel *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "substep(u_delayed, first)");
        return NULL;
    }
    Py_buffer ub;
    if (PyObject_GetBuffer(args[0], &ub, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        return NULL;
    }
    if (ub.len != self->n * (Py_ssize_t)sizeof(double) || ub.format == NULL
        || strcmp(ub.format, "d") != 0) {
        PyBuffer_Release(&ub);
        PyErr_SetString(PyExc_ValueError, "u_delayed: n contiguous doubles expected");
        return NULL;
    }
    int first = PyObject_IsTrue(args[1]);
    if (first < 0) {
        PyBuffer_Release(&ub);
        return NULL;
    }
    const double *u_del = (const double *)ub.buf;
    double *v = D(P_V), *x = D(P_X), *f = D(P_F), *f_cmd_out = D(P_FORCE_CMD);
    unsigned char *sat = (unsigned char *)self->buf[P_SATURATED].buf;
    const double *static_n = D(P_STATIC), *gain = D(P_GAIN), *inv_meq = D(P_INV_MEQ);
    const double *cd = D(P_DRAG_PER_MEQ), *wind = D(P_HEADWIND);
    const double *decay = D(P_DECAY), *decay_half = D(P_DECAY_HALF);
    const double *brake_u = D(P_BRAKE_U), *max_power = D(P_MAX_POWER);
    const double *max_force = D(P_MAX_FORCE);
    const double floor_mps = self->floor_mps, h = self->h, half_h = self->half_h;
    const double sixth_h = self->sixth_h;
    const int has_wind = self->has_wind;
    for (Py_ssize_t i = 0; i < self->n; i++) {
        const double vi = v[i];
        /* Actuator limits as bounds on u. */
        double u_hi = vi > floor_mps ? vi : floor_mps; /* np.maximum(v, floor) */
        u_hi = max_power[i] / u_hi;
        u_hi = u_hi < max_force[i] ? u_hi : max_force[i];
        u_hi = u_hi / gain[i];
        double u_clip = u_del[i] < u_hi ? u_del[i] : u_hi;
        u_clip = u_clip > brake_u[i] ? u_clip : brake_u[i];
        unsigned char clipped = u_clip != u_del[i];
        sat[i] = first ? clipped : (unsigned char)(sat[i] || clipped);
        const double f_cmd = u_clip * gain[i];
        f_cmd_out[i] = f_cmd;
        const double a_cmd = (f_cmd - static_n[i]) * inv_meq[i];
        const double a_gap = (f[i] - f_cmd) * inv_meq[i];
        /* RK4 on (v, x), as HevPlant.step. */
        const double w = has_wind ? wind[i] : 0.0;
        const double a1 = (a_cmd + a_gap) - drag(cd[i], has_wind ? vi + w : vi);
        const double v2 = a1 * half_h + vi;
        const double a_half = a_gap * decay_half[i] + a_cmd;
        const double a2 = a_half - drag(cd[i], has_wind ? v2 + w : v2);
        const double v3 = a2 * half_h + vi;
        const double a3 = a_half - drag(cd[i], has_wind ? v3 + w : v3);
        const double v4 = a3 * h + vi;
        const double a4 = (a_gap * decay[i] + a_cmd) - drag(cd[i], has_wind ? v4 + w : v4);
        double dv = (((a2 * 2.0) + a1) + (a3 * 2.0)) + a4;
        double dx = (((v2 * 2.0) + vi) + (v3 * 2.0)) + v4;
        dv *= sixth_h;
        dx *= sixth_h;
        double v_new = dv + vi;
        if (v_new < 0.0) { /* stopped inside the sub-step: no reverse motion */
            const double t_stop = h * vi / (vi - v_new);
            dx = 0.5 * vi * t_stop;
            v_new = 0.0;
        }
        v[i] = v_new;
        x[i] += dx;
        double fi = f[i] - f_cmd;
        fi *= decay[i];
        f[i] = fi + f_cmd;
    }
    PyBuffer_Release(&ub);
    Py_RETURN_NONE;
}

static PyMethodDef PlantKernel_methods[] = {
    {"substep", (PyCFunction)(void (*)(void))PlantKernel_substep, METH_FASTCALL,
     "substep(u_delayed, first): one RK4 sub-step of the bound plant, in place."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject PlantKernelType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "acc_ctrl._kernels.PlantKernel",
    .tp_doc = "One RK4 sub-step of HevPlant over its own arrays (bound once).",
    .tp_basicsize = sizeof(PlantKernel),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)PlantKernel_init,
    .tp_dealloc = (destructor)PlantKernel_dealloc,
    .tp_methods = PlantKernel_methods,
};

/* ------------------------------------------------------- buffers of one call */

typedef struct {
    Py_buffer view[24];
    int count;
} Views;

static void
views_release(Views *vs)
{
    for (int i = 0; i < vs->count; i++) {
        PyBuffer_Release(&vs->view[i]);
    }
    vs->count = 0;
}

/* How many doubles the buffer of ``obj`` holds (C-contiguous), or -1 with an error set:
 * the vehicles of a call, from its first input. */
static Py_ssize_t
doubles_in(PyObject *obj)
{
    Py_buffer probe;
    if (PyObject_GetBuffer(obj, &probe, PyBUF_C_CONTIGUOUS) < 0) {
        return -1;
    }
    const Py_ssize_t n = probe.len / (Py_ssize_t)sizeof(double);
    PyBuffer_Release(&probe);
    return n;
}

/* args[i] as n doubles (or n bools), C-contiguous; a 1-item buffer stands for all n
 * (`*stride` 0): a scalar parameter. */
static void *
get_vec(Views *vs, PyObject *obj, const char *name, Py_ssize_t n, int is_bool,
        int writable, Py_ssize_t *stride)
{
    Py_buffer *view = &vs->view[vs->count];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_ValueError, "%s: contiguous%s %s expected", name,
                     writable ? ", writable" : "", is_bool ? "bools" : "doubles");
        return NULL;
    }
    vs->count++;
    Py_ssize_t item = is_bool ? 1 : (Py_ssize_t)sizeof(double);
    const char *fmt = view->format ? view->format : "B";
    int ok_fmt = is_bool ? (strcmp(fmt, "?") == 0) : (strcmp(fmt, "d") == 0);
    Py_ssize_t len = view->len / item;
    if (!ok_fmt || view->itemsize != item || (len != n && !(stride && len == 1))) {
        PyErr_Format(PyExc_ValueError, "%s: %zd %s expected", name, n,
                     is_bool ? "bools" : "doubles");
        return NULL;
    }
    if (stride) {
        *stride = len == 1 ? 0 : 1;
    }
    return view->buf;
}

/* numpy's maximum / minimum of two doubles (NaN propagates). */
static inline double
np_max(double a, double b)
{
    return (a >= b || isnan(a)) ? a : b;
}

static inline double
np_min(double a, double b)
{
    return (a <= b || isnan(a)) ? a : b;
}

/* ---------------------------------------------------------------- the ACC law */

/* acc_law(v_ref, a_ref, mode, gap, leader_speed, leader_accel, has_leader, speed, accel,
 *         standstill_gap, time_gap, speed_gain, gap_gain, v2v_gain, radar_range,
 *         accel_min, accel_max, law_set_speed, set_speed, set_accel)
 *
 * acc_ctrl.spacing.acc_reference with the law's own set speed ``law_set_speed``, then
 * scenarios.cosim.control.acc_law's set speed of the step: the outputs (n doubles, n
 * doubles, n bools) written in place.  Parameters: n values or one for all. */
static PyObject *
acc_law(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 20) {
        PyErr_SetString(PyExc_TypeError, "acc_law takes 20 arguments");
        return NULL;
    }
    Views vs = {.count = 0};
    const Py_ssize_t n = doubles_in(args[3]);
    if (n < 0) {
        return NULL;
    }
    Py_ssize_t s_d0, s_th, s_kv, s_kg, s_ka, s_rng, s_amin, s_amax;
    double *v_ref = get_vec(&vs, args[0], "v_ref", n, 0, 1, NULL);
    double *a_ref = v_ref ? get_vec(&vs, args[1], "a_ref", n, 0, 1, NULL) : NULL;
    unsigned char *mode = a_ref ? get_vec(&vs, args[2], "mode", n, 1, 1, NULL) : NULL;
    const double *gap = mode ? get_vec(&vs, args[3], "gap_m", n, 0, 0, NULL) : NULL;
    const double *vl = gap ? get_vec(&vs, args[4], "leader_speed_mps", n, 0, 0, NULL) : NULL;
    const double *al = vl ? get_vec(&vs, args[5], "leader_accel_mps2", n, 0, 0, NULL) : NULL;
    const unsigned char *lead = al ? get_vec(&vs, args[6], "has_leader", n, 1, 0, NULL)
                                   : NULL;
    const double *v = lead ? get_vec(&vs, args[7], "speed_mps", n, 0, 0, NULL) : NULL;
    const double *a = v ? get_vec(&vs, args[8], "accel_mps2", n, 0, 0, NULL) : NULL;
    const double *d0 = a ? get_vec(&vs, args[9], "standstill_gap_m", n, 0, 0, &s_d0) : NULL;
    const double *th = d0 ? get_vec(&vs, args[10], "time_gap_s", n, 0, 0, &s_th) : NULL;
    const double *kv = th ? get_vec(&vs, args[11], "speed_gain", n, 0, 0, &s_kv) : NULL;
    const double *kg = kv ? get_vec(&vs, args[12], "gap_gain_per_s", n, 0, 0, &s_kg) : NULL;
    const double *ka = kg ? get_vec(&vs, args[13], "v2v_accel_gain_s", n, 0, 0, &s_ka)
                          : NULL;
    const double *rng = ka ? get_vec(&vs, args[14], "radar_range_m", n, 0, 0, &s_rng) : NULL;
    const double *amin = rng ? get_vec(&vs, args[15], "accel_min_mps2", n, 0, 0, &s_amin)
                             : NULL;
    const double *amax = amin ? get_vec(&vs, args[16], "accel_max_mps2", n, 0, 0, &s_amax)
                              : NULL;
    if (amax == NULL) {
        views_release(&vs);
        return NULL;
    }
    const double law_set = PyFloat_AsDouble(args[17]);
    const double set_speed = PyFloat_AsDouble(args[18]);
    const double set_accel = PyFloat_AsDouble(args[19]);
    if (PyErr_Occurred()) {
        views_release(&vs);
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        const double vi = v[i], ai = a[i], gi = gap[i], vli = vl[i], ali = al[i];
        const double kvi = kv[i * s_kv], kgi = kg[i * s_kg], thi = th[i * s_th];
        const double gap_err = gi - (d0[i * s_d0] + thi * np_max(vi, 0.0));
        const double v_gap = ((vi + kvi * (vli - vi)) + kgi * gap_err) + ka[i * s_ka] * ali;
        const double a_gap = (ai + kvi * (ali - ai)) + kgi * ((vli - vi) - thi * ai);
        const int seen = lead[i] && isfinite(gi) && gi <= rng[i * s_rng];
        const int gap_mode = seen && v_gap < law_set;
        double vr = gap_mode ? np_max(v_gap, 0.0) : law_set;
        double ar = (gap_mode && v_gap > 0.0) ? a_gap : 0.0;
        ar = np_min(np_max(ar, amin[i * s_amin]), amax[i * s_amax]);
        const int m = gap_mode && vr < set_speed;
        v_ref[i] = m ? vr : set_speed;
        a_ref[i] = m ? ar : set_accel;
        mode[i] = (unsigned char)m;
    }
    views_release(&vs);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------- the PID */

/* pid_step(u, integral_out, derivative_out, input_out, saturated_out,
 *          speed, desired_speed, integral, derivative, prev_input,
 *          kp, ki, kd, tf, tf_dt, u_min, u_max, dt, on_measurement, clamping)
 *
 * acc_ctrl.pid.PidController.step where every sample has a previous one, with
 * clamping or no anti-windup: the control and the next state written in place. */
static PyObject *
pid_step(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 20) {
        PyErr_SetString(PyExc_TypeError, "pid_step takes 20 arguments");
        return NULL;
    }
    Views vs = {.count = 0};
    const Py_ssize_t n = doubles_in(args[5]);
    if (n < 0) {
        return NULL;
    }
    Py_ssize_t s_kp, s_ki, s_kd, s_tf, s_tfdt, s_lo, s_hi;
    double *u = get_vec(&vs, args[0], "u", n, 0, 1, NULL);
    double *integral_out = u ? get_vec(&vs, args[1], "integral", n, 0, 1, NULL) : NULL;
    double *deriv_out = integral_out ? get_vec(&vs, args[2], "derivative", n, 0, 1, NULL)
                                     : NULL;
    double *input_out = deriv_out ? get_vec(&vs, args[3], "prev_input", n, 0, 1, NULL)
                                  : NULL;
    unsigned char *sat = input_out ? get_vec(&vs, args[4], "saturated", n, 1, 1, NULL) : NULL;
    const double *v = sat ? get_vec(&vs, args[5], "speed_mps", n, 0, 0, NULL) : NULL;
    const double *vd = v ? get_vec(&vs, args[6], "desired_speed_mps", n, 0, 0, NULL) : NULL;
    const double *integral = vd ? get_vec(&vs, args[7], "state.integral", n, 0, 0, NULL)
                                : NULL;
    const double *deriv = integral ? get_vec(&vs, args[8], "state.derivative", n, 0, 0, NULL)
                                   : NULL;
    const double *prev = deriv ? get_vec(&vs, args[9], "state.prev_input", n, 0, 0, NULL)
                               : NULL;
    const double *kp = prev ? get_vec(&vs, args[10], "kp", n, 0, 0, &s_kp) : NULL;
    const double *ki = kp ? get_vec(&vs, args[11], "ki", n, 0, 0, &s_ki) : NULL;
    const double *kd = ki ? get_vec(&vs, args[12], "kd", n, 0, 0, &s_kd) : NULL;
    const double *tf = kd ? get_vec(&vs, args[13], "derivative_filter_s", n, 0, 0, &s_tf)
                          : NULL;
    const double *tf_dt = tf ? get_vec(&vs, args[14], "tf_dt", n, 0, 0, &s_tfdt) : NULL;
    const double *lo = tf_dt ? get_vec(&vs, args[15], "u_min", n, 0, 0, &s_lo) : NULL;
    const double *hi = lo ? get_vec(&vs, args[16], "u_max", n, 0, 0, &s_hi) : NULL;
    if (hi == NULL) {
        views_release(&vs);
        return NULL;
    }
    const double dt = PyFloat_AsDouble(args[17]);
    const int on_measurement = PyObject_IsTrue(args[18]);
    const int clamping = PyObject_IsTrue(args[19]);
    if (PyErr_Occurred() || on_measurement < 0 || clamping < 0) {
        views_release(&vs);
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        const double vi = v[i];
        const double e = vd[i] - vi;
        const double x = on_measurement ? -vi : e;
        const double dx = x - prev[i];
        const double d = (tf[i * s_tf] * deriv[i] + kd[i * s_kd] * dx) / tf_dt[i * s_tfdt];
        const double u_raw = (kp[i * s_kp] * e + integral[i]) + d;
        const double ui = np_min(np_max(u_raw, lo[i * s_lo]), hi[i * s_hi]);
        double inc = (ki[i * s_ki] * e) * dt;
        if (clamping) {
            const double r = u_raw - ui;
            const int sr = (r > 0.0) - (r < 0.0), si = (inc > 0.0) - (inc < 0.0);
            if (sr * si > 0) { /* clipped, and the increment pushes further out */
                inc = 0.0;
            }
        }
        u[i] = ui;
        sat[i] = (unsigned char)(ui != u_raw);
        integral_out[i] = integral[i] + inc;
        deriv_out[i] = d;
        input_out[i] = x;
    }
    views_release(&vs);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ the radar */

/* radar_measure(ring_r, ring_rr, ring_seen, gap, rel_speed, bearing, noise_r, noise_rr,
 *               half_fov, range_bias, range_rate_bias, range_noise, range_rate_noise)
 *
 * acc_ctrl.radar.Radar._measure into one slot of the rings, with the standard-normal
 * draws given (n each, or None without noise): detect, add bias and noise. */
static PyObject *
radar_measure(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 13) {
        PyErr_SetString(PyExc_TypeError, "radar_measure takes 13 arguments");
        return NULL;
    }
    Views vs = {.count = 0};
    const Py_ssize_t n = doubles_in(args[3]);
    if (n < 0) {
        return NULL;
    }
    const int noisy = args[6] != Py_None;
    double *out_r = get_vec(&vs, args[0], "ring_r", n, 0, 1, NULL);
    double *out_rr = out_r ? get_vec(&vs, args[1], "ring_rr", n, 0, 1, NULL) : NULL;
    unsigned char *out_seen = out_rr ? get_vec(&vs, args[2], "ring_seen", n, 1, 1, NULL)
                                     : NULL;
    const double *gap = out_seen ? get_vec(&vs, args[3], "gap_m", n, 0, 0, NULL) : NULL;
    const double *rel = gap ? get_vec(&vs, args[4], "rel_speed_mps", n, 0, 0, NULL) : NULL;
    const double *bearing = rel ? get_vec(&vs, args[5], "bearing_rad", n, 0, 0, NULL) : NULL;
    const double *nr = NULL, *nrr = NULL;
    if (bearing && noisy) {
        nr = get_vec(&vs, args[6], "noise_r", n, 0, 0, NULL);
        nrr = nr ? get_vec(&vs, args[7], "noise_rr", n, 0, 0, NULL) : NULL;
    }
    if (bearing == NULL || (noisy && nrr == NULL)) {
        views_release(&vs);
        return NULL;
    }
    const double half_fov = PyFloat_AsDouble(args[8]);
    const double r_bias = PyFloat_AsDouble(args[9]), rr_bias = PyFloat_AsDouble(args[10]);
    const double sr = PyFloat_AsDouble(args[11]), srr = PyFloat_AsDouble(args[12]);
    if (PyErr_Occurred()) {
        views_release(&vs);
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        const int seen = fabs(bearing[i]) <= half_fov && isfinite(gap[i]);
        double r = gap[i] + r_bias;
        double rr = rel[i] + rr_bias;
        if (noisy) {
            r += sr * nr[i];
            rr += srr * nrr[i];
        }
        out_seen[i] = (unsigned char)seen;
        out_r[i] = seen ? r : INFINITY;
        out_rr[i] = seen ? rr : 0.0;
    }
    views_release(&vs);
    Py_RETURN_NONE;
}

/* radar_filter(leader_speed, leader_accel, prev_v_hat, prev_r, prev_seen,
 *              r, rr, seen, ego_speed, c, g, gate, travel_s) -> new tracks
 *
 * The report of acc_ctrl.radar.Radar.step with the filtered acceleration estimate
 * (any estimator but the tracker; after the first step): the leader's speed and the
 * filtered acceleration, the new tracks (counted), the previous values updated. */
static PyObject *
radar_filter(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 13) {
        PyErr_SetString(PyExc_TypeError, "radar_filter takes 13 arguments");
        return NULL;
    }
    Views vs = {.count = 0};
    const Py_ssize_t n = doubles_in(args[5]);
    if (n < 0) {
        return NULL;
    }
    double *speed = get_vec(&vs, args[0], "leader_speed_mps", n, 0, 1, NULL);
    double *accel = speed ? get_vec(&vs, args[1], "leader_accel_mps2", n, 0, 1, NULL) : NULL;
    double *prev_v_hat = accel ? get_vec(&vs, args[2], "prev_v_hat", n, 0, 1, NULL) : NULL;
    double *prev_r = prev_v_hat ? get_vec(&vs, args[3], "prev_r", n, 0, 1, NULL) : NULL;
    unsigned char *prev_seen = prev_r ? get_vec(&vs, args[4], "prev_seen", n, 1, 1, NULL)
                                      : NULL;
    const double *r = prev_seen ? get_vec(&vs, args[5], "r", n, 0, 0, NULL) : NULL;
    const double *rr = r ? get_vec(&vs, args[6], "rr", n, 0, 0, NULL) : NULL;
    const unsigned char *seen = rr ? get_vec(&vs, args[7], "seen", n, 1, 0, NULL) : NULL;
    const double *v = seen ? get_vec(&vs, args[8], "ego_speed_mps", n, 0, 0, NULL) : NULL;
    if (v == NULL) {
        views_release(&vs);
        return NULL;
    }
    const double c = PyFloat_AsDouble(args[9]), g = PyFloat_AsDouble(args[10]);
    const double gate = PyFloat_AsDouble(args[11]), travel = PyFloat_AsDouble(args[12]);
    if (PyErr_Occurred()) {
        views_release(&vs);
        return NULL;
    }
    Py_ssize_t new_tracks = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        const double v_hat = v[i] + rr[i];
        const int jump = fabs(r[i] - prev_r[i]) > gate + fabs(rr[i]) * travel;
        const int is_new = seen[i] && (!prev_seen[i] || jump);
        new_tracks += is_new;
        double a = accel[i] * c;
        a += g * (v_hat - prev_v_hat[i]);
        accel[i] = (is_new || !seen[i]) ? 0.0 : a;
        speed[i] = seen[i] ? v_hat : 0.0;
        prev_v_hat[i] = v_hat;
        if (seen[i]) {
            prev_r[i] = r[i];
        }
        prev_seen[i] = seen[i];
    }
    views_release(&vs);
    return PyLong_FromSsize_t(new_tracks);
}

/* --------------------------------------------------------------------- the SMC */

/* smc_step(u, s1, s2, x2d, saturated,
 *          speed, force, desired_speed, desired_accel, desired_jerk, accel, cos_th,
 *          sin_th, grade_rate,
 *          m_eq, mass, gravity, drag, rolling, lag, gain,
 *          k1, k2, eta, boundary_layer, u_min, u_max)
 *
 * acc_ctrl.smc.SmcController.step after its grade filter: the law's outputs in place.
 * ``accel`` None: the model's acceleration (``accel_source = "model"``); the grade's
 * cosine and sine are numpy's (given).  Vehicle parameters: n values or one. */
static PyObject *
smc_step(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 27) {
        PyErr_SetString(PyExc_TypeError, "smc_step takes 27 arguments");
        return NULL;
    }
    Views vs = {.count = 0};
    const Py_ssize_t n = doubles_in(args[5]);
    if (n < 0) {
        return NULL;
    }
    const int measured = args[10] != Py_None;
    Py_ssize_t s_meq, s_m, s_g, s_cd, s_crr, s_T, s_C1;
    double *u = get_vec(&vs, args[0], "u", n, 0, 1, NULL);
    double *s1o = u ? get_vec(&vs, args[1], "s1_mps", n, 0, 1, NULL) : NULL;
    double *s2o = s1o ? get_vec(&vs, args[2], "s2_n", n, 0, 1, NULL) : NULL;
    double *x2do = s2o ? get_vec(&vs, args[3], "x2d_n", n, 0, 1, NULL) : NULL;
    unsigned char *sat = x2do ? get_vec(&vs, args[4], "saturated", n, 1, 1, NULL) : NULL;
    const double *v = sat ? get_vec(&vs, args[5], "speed_mps", n, 0, 0, NULL) : NULL;
    const double *force = v ? get_vec(&vs, args[6], "traction_force_n", n, 0, 0, NULL) : NULL;
    const double *vd = force ? get_vec(&vs, args[7], "desired_speed_mps", n, 0, 0, NULL)
                             : NULL;
    const double *ad = vd ? get_vec(&vs, args[8], "desired_accel_mps2", n, 0, 0, NULL) : NULL;
    const double *jd = ad ? get_vec(&vs, args[9], "desired_jerk_mps3", n, 0, 0, NULL) : NULL;
    const double *am = NULL;
    if (jd && measured) {
        am = get_vec(&vs, args[10], "accel_mps2", n, 0, 0, NULL);
    }
    const int ok_accel = jd && (!measured || am);
    const double *c = ok_accel ? get_vec(&vs, args[11], "cos_th", n, 0, 0, NULL) : NULL;
    const double *sn = c ? get_vec(&vs, args[12], "sin_th", n, 0, 0, NULL) : NULL;
    const double *rate = sn ? get_vec(&vs, args[13], "grade_rate_radps", n, 0, 0, NULL) : NULL;
    const double *meq = rate ? get_vec(&vs, args[14], "equivalent_mass_kg", n, 0, 0, &s_meq)
                             : NULL;
    const double *mass = meq ? get_vec(&vs, args[15], "mass_kg", n, 0, 0, &s_m) : NULL;
    const double *grav = mass ? get_vec(&vs, args[16], "gravity_mps2", n, 0, 0, &s_g) : NULL;
    const double *cd = grav ? get_vec(&vs, args[17], "drag_coeff", n, 0, 0, &s_cd) : NULL;
    const double *crr = cd ? get_vec(&vs, args[18], "rolling_coeff", n, 0, 0, &s_crr) : NULL;
    const double *lag = crr ? get_vec(&vs, args[19], "actuator_lag_s", n, 0, 0, &s_T) : NULL;
    const double *gain = lag ? get_vec(&vs, args[20], "actuator_gain_n", n, 0, 0, &s_C1)
                             : NULL;
    if (gain == NULL) {
        views_release(&vs);
        return NULL;
    }
    const double k1 = PyFloat_AsDouble(args[21]), k2 = PyFloat_AsDouble(args[22]);
    const double eta = PyFloat_AsDouble(args[23]), bl = PyFloat_AsDouble(args[24]);
    const double u_min = PyFloat_AsDouble(args[25]), u_max = PyFloat_AsDouble(args[26]);
    if (PyErr_Occurred()) {
        views_release(&vs);
        return NULL;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        const double vi = v[i], fi = force[i], m_eq = meq[i * s_meq];
        const double mg = mass[i * s_m] * grav[i * s_g];
        const double cdi = cd[i * s_cd], crri = crr[i * s_crr];
        const double res = ((cdi * vi) * fabs(vi) + (crri * mg) * c[i]) + mg * sn[i];
        const double s1 = vi - vd[i];
        const double x2d = m_eq * (ad[i] - k1 * s1) + res;
        const double s2 = fi - x2d;
        const double accel = measured ? am[i] : (fi - res) / m_eq;
        const double ds1 = accel - ad[i];
        const double dres = ((2.0 * cdi) * fabs(vi)) * accel
                            + (mg * (c[i] - crri * sn[i])) * rate[i];
        const double dx2d = m_eq * (jd[i] - k1 * ds1) + dres;
        const double sw = eta * np_min(np_max(s2 / bl, -1.0), 1.0);
        const double u_raw = (lag[i * s_T] * ((dx2d - k2 * s2) - sw) + fi) / gain[i * s_C1];
        const double ui = np_min(np_max(u_raw, u_min), u_max);
        u[i] = ui;
        s1o[i] = s1;
        s2o[i] = s2;
        x2do[i] = x2d;
        sat[i] = (unsigned char)(ui != u_raw);
    }
    views_release(&vs);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------- the ISO 15622 shaper */

/* shaper_step(v, a, jerk, passed, v_raw, a_raw, speed, v_prev, a_prev, past_row,
 *             high_speed, inv_blend, a_max, d_high, d_slope, j_high, j_slope, band,
 *             tube_up, tube_down, tube_slope, dt, n_window, inv_return_time)
 *
 * acc_ctrl.spacing.DemandShaper.shape after its first step: the shaped demand, its
 * rate, the rate's change and which vehicles passed, written in place; ``past_row``
 * (the ring's row of this step) is read as the rate one window ago, then holds the new
 * rate.  Constants: n values or one; the tube's three None where there is none. */
static PyObject *
shaper_step(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 24) {
        PyErr_SetString(PyExc_TypeError, "shaper_step takes 24 arguments");
        return NULL;
    }
    Views vs = {.count = 0};
    const Py_ssize_t n = doubles_in(args[4]);
    if (n < 0) {
        return NULL;
    }
    const int tube = args[18] != Py_None;
    Py_ssize_t st[11] = {0};
    double *v = get_vec(&vs, args[0], "v", n, 0, 1, NULL);
    double *a = v ? get_vec(&vs, args[1], "a", n, 0, 1, NULL) : NULL;
    double *jerk = a ? get_vec(&vs, args[2], "jerk", n, 0, 1, NULL) : NULL;
    unsigned char *passed = jerk ? get_vec(&vs, args[3], "passed", n, 1, 1, NULL) : NULL;
    const double *v_raw = passed ? get_vec(&vs, args[4], "v_raw", n, 0, 0, NULL) : NULL;
    const double *a_raw = v_raw ? get_vec(&vs, args[5], "a_raw", n, 0, 0, NULL) : NULL;
    const double *speed = a_raw ? get_vec(&vs, args[6], "speed_mps", n, 0, 0, NULL) : NULL;
    const double *v_prev = speed ? get_vec(&vs, args[7], "v_prev", n, 0, 0, NULL) : NULL;
    const double *a_prev = v_prev ? get_vec(&vs, args[8], "a_prev", n, 0, 0, NULL) : NULL;
    double *past = a_prev ? get_vec(&vs, args[9], "past_row", n, 0, 1, NULL) : NULL;
    const double *k[11] = {NULL};
    static const char *names[11] = {"high_speed", "inv_blend", "a_max", "d_high", "d_slope",
                                    "j_high", "j_slope", "band", "tube_up", "tube_down",
                                    "tube_slope"};
    int ok = past != NULL;
    for (int j = 0; ok && j < (tube ? 11 : 8); j++) {
        k[j] = get_vec(&vs, args[10 + j], names[j], n, 0, 0, &st[j]);
        ok = k[j] != NULL;
    }
    if (!ok) {
        views_release(&vs);
        return NULL;
    }
    const double dt = PyFloat_AsDouble(args[21]);
    const double n_window = PyFloat_AsDouble(args[22]);
    const double inv_rt = PyFloat_AsDouble(args[23]);
    if (PyErr_Occurred()) {
        views_release(&vs);
        return NULL;
    }
#define K(j) (k[(j)][i * st[(j)]])
    for (Py_ssize_t i = 0; i < n; i++) {
        const double w = np_min(np_max((K(0) - fabs(speed[i])) * K(1), 0.0), 1.0);
        const double a_max = K(2);
        const double d_max = K(3) + K(4) * w;
        const double jd = (K(5) + K(6) * w) * dt;
        const double old = past[i];
        const double span = jd * n_window;
        const double ar = a_raw[i], vr = v_raw[i];
        const double err = vr - v_prev[i];
        int pass = (ar <= a_max) && (ar >= -d_max) && (fabs(ar - old) <= span)
                   && (fabs(err - ar * dt) <= K(7) + jd * dt);
        double ai = ar + err * inv_rt;
        ai = np_min(np_max(ai, old - span), old + span);
        ai = np_min(np_max(ai, -d_max), a_max);
        ai = pass ? ar : ai;
        double vi = pass ? vr : v_prev[i] + ai * dt;
        if (tube) {
            const double hi = speed[i] + K(8);
            const double lo = speed[i] - (K(9) + K(10) * w);
            if (vi > hi || vi < lo) {
                vi = np_min(np_max(vi, lo), hi);
                pass = 0;
            }
        }
        past[i] = ai;
        jerk[i] = (ai - a_prev[i]) / dt;
        v[i] = vi;
        a[i] = ai;
        passed[i] = (unsigned char)pass;
    }
#undef K
    views_release(&vs);
    Py_RETURN_NONE;
}

/* -------------------------------------- ISO 15622: reversals with a swing */

/* swing_reversals(counts, u, ok, swing): for every vehicle (column) of the (T, N) control
 * signal ``u`` judged where ``ok``, the reversals of analysis.iso15622's
 * control_swing_reversals_per_s (amplitude hysteresis ``swing``; every unbroken stretch
 * of ``ok`` on its own), into ``counts`` (N doubles, whole numbers).  One pass over the
 * samples in memory order, the per-vehicle state in C. */
static PyObject *
swing_reversals(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "swing_reversals(counts, u, ok, swing)");
        return NULL;
    }
    Views vs = {.count = 0};
    const Py_ssize_t n = doubles_in(args[0]);
    if (n < 0) {
        return NULL;
    }
    double *counts = get_vec(&vs, args[0], "counts", n, 0, 1, NULL);
    if (counts == NULL) {
        views_release(&vs);
        return NULL;
    }
    Py_buffer *ub = &vs.view[vs.count];
    if (PyObject_GetBuffer(args[1], ub, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        views_release(&vs);
        return NULL;
    }
    vs.count++;
    Py_buffer *ob = &vs.view[vs.count];
    if (PyObject_GetBuffer(args[2], ob, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        views_release(&vs);
        return NULL;
    }
    vs.count++;
    if (ub->format == NULL || strcmp(ub->format, "d") != 0 || ob->format == NULL
        || strcmp(ob->format, "?") != 0 || n == 0 || ub->len % (n * 8) != 0
        || ob->len * 8 != ub->len) {
        PyErr_SetString(PyExc_ValueError, "u: (T, N) doubles and ok: (T, N) bools expected");
        views_release(&vs);
        return NULL;
    }
    const double swing = PyFloat_AsDouble(args[3]);
    if (PyErr_Occurred()) {
        views_release(&vs);
        return NULL;
    }
    const Py_ssize_t t_len = ub->len / (n * 8);
    const double *u = (const double *)ub->buf;
    const unsigned char *ok = (const unsigned char *)ob->buf;
    double *state = PyMem_Malloc(3 * (size_t)n * sizeof(double));
    if (state == NULL) {
        views_release(&vs);
        return PyErr_NoMemory();
    }
    double *hi = state, *lo = state + n, *dir = state + 2 * n;
    for (Py_ssize_t j = 0; j < n; j++) {
        hi[j] = NAN;
        lo[j] = NAN;
        dir[j] = 0.0;
        counts[j] = 0.0;
    }
    for (Py_ssize_t i = 0; i < t_len; i++) {
        const double *row = u + i * n;
        const unsigned char *row_ok = ok + i * n;
        for (Py_ssize_t j = 0; j < n; j++) {
            const double x = row_ok[j] ? row[j] : NAN; /* off the mask: no comparison holds */
            hi[j] = fmax(hi[j], x);
            lo[j] = fmin(lo[j], x);
            const int up = (x - lo[j] > swing) && dir[j] <= 0.0;
            const int down = (hi[j] - x > swing) && dir[j] >= 0.0;
            if ((up || down) && dir[j] != 0.0) {
                counts[j] += 1.0;
            }
            if (up) {
                dir[j] = 1.0;
                hi[j] = x;
            }
            if (down) {
                dir[j] = -1.0;
                lo[j] = x;
            }
            if (!row_ok[j]) { /* a break: start afresh */
                dir[j] = 0.0;
                hi[j] = NAN;
                lo[j] = NAN;
            }
        }
    }
    PyMem_Free(state);
    views_release(&vs);
    Py_RETURN_NONE;
}

static PyMethodDef kernels_methods[] = {
    {"acc_law", (PyCFunction)(void (*)(void))acc_law, METH_FASTCALL,
     "The ACC law of a step for n vehicles, outputs in place (see the source)."},
    {"pid_step", (PyCFunction)(void (*)(void))pid_step, METH_FASTCALL,
     "One PID sample for n vehicles, outputs in place (see the source)."},
    {"smc_step", (PyCFunction)(void (*)(void))smc_step, METH_FASTCALL,
     "One SMC sample for n vehicles after its grade filter, outputs in place."},
    {"shaper_step", (PyCFunction)(void (*)(void))shaper_step, METH_FASTCALL,
     "One step of the ISO 15622 demand shaper for n vehicles, outputs in place."},
    {"swing_reversals", (PyCFunction)(void (*)(void))swing_reversals, METH_FASTCALL,
     "ISO 15622's control reversals with a swing, per vehicle (see the source)."},
    {"radar_measure", (PyCFunction)(void (*)(void))radar_measure, METH_FASTCALL,
     "One radar cycle into a slot of the rings (see the source)."},
    {"radar_filter", (PyCFunction)(void (*)(void))radar_filter, METH_FASTCALL,
     "The radar's report with the filtered acceleration (see the source)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef kernels_module = {
    PyModuleDef_HEAD_INIT, "_kernels",
    "Compiled steps of acc_ctrl (the same operations as their numpy code).", -1,
    kernels_methods,
};

PyMODINIT_FUNC
PyInit__kernels(void)
{
    if (PyType_Ready(&PlantKernelType) < 0) {
        return NULL;
    }
    PyObject *m = PyModule_Create(&kernels_module);
    if (m == NULL) {
        return NULL;
    }
    /* acc_ctrl.kernels.KERNELS_VERSION: a build older than the Python code is not used. */
    if (PyModule_AddIntConstant(m, "VERSION", KERNELS_VERSION) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    Py_INCREF(&PlantKernelType);
    if (PyModule_AddObject(m, "PlantKernel", (PyObject *)&PlantKernelType) < 0) {
        Py_DECREF(&PlantKernelType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
