// sar_gym._core: the compiled kernel and env step, bound with nanobind.
//
// Records in, records out, as in the numba kernel: every entry point takes the named tuples of
// sar_gym/model.py and sar_gym/envs/step.py. Their arrays are checked here (dtype float64, int64
// or float32, C-contiguous, shapes consistent, writeable where the kernel writes) and read by
// pointer, so a wrong record raises a ValueError instead of reading the wrong memory. A Step binds
// the env's eight records once and keeps them alive; its calls then take only scalars and release
// the GIL, so that threads step disjoint ranges of one batch at once (sar_gym/envs/batch.py).
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <cstdint>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <vector>

#include "geometry.hpp"
#include "integrate.hpp"
#include "records.hpp"
#include "solve.hpp"
#include "step.hpp"
#include "trajectories.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

constexpr int64_t ANY = -1;

[[noreturn]] void fail(const std::string& msg) { throw nb::value_error(msg.c_str()); }

std::string shape_str(const std::vector<int64_t>& s) {
    std::string out = "(";
    for (size_t i = 0; i < s.size(); ++i) {
        out += s[i] == ANY ? std::string("*") : std::to_string(s[i]);
        if (i + 1 < s.size() || s.size() == 1) out += ", ";
    }
    return out + ")";
}

template <class T>
const char* dtype_name() {
    using U = std::remove_const_t<T>;
    if (std::is_same_v<U, double>) return "float64";
    if (std::is_same_v<U, int64_t>) return "int64";
    return "float32";
}

std::string dtype_str(nb::dlpack::dtype t) {
    const char* kinds[] = {"int", "uint", "float", "opaque", "bfloat", "complex", "bool"};
    const std::string kind = t.code < 7 ? kinds[t.code] : "dtype";
    return kind + std::to_string(t.bits);
}

// A checked array: its data pointer and shape.
template <class T>
struct Arr {
    T* data = nullptr;
    std::vector<int64_t> shape;
    int64_t operator[](size_t i) const { return shape[i]; }
};

// The array `h` (called `what` in errors) as a C-contiguous array of T with `ndim` dimensions;
// writeable if `writable`. No conversion: the kernel writes in place and must see the caller's
// memory.
template <class T>
Arr<T> array(nb::handle h, const std::string& what, size_t ndim, bool writable) {
    nb::ndarray<nb::ro> a;
    if (!nb::try_cast(h, a, false))
        fail(what + " must be a numpy array, got " + nb::type_name(h.type()).c_str());
    if (a.dtype() != nb::dtype<T>())
        fail(what + " must have dtype " + dtype_name<T>() + ", got " + dtype_str(a.dtype()));
    if (a.ndim() != ndim)
        fail(what + " must have " + std::to_string(ndim) + " dimensions, got " +
             std::to_string(a.ndim()));
    Arr<T> out;
    int64_t size = 1;
    for (size_t i = 0; i < ndim; ++i) {
        out.shape.push_back(static_cast<int64_t>(a.shape(i)));
        size *= out.shape.back();
    }
    int64_t expect = 1;
    for (size_t i = ndim; i-- > 0;) {
        if (size != 0 && out.shape[i] != 1 && a.stride(i) != expect)
            fail(what + " must be C-contiguous (np.ascontiguousarray)");
        expect *= out.shape[i];
    }
    if (writable && !nb::cast<bool>(h.attr("flags").attr("writeable")))
        fail(what + " must be writeable");
    out.data = static_cast<T*>(const_cast<void*>(a.data()));
    return out;
}

template <class T>
Arr<T> field(nb::handle rec, const char* rec_name, const char* name, size_t ndim, bool writable,
             std::vector<int64_t> shape = {}) {
    const std::string what = std::string(rec_name) + "." + name;
    if (!nb::hasattr(rec, name)) fail(std::string(rec_name) + " has no field " + name);
    Arr<T> a = array<T>(nb::getattr(rec, name), what, ndim, writable);
    for (size_t i = 0; i < shape.size(); ++i)
        if (shape[i] != ANY && shape[i] != a.shape[i])
            fail(what + " must have shape " + shape_str(shape) + ", got " + shape_str(a.shape));
    return a;
}

void check_shape(const std::string& what, const std::vector<int64_t>& got,
                 std::vector<int64_t> want) {
    for (size_t i = 0; i < want.size(); ++i)
        if (want[i] != ANY && want[i] != got[i])
            fail(what + " must have shape " + shape_str(want) + ", got " + shape_str(got));
}

template <class S>
S scalar(nb::handle rec, const char* name) {
    return nb::cast<S>(nb::getattr(rec, name));
}

// The tree's arrays must index within it: a parent precedes its child (edge j = (parents[j+1],
// j+1)) and order is a root-first permutation, or the kernel would read outside its arrays.
void check_tree(const int64_t* parents, const int64_t* order, int64_t n, const char* what) {
    std::vector<char> seen(static_cast<size_t>(n), 0);
    for (int64_t i = 0; i < n; ++i) {
        if (i > 0 && !(parents[i] >= 0 && parents[i] < n && parents[i] != i))
            fail(std::string(what) + ".parents is not a tree over " + std::to_string(n) +
                 " nodes");
        if (!(order[i] >= 0 && order[i] < n) || seen[order[i]])
            fail(std::string(what) + ".order is not a permutation of the nodes");
        seen[order[i]] = 1;
    }
    if (n > 0 && order[0] != 0) fail(std::string(what) + ".order must start at the root, node 0");
}

// A Model record (sar_gym.model.Model) of one system.
sar::Model model(nb::handle rec, const char* what = "Model") {
    auto parents = field<const int64_t>(rec, what, "parents", 1, false);
    const int64_t n = parents[0];
    if (n < 2) fail(std::string(what) + " must have at least two nodes");
    auto order = field<const int64_t>(rec, what, "order", 1, false, {n});
    auto m = field<const double>(rec, what, "m", 1, false, {n});
    auto inv_m = field<const double>(rec, what, "inv_m", 1, false, {n});
    auto lengths = field<const double>(rec, what, "lengths", 1, false, {n - 1});
    auto L_e = field<const double>(rec, what, "L_e", 2, false);
    sar::Model mo{parents.data, order.data, m.data, inv_m.data, lengths.data,
                  scalar<double>(rec, "g"), scalar<int64_t>(rec, "dim"), nullptr,
                  scalar<int64_t>(rec, "root"), n};
    if (mo.root < 0 || mo.root > 2) fail(std::string(what) + ".root must be 0, 1 or 2");
    if (sar::dense_solve(mo, n - 1)) {
        check_shape(std::string(what) + ".L_e", L_e.shape, {n - 1, n - 1});
        mo.L_e = L_e.data;
    }
    check_tree(mo.parents, mo.order, n, what);
    return mo;
}

// A Model with a leading system axis (sar_gym.envs.batch._batched).
sar::BatchModel batch_model(nb::handle rec, const char* what, int64_t B) {
    auto parents = field<const int64_t>(rec, what, "parents", 2, false, {B});
    const int64_t n = parents[1];
    if (n < 2) fail(std::string(what) + " must have at least two nodes");
    auto order = field<const int64_t>(rec, what, "order", 2, false, {B, n});
    auto m = field<const double>(rec, what, "m", 2, false, {B, n});
    auto inv_m = field<const double>(rec, what, "inv_m", 2, false, {B, n});
    auto lengths = field<const double>(rec, what, "lengths", 2, false, {B, n - 1});
    auto L_e = field<const double>(rec, what, "L_e", 3, false, {B});
    sar::BatchModel mo{parents.data, order.data, m.data, inv_m.data, lengths.data, L_e.data,
                       scalar<double>(rec, "g"), scalar<int64_t>(rec, "dim"),
                       scalar<int64_t>(rec, "root"), n, false};
    if (mo.root < 0 || mo.root > 2) fail(std::string(what) + ".root must be 0, 1 or 2");
    if (n - 1 <= sar::DENSE_MAX_EDGES && mo.root == sar::ROOT_FREE) {
        check_shape(std::string(what) + ".L_e", L_e.shape, {B, n - 1, n - 1});
        mo.has_L_e = true;
    }
    for (int64_t b = 0; b < B; ++b) check_tree(mo.parents + b * n, mo.order + b * n, n, what);
    return mo;
}

// A batched EdgeInputs record (B systems of ne rods in d dimensions) and the number of its
// stage samples of Rd.
struct BatchInputs {
    int64_t mode, k, samples;
    double *w, *frame;
    const double *kc, *kv, *Rd, *Rd_dot, *Rd_ddot;

    sar::EdgeInputs row(int64_t b, int64_t ne, int64_t d) const {
        const int64_t rd = samples * ne * d;
        return sar::EdgeInputs{mode, w + b * ne * k, k, kc + b * ne, kv + b * ne,
                               Rd + b * rd, Rd_dot + b * rd, Rd_ddot + b * rd,
                               frame + b * ne * d};
    }
};

BatchInputs batch_inputs(nb::handle rec, int64_t B, int64_t ne, int64_t d, int64_t min_samples,
                         bool writable_w) {
    const char* what = "EdgeInputs";
    BatchInputs in{};
    in.mode = scalar<int64_t>(rec, "mode");
    if (in.mode < sar::LAW || in.mode > sar::JOINT_TORQUE) fail("EdgeInputs.mode must be 0 .. 4");
    auto w = field<double>(rec, what, "w", 3, writable_w, {B, ne});
    in.k = w[2];
    const int64_t need_k =
        in.mode == sar::PROJECTED
            ? d
            : (in.mode == sar::TANGENTIAL || in.mode == sar::JOINT_TORQUE ? d - 1 : 0);
    if (in.k < need_k)
        fail("EdgeInputs.w must have " + std::to_string(need_k) + " inputs per rod, got " +
             std::to_string(in.k));
    in.w = w.data;
    in.kc = field<const double>(rec, what, "kc", 2, false, {B, ne}).data;
    in.kv = field<const double>(rec, what, "kv", 2, false, {B, ne}).data;
    auto Rd = field<const double>(rec, what, "Rd", 4, false, {B, ANY, ne, d});
    in.samples = Rd[1];
    in.Rd = Rd.data;
    in.Rd_dot = field<const double>(rec, what, "Rd_dot", 4, false, {B, in.samples, ne, d}).data;
    in.Rd_ddot = field<const double>(rec, what, "Rd_ddot", 4, false, {B, in.samples, ne, d}).data;
    in.frame = field<double>(rec, what, "frame", 3, false, {B, ne, d}).data;
    if (in.mode == sar::LAW && in.samples < min_samples)
        fail("EdgeInputs.Rd must hold " + std::to_string(min_samples) +
             " stage samples for the LAW, got " + std::to_string(in.samples));
    if (in.samples < 1) fail("EdgeInputs.Rd must hold at least one stage sample");
    return in;
}

int64_t check_dim(int64_t d, const sar::Model& m) {
    if (d != 2 && d != 3) fail("the kernel runs in 2 or 3 dimensions, got " + std::to_string(d));
    if (m.dim != d) fail("Model.dim is " + std::to_string(m.dim) + " but the state has d = " +
                         std::to_string(d));
    return d;
}

// -- the kernel's batched entry points (sar_gym.kernel) -----------------------------------------

void integrate(nb::handle plant_r, nb::handle ctrl_r, nb::handle inputs_r, nb::handle exo_r,
               nb::handle Q_h, nb::handle Qdot_h, double h, int64_t n_steps, int64_t record_every,
               nb::handle trace_r, nb::handle status_h) {
    const sar::Model plant = model(plant_r, "plant"), ctrl = model(ctrl_r, "ctrl");
    auto Q = array<double>(Q_h, "Q", 3, true);
    const int64_t B = Q[0], n = Q[1], d = check_dim(Q[2], plant), ne = n - 1;
    if (n != plant.n || n != ctrl.n) fail("Q must have the model's number of nodes");
    auto Qdot = array<double>(Qdot_h, "Qdot", 3, true);
    check_shape("Qdot", Qdot.shape, Q.shape);
    if (n_steps < 0 || record_every < 1) fail("n_steps must be >= 0 and record_every >= 1");
    const int64_t S = 2 * n_steps + 1;
    const BatchInputs in = batch_inputs(inputs_r, B, ne, d, S, false);
    auto f_l = field<const double>(exo_r, "Exogenous", "f_l", 3, false, {B, ANY, d});
    auto f_ff = field<const double>(exo_r, "Exogenous", "f_ff", 3, false, {B, f_l[1], d});
    auto push = field<const double>(exo_r, "Exogenous", "push", 3, false, {B, n, d});
    if (in.mode != sar::PASSIVE && f_l[1] < S)
        fail("Exogenous.f_l must hold " + std::to_string(S) + " stage samples, got " +
             std::to_string(f_l[1]));
    auto tQ = field<double>(trace_r, "Trace", "Q", 4, true, {B, ANY, n, d});
    const int64_t R = tQ[1];
    auto tQd = field<double>(trace_r, "Trace", "Qdot", 4, true, {B, R, n, d});
    auto tF = field<double>(trace_r, "Trace", "F", 4, true, {B, R, n, d});
    auto tl = field<double>(trace_r, "Trace", "lam", 3, true, {B, R, ne});
    auto status = array<int64_t>(status_h, "status", 1, true);
    check_shape("status", status.shape, {B});
    const int64_t Sf = f_l[1];
    const sar::Integrator run = sar::integrator(d, plant.n, ctrl.n);
    nb::gil_scoped_release release;
    std::vector<double> work(static_cast<size_t>(sar::workspace_size(n, d)));
    for (int64_t b = 0; b < B; ++b) {
        const sar::Exogenous exo{f_l.data + b * Sf * d, f_ff.data + b * Sf * d,
                                 push.data + b * n * d};
        const sar::Trace tr{tQ.data + b * R * n * d, tQd.data + b * R * n * d,
                            tF.data + b * R * n * d, tl.data + b * R * ne, R};
        status.data[b] = run(plant, ctrl, in.row(b, ne, d), exo, Q.data + b * n * d,
                             Qdot.data + b * n * d, h, n_steps, record_every, tr, work.data());
    }
}

void accelerations(nb::handle model_r, nb::handle Q_h, nb::handle Qdot_h, nb::handle F_h,
                   nb::handle Qddot_h, nb::handle lam_h, nb::handle status_h) {
    const sar::Model mo = model(model_r);
    auto Q = array<const double>(Q_h, "Q", 3, false);
    const int64_t B = Q[0], n = Q[1], d = check_dim(Q[2], mo);
    if (n != mo.n) fail("Q must have the model's number of nodes");
    auto Qdot = array<const double>(Qdot_h, "Qdot", 3, false);
    auto F = array<const double>(F_h, "F", 3, false);
    auto Qddot = array<double>(Qddot_h, "Qddot", 3, true);
    auto lam = array<double>(lam_h, "lam", 2, true);
    auto status = array<int64_t>(status_h, "status", 1, true);
    for (auto* s : {&Qdot.shape, &F.shape}) check_shape("Qdot and F", *s, Q.shape);
    check_shape("Qddot", Qddot.shape, Q.shape);
    check_shape("lam", lam.shape, {B, n - 1});
    check_shape("status", status.shape, {B});
    nb::gil_scoped_release release;
    std::vector<double> work(static_cast<size_t>(sar::workspace_size(n, d)));
    const sar::Scratch sc = sar::scratch(work.data(), n, d);
    for (int64_t b = 0; b < B; ++b) {
        const bool ok = sar::accelerations_one(mo, Q.data + b * n * d, Qdot.data + b * n * d,
                                               F.data + b * n * d, d, sc, lam.data + b * (n - 1),
                                               Qddot.data + b * n * d);
        status.data[b] = ok ? sar::OK : sar::SINGULAR;
    }
}

void edge_inputs(nb::handle inputs_r, nb::handle Qe_h, nb::handle Qe_dot_h, nb::handle lengths_h,
                 nb::handle U_h) {
    auto Qe = array<const double>(Qe_h, "Qe", 3, false);
    const int64_t B = Qe[0], ne = Qe[1], d = Qe[2];
    if (d != 2 && d != 3) fail("the kernel runs in 2 or 3 dimensions");
    auto Qe_dot = array<const double>(Qe_dot_h, "Qe_dot", 3, false);
    check_shape("Qe_dot", Qe_dot.shape, Qe.shape);
    auto lengths = array<const double>(lengths_h, "lengths", 1, false);
    check_shape("lengths", lengths.shape, {ne});
    auto U = array<double>(U_h, "U", 3, true);
    check_shape("U", U.shape, Qe.shape);
    const BatchInputs in = batch_inputs(inputs_r, B, ne, d, 1, false);
    nb::gil_scoped_release release;
    for (int64_t b = 0; b < B; ++b)
        sar::edge_inputs_one(in.row(b, ne, d), 0, Qe.data + b * ne * d, Qe_dot.data + b * ne * d,
                             lengths.data, ne, d, U.data + b * ne * d);
}

void recursive_forces(nb::handle model_r, nb::handle U_h, nb::handle f_l_h, nb::handle F_h) {
    const sar::Model mo = model(model_r);
    auto U = array<const double>(U_h, "U", 3, false);
    const int64_t B = U[0], d = U[2];
    check_shape("U", U.shape, {B, mo.n - 1, d});
    auto f_l = array<const double>(f_l_h, "f_l", 2, false);
    check_shape("f_l", f_l.shape, {B, d});
    auto F = array<double>(F_h, "F", 3, true);
    check_shape("F", F.shape, {B, mo.n, d});
    nb::gil_scoped_release release;
    for (int64_t b = 0; b < B; ++b)
        sar::recursive_forces_one(mo, U.data + b * (mo.n - 1) * d, f_l.data + b * d,
                                  f_l.data + b * d, d, F.data + b * mo.n * d);
}

// The node forces F (B, n, d) of joint torques tau (B, n-1, d): row j the torque of the motor at
// rod j's tail (a scalar in column 0 in the plane, a vector in space; zeros where none).
void joint_forces(nb::handle model_r, nb::handle Q_h, nb::handle tau_h, nb::handle F_h) {
    const sar::Model mo = model(model_r);
    auto Q = array<const double>(Q_h, "Q", 3, false);
    const int64_t B = Q[0], n = Q[1], d = check_dim(Q[2], mo), ne = n - 1;
    if (n != mo.n) fail("Q must have the model's number of nodes");
    auto tau = array<const double>(tau_h, "tau", 3, false);
    check_shape("tau", tau.shape, {B, ne, d});
    auto F = array<double>(F_h, "F", 3, true);
    check_shape("F", F.shape, Q.shape);
    nb::gil_scoped_release release;
    std::vector<double> Qe(static_cast<size_t>(ne * d));
    for (int64_t b = 0; b < B; ++b) {
        double* Fb = F.data + b * n * d;
        for (int64_t i = 0; i < n * d; ++i) Fb[i] = 0.0;
        sar::edge_coordinates_one(Q.data + b * n * d, mo.parents, n, d, Qe.data());
        sar::joint_forces_one(mo, Qe.data(), tau.data + b * ne * d, d, Fb);
    }
}

bool tree_factor(nb::handle model_r, nb::handle Qe_h, nb::handle S_h) {
    const sar::Model mo = model(model_r);
    auto Qe = array<const double>(Qe_h, "Qe", 2, false);
    check_shape("Qe", Qe.shape, {mo.n - 1, ANY});
    auto S = array<double>(S_h, "S", 1, true);
    if (S[0] < sar::solver_size(mo.n, Qe[1])) fail("S must hold solver_size(n, d) floats");
    return sar::tree_factor(mo, Qe.data, Qe[1], S.data);
}

void tree_solve(nb::handle model_r, nb::handle Qe_h, nb::handle c_h, nb::handle G_h,
                nb::handle S_h, nb::handle lam_h, nb::handle acc_h) {
    const sar::Model mo = model(model_r);
    auto Qe = array<const double>(Qe_h, "Qe", 2, false);
    const int64_t d = Qe[1];
    check_shape("Qe", Qe.shape, {mo.n - 1, d});
    auto c = array<const double>(c_h, "c", 1, false);
    check_shape("c", c.shape, {mo.n - 1});
    auto G = array<const double>(G_h, "G", 2, false);
    check_shape("G", G.shape, {mo.n, d});
    auto S = array<double>(S_h, "S", 1, true);
    if (S[0] < sar::solver_size(mo.n, d)) fail("S must hold solver_size(n, d) floats");
    auto lam = array<double>(lam_h, "lam", 1, true);
    check_shape("lam", lam.shape, {mo.n - 1});
    auto acc = array<double>(acc_h, "acc", 2, true);
    check_shape("acc", acc.shape, {mo.n, d});
    sar::tree_solve(mo, Qe.data, c.data, G.data, d, S.data, lam.data, acc.data);
}

// -- trajectories (sar_gym.trajectories) ---------------------------------------------------------

void shape_many(nb::handle ts_h, nb::handle lengths_h, nb::handle phi0_h, nb::handle amp_h,
                double omega, nb::handle phase_h, nb::handle chi0_h, nb::handle chi_amp_h,
                nb::handle chi_phase_h, nb::handle Rd_h, nb::handle Rd_dot_h,
                nb::handle Rd_ddot_h) {
    auto ts = array<const double>(ts_h, "ts", 1, false);
    auto lengths = array<const double>(lengths_h, "lengths", 1, false);
    const int64_t T = ts[0], ne = lengths[0];
    std::vector<const double*> rows;
    for (auto [h, name] : {std::pair{phi0_h, "phi0"}, {amp_h, "amplitude"}, {phase_h, "phase"},
                           {chi0_h, "chi0"}, {chi_amp_h, "chi_amplitude"},
                           {chi_phase_h, "chi_phase"}}) {
        auto a = array<const double>(h, name, 1, false);
        check_shape(name, a.shape, {ne});
        rows.push_back(a.data);
    }
    auto Rd = array<double>(Rd_h, "Rd", 3, true);
    const int64_t d = Rd[2];
    if (d != 2 && d != 3) fail("a shape is planar (d = 2) or in space (d = 3)");
    check_shape("Rd", Rd.shape, {T, ne, d});
    auto Rd_dot = array<double>(Rd_dot_h, "Rd_dot", 3, true);
    auto Rd_ddot = array<double>(Rd_ddot_h, "Rd_ddot", 3, true);
    check_shape("Rd_dot", Rd_dot.shape, Rd.shape);
    check_shape("Rd_ddot", Rd_ddot.shape, Rd.shape);
    for (int64_t i = 0; i < T; ++i)
        sar::shape_at(ts.data[i], lengths.data, ne, d, rows[0], rows[1], omega, rows[2], rows[3],
                      rows[4], rows[5], Rd.data + i * ne * d, Rd_dot.data + i * ne * d,
                      Rd_ddot.data + i * ne * d);
}

void sinusoids_many(nb::handle ts_h, nb::handle amp_h, nb::handle omega_h, nb::handle phase_h,
                    nb::handle offset_h, nb::handle out_h) {
    auto ts = array<const double>(ts_h, "ts", 1, false);
    auto amp = array<const double>(amp_h, "amplitude", 2, false);
    const int64_t K = amp[0], d = amp[1];
    auto omega = array<const double>(omega_h, "omega", 1, false);
    auto phase = array<const double>(phase_h, "phase", 1, false);
    auto offset = array<const double>(offset_h, "offset", 1, false);
    check_shape("omega", omega.shape, {K});
    check_shape("phase", phase.shape, {K});
    check_shape("offset", offset.shape, {d});
    auto out = array<double>(out_h, "out", 2, true);
    check_shape("out", out.shape, {ts[0], d});
    for (int64_t i = 0; i < ts[0]; ++i)
        sar::sinusoids_at(ts.data[i], amp.data, K, omega.data, phase.data, offset.data, d,
                          out.data + i * d);
}

// -- the geometry (sar_gym.geometry) ------------------------------------------------------------

struct Shapes {
    int64_t n, d;
};

// Q (n, d) and parents (n,) of one tree, checked.
Shapes tree_arrays(nb::handle Q, nb::handle parents, const double** Qp, const int64_t** pp) {
    auto q = array<const double>(Q, "Q", 2, false);
    auto p = array<const int64_t>(parents, "parents", 1, false);
    const int64_t n = q[0], d = q[1];
    if (d != 2 && d != 3) fail("Q must have 2 or 3 columns");
    if (p[0] != n) fail("parents must have one entry per node of Q");
    for (int64_t i = 1; i < n; ++i)
        if (!(p.data[i] >= 0 && p.data[i] < i)) fail("parents must list a parent before its child");
    *Qp = q.data;
    *pp = p.data;
    return Shapes{n, d};
}

// Rod pairs' clearances into h (k,) and, if grad is (k, n, d) and not empty, their gradients.
void pair_clearances(nb::handle Q, nb::handle parents, double radius, nb::handle pairs,
                     nb::handle h, nb::handle grad) {
    const double* q;
    const int64_t* par;
    const Shapes sh = tree_arrays(Q, parents, &q, &par);
    const int64_t n = sh.n, d = sh.d, ne = n - 1;
    auto pr = array<const int64_t>(pairs, "pairs", 2, false);
    const int64_t k = pr[0];
    if (pr[1] != 2) fail("pairs must have shape (k, 2)");
    auto out = array<double>(h, "h", 1, true);
    check_shape("h", out.shape, {k});
    auto g = array<double>(grad, "grad", 3, true);
    const bool with_grad = g[0] != 0;
    if (with_grad) check_shape("grad", g.shape, {k, n, d});
    for (int64_t i = 0; i < k; ++i) {
        const int64_t j1 = pr.data[2 * i], j2 = pr.data[2 * i + 1];
        if (!(j1 >= 0 && j1 < ne && j2 >= 0 && j2 < ne)) fail("pairs must index rods");
    }
    nb::gil_scoped_release release;
    double local[12];
    for (int64_t i = 0; i < k; ++i) {
        const int64_t j1 = pr.data[2 * i], j2 = pr.data[2 * i + 1];
        out.data[i] = sar::pair_clearance(q, par, d, radius, j1, j2, with_grad ? local : nullptr);
        if (!with_grad) continue;
        double* gi = g.data + i * n * d;
        for (int64_t x = 0; x < n * d; ++x) gi[x] = 0.0;
        const int64_t nodes[4] = {par[j1 + 1], j1 + 1, par[j2 + 1], j2 + 1};
        for (int a = 0; a < 4; ++a)
            for (int64_t c = 0; c < d; ++c) gi[nodes[a] * d + c] += local[a * d + c];
    }
}

sar::Geometry geometry_of(nb::handle spheres, nb::handle floor, double radius, int64_t d) {
    auto sp = array<const double>(spheres, "spheres", 2, false);
    if (sp[1] != d + 1) fail("spheres must have shape (m, d + 1)");
    auto fl = array<const double>(floor, "floor", 1, false);
    if (fl[0] > 1) fail("floor must hold 0 or 1 heights");
    return sar::Geometry{radius, sp.data, sp[0], fl[0] == 1, fl[0] == 1 ? fl.data[0] : 0.0};
}

// Every rod's clearance to every obstacle into h (ne, c) and, if grad is (ne, c, n, d) and not
// empty, their gradients.
void obstacle_clearances(nb::handle Q, nb::handle parents, double radius, nb::handle spheres,
                         nb::handle floor, nb::handle h, nb::handle grad) {
    const double* q;
    const int64_t* par;
    const Shapes sh = tree_arrays(Q, parents, &q, &par);
    const int64_t n = sh.n, d = sh.d, ne = n - 1;
    const sar::Geometry geo = geometry_of(spheres, floor, radius, d);
    const int64_t c = geo.m + (geo.has_floor ? 1 : 0);
    auto out = array<double>(h, "h", 2, true);
    check_shape("h", out.shape, {ne, c});
    auto g = array<double>(grad, "grad", 4, true);
    const bool with_grad = g[0] != 0;
    if (with_grad) check_shape("grad", g.shape, {ne, c, n, d});
    nb::gil_scoped_release release;
    double local[6];
    for (int64_t j = 0; j < ne; ++j)
        for (int64_t o = 0; o < c; ++o) {
            out.data[j * c + o] = sar::obstacle_clearance(q, par, d, geo, j, o,
                                                          with_grad ? local : nullptr);
            if (!with_grad) continue;
            double* gi = g.data + (j * c + o) * n * d;
            for (int64_t x = 0; x < n * d; ++x) gi[x] = 0.0;
            for (int64_t k = 0; k < d; ++k) {
                gi[par[j + 1] * d + k] += local[k];
                gi[(j + 1) * d + k] += local[d + k];
            }
        }
}

// The smallest clearance of all rod pairs and rod-obstacle pairs (+inf if there are none) and
// the number in contact, through the step's scan (sweep and prune from BROAD_PHASE_MIN_RODS rods
// unless broad is false).
nb::tuple min_clearance(nb::handle Q, nb::handle parents, double radius, nb::handle spheres,
                        nb::handle floor, bool broad) {
    const double* q;
    const int64_t* par;
    const Shapes sh = tree_arrays(Q, parents, &q, &par);
    const int64_t ne = sh.n - 1, d = sh.d;
    const sar::Geometry geo = geometry_of(spheres, floor, radius, d);
    std::vector<int64_t> order(static_cast<size_t>(ne + 2), -1);
    std::vector<double> box(static_cast<size_t>(2 * ne * d));
    sar::ContactScan scan;
    {
        nb::gil_scoped_release release;
        scan = sar::contacts_at(q, par, ne, d, geo, nullptr, broad ? order.data() : nullptr,
                                box.data());
    }
    return nb::make_tuple(scan.min_clearance, scan.contacts);
}

// -- the env step (sar_gym.envs.step) ------------------------------------------------------------

// The eight records of a batch, bound once (kernel.bind): step(lo, hi) and place(b) then take
// only scalars and run without the GIL.
class Step {
public:
    Step(nb::object plant, nb::object ctrl, nb::object params, nb::object shape,
         nb::object forces, nb::object state, nb::object out, nb::object buf,
         nb::object contacts)
        : records_(nb::make_tuple(plant, ctrl, params, shape, forces, state, out, buf,
                                  contacts)) {
        sar::StepRecords& R = R_;
        auto Q = field<double>(state, "State", "Q", 3, true);
        const int64_t B = Q[0], n = Q[1], d = Q[2], ne = n - 1;
        if (d != 2 && d != 3) fail("the kernel runs in 2 or 3 dimensions");
        R.B = B, R.n = n, R.ne = ne, R.d = d;
        R.plant = batch_model(plant, "plant", B);
        R.ctrl = batch_model(ctrl, "ctrl", B);
        if (R.plant.n != n || R.ctrl.n != n) fail("the models must have the state's nodes");
        if (R.plant.dim != d || R.ctrl.dim != d) fail("Model.dim must be the state's d");
        // StepParams
        sar::StepParams& p = R.params;
        p.dt = scalar<double>(params, "dt");
        p.h = scalar<double>(params, "h");
        p.substeps = scalar<int64_t>(params, "substeps");
        p.u_max = scalar<double>(params, "u_max");
        p.omega_max = scalar<double>(params, "omega_max");
        p.w_tracking = scalar<double>(params, "w_tracking");
        p.w_velocity = scalar<double>(params, "w_velocity");
        p.w_effort = scalar<double>(params, "w_effort");
        p.sampled_force = nb::cast<bool>(nb::bool_(nb::getattr(params, "sampled_force")));
        p.feedforward = scalar<int64_t>(params, "feedforward");
        p.a_max = scalar<double>(params, "a_max");
        p.frame = nb::cast<bool>(nb::bool_(nb::getattr(params, "frame")));
        p.collisions = scalar<int64_t>(params, "collisions");
        if (p.collisions < sar::COLLISIONS_OFF || p.collisions > sar::COLLISIONS_TERMINATE)
            fail("StepParams.collisions must be a collisions code (0, 1 or 2)");
        if (p.substeps < 1) fail("StepParams.substeps must be >= 1");
        if (p.frame && d != 3) fail("StepParams.frame needs d = 3");
        // Shape
        const char* sh = "Shape";
        R.phi0 = field<const double>(shape, sh, "phi0", 2, false, {B, ne}).data;
        R.amplitude = field<const double>(shape, sh, "amplitude", 2, false, {B, ne}).data;
        R.omega = field<const double>(shape, sh, "omega", 1, false, {B}).data;
        R.phase = field<const double>(shape, sh, "phase", 2, false, {B, ne}).data;
        R.chi0 = field<const double>(shape, sh, "chi0", 2, false, {B, ne}).data;
        R.chi_amplitude = field<const double>(shape, sh, "chi_amplitude", 2, false, {B, ne}).data;
        R.chi_phase = field<const double>(shape, sh, "chi_phase", 2, false, {B, ne}).data;
        // LeaderForces
        const char* lf = "LeaderForces";
        auto amp = field<const double>(forces, lf, "amplitude", 3, false, {B, ANY, d});
        R.K = amp[1];
        R.S = 2 * p.substeps + 1;
        R.f_amplitude = amp.data;
        R.f_omega = field<const double>(forces, lf, "omega", 2, false, {B, R.K}).data;
        R.f_phase = field<const double>(forces, lf, "phase", 2, false, {B, R.K}).data;
        R.f_offset = field<const double>(forces, lf, "offset", 2, false, {B, d}).data;
        R.samples = field<double>(forces, lf, "samples", 3, true, {B, R.S, d}).data;
        R.ff_samples = field<double>(forces, lf, "ff_samples", 3, true, {B, R.S, d}).data;
        R.push = field<double>(forces, lf, "push", 3, true, {B, n, d}).data;
        // State
        R.Q = Q.data;
        R.Qdot = field<double>(state, "State", "Qdot", 3, true, {B, n, d}).data;
        R.t = field<double>(state, "State", "t", 1, true, {B}).data;
        R.status = field<int64_t>(state, "State", "status", 1, true, {B}).data;
        R.frame = field<double>(state, "State", "frame", 3, true, {B, ne, d}).data;
        // Outputs
        const char* ou = "Outputs";
        auto obs = field<float>(out, ou, "obs", 2, true, {B});
        R.obs = obs.data;
        R.obs_size = obs[1];
        const int64_t base = sar::N_FIELDS * d + (p.frame ? d : 0);
        if (R.obs_size != ne * base && R.obs_size != ne * (base + 2))
            fail("Outputs.obs must have " + std::to_string(ne * base) + " or " +
                 std::to_string(ne * (base + 2)) + " entries per system, got " +
                 std::to_string(R.obs_size));
        R.stat = field<double>(out, ou, "stat", 2, true, {B, sar::N_STAT}).data;
        R.edge_error = field<double>(out, ou, "edge_error", 2, true, {B, ne}).data;
        R.leader_force = field<double>(out, ou, "leader_force", 2, true, {B, d}).data;
        R.Rd3 = field<double>(out, ou, "Rd3", 4, true, {B, 3, ne, d}).data;
        R.rod_terms = field<double>(out, ou, "rod_terms", 3, true, {B, ne, 3}).data;
        // Buffers
        const char* bu = "Buffers";
        auto actions = field<double>(buf, bu, "actions", 3, true, {B, ne});
        R.actions = actions.data;
        R.k = actions[2];
        nb::object inputs = nb::getattr(buf, "inputs");
        const BatchInputs in = batch_inputs(inputs, B, ne, d, 1, true);
        if (in.k != R.k) fail("Buffers.inputs.w must have the actions' shape");
        if (in.mode == sar::LAW || in.mode == sar::PASSIVE)
            fail("the env step takes tangential, projected or joint-torque inputs");
        R.mode = in.mode;
        R.w = in.w;
        R.in_frame = in.frame;
        R.kc = in.kc, R.kv = in.kv, R.Rd = in.Rd, R.Rd_dot = in.Rd_dot, R.Rd_ddot = in.Rd_ddot;
        R.rd_samples = in.samples;
        nb::object trace = nb::getattr(buf, "trace");
        R.tr_Q = field<double>(trace, "Buffers.trace", "Q", 4, true, {B, 2, n, d}).data;
        R.tr_Qdot = field<double>(trace, "Buffers.trace", "Qdot", 4, true, {B, 2, n, d}).data;
        R.tr_F = field<double>(trace, "Buffers.trace", "F", 4, true, {B, 2, n, d}).data;
        R.tr_lam = field<double>(trace, "Buffers.trace", "lam", 3, true, {B, 2, ne}).data;
        auto work = field<double>(buf, bu, "work", 2, true, {B});
        R.work = work.data;
        R.work_size = work[1];
        if (R.work_size < sar::workspace_size(n, d))
            fail("Buffers.work must hold workspace_size(n, d) floats per system");
        // Contacts
        if (p.collisions != sar::COLLISIONS_OFF) {
            if (contacts.is_none()) fail("collisions on need a Contacts record");
            const char* co = "Contacts";
            auto spheres = field<const double>(contacts, co, "spheres", 2, false, {ANY, d + 1});
            auto floor = field<const double>(contacts, co, "floor", 1, false);
            if (floor[0] > 1) fail("Contacts.floor must hold 0 or 1 heights");
            R.geo = sar::Geometry{scalar<double>(contacts, "rod_radius"), spheres.data,
                                  spheres[0], floor[0] == 1, floor[0] == 1 ? floor.data[0] : 0.0};
            if (!(R.geo.radius >= 0.0)) fail("Contacts.rod_radius must be >= 0");
            R.safety = field<double>(contacts, co, "safety", 2, true, {B, sar::N_SAFETY}).data;
            R.rod_cost = field<double>(contacts, co, "rod_cost", 2, true, {B, ne}).data;
            R.order = field<int64_t>(contacts, co, "order", 2, true, {B, ne + 2}).data;
            R.box = field<double>(contacts, co, "box", 2, true, {B, 2 * ne * d}).data;
        }
    }

    bool step(int64_t lo, int64_t hi) {
        if (lo < 0 || hi > R_.B || lo > hi) fail("0 <= lo <= hi <= B must hold");
        nb::gil_scoped_release release;
        return sar::step_batch(R_, lo, hi);
    }

    void place(int64_t b) {
        if (b < 0 || b >= R_.B) fail("b must index a system of the batch");
        nb::gil_scoped_release release;
        sar::place(R_, b);
    }

    nb::tuple records() const { return records_; }

private:
    nb::tuple records_;  // keeps every array the pointers below read alive
    sar::StepRecords R_{};
};

}  // namespace

// The core's scalar double rate, for benchmarks/floor.py: `iters` rounds of x = x * a + b (a
// multiply and an add, 2 flops a round, not fused: the extension targets baseline x86-64, as the
// kernel does) on one dependent chain (flop_chain: the latency bound) or on 12 independent ones
// (flop_independent: the throughput bound of scalar code; not vectorised, since the kernel is
// scalar). Returns the result so that the loop is not optimised away.
#if defined(__GNUC__) && !defined(__clang__)
#define SAR_SCALAR __attribute__((noinline, optimize("no-tree-vectorize", "no-tree-slp-vectorize")))
#else
#define SAR_SCALAR
#endif
SAR_SCALAR double flop_chain(int64_t iters, double a, double b) {
    nb::gil_scoped_release release;
    double x = 1.0;
    for (int64_t i = 0; i < iters; ++i) x = x * a + b;
    return x;
}

SAR_SCALAR double flop_independent(int64_t iters, double a, double b) {
    nb::gil_scoped_release release;
    constexpr int K = 12;
    double x[K];
    for (int k = 0; k < K; ++k) x[k] = 1.0 + 0.01 * k;
    for (int64_t i = 0; i < iters; ++i)
        for (int k = 0; k < K; ++k) x[k] = x[k] * a + b;
    double s = 0.0;
    for (int k = 0; k < K; ++k) s += x[k];
    return s;
}

NB_MODULE(_core, m) {
    m.doc() = "sar_gym's compiled physics kernel and env step (see sar_gym.kernel).";
    m.attr("LAW") = sar::LAW;
    m.attr("TANGENTIAL") = sar::TANGENTIAL;
    m.attr("PROJECTED") = sar::PROJECTED;
    m.attr("PASSIVE") = sar::PASSIVE;
    m.attr("JOINT_TORQUE") = sar::JOINT_TORQUE;
    m.attr("ROOT_FREE") = sar::ROOT_FREE;
    m.attr("ROOT_PINNED") = sar::ROOT_PINNED;
    m.attr("ROOT_RAIL") = sar::ROOT_RAIL;
    m.attr("DENSE_MAX_EDGES") = sar::DENSE_MAX_EDGES;
    m.attr("OK") = sar::OK;
    m.attr("NONFINITE") = sar::NONFINITE;
    m.attr("SINGULAR") = sar::SINGULAR;
    m.attr("DIVERGED") = sar::DIVERGED;
    m.attr("N_FIELDS") = sar::N_FIELDS;
    m.attr("FIELDS") = nb::make_tuple(sar::DIRECTION, sar::RATE, sar::DESIRED_DIRECTION,
                                      sar::DESIRED_RATE, sar::DESIRED_ACCELERATION);
    m.attr("STAT") = nb::make_tuple(sar::REWARD, sar::TRACKING, sar::VELOCITY, sar::EFFORT,
                                    sar::MSE, sar::RESIDUAL, sar::PEAK_OMEGA, sar::SATURATION);
    m.attr("N_STAT") = sar::N_STAT;
    m.attr("ANGULAR_SPEED") = sar::ANGULAR_SPEED;
    m.attr("COLLISION") = sar::COLLISION;
    m.attr("COLLISIONS") = nb::make_tuple(sar::COLLISIONS_OFF, sar::COLLISIONS_COST,
                                          sar::COLLISIONS_TERMINATE);
    m.attr("SAFETY") = nb::make_tuple(sar::MIN_CLEARANCE, sar::COST, sar::CONTACTS);
    m.attr("BROAD_PHASE_MIN_RODS") = sar::BROAD_PHASE_MIN_RODS;
    m.attr("FEEDFORWARD") = nb::make_tuple(sar::FF_EXACT, sar::FF_NONE, sar::FF_DELAYED);

    m.def("workspace_size", &sar::workspace_size, "n"_a, "d"_a);
    m.def("solver_size", &sar::solver_size, "n"_a, "d"_a);
    m.def("integrate", &integrate, "plant"_a, "ctrl"_a, "inputs"_a, "exo"_a, "Q"_a, "Qdot"_a,
          "h"_a, "n_steps"_a, "record_every"_a, "trace"_a, "status"_a);
    m.def("accelerations", &accelerations, "model"_a, "Q"_a, "Qdot"_a, "F"_a, "Qddot"_a,
          "lam"_a, "status"_a);
    m.def("edge_inputs", &edge_inputs, "inputs"_a, "Qe"_a, "Qe_dot"_a, "lengths"_a, "U"_a);
    m.def("recursive_forces", &recursive_forces, "model"_a, "U"_a, "f_l"_a, "F"_a);
    m.def("joint_forces", &joint_forces, "model"_a, "Q"_a, "tau"_a, "F"_a);
    m.def("tree_factor", &tree_factor, "model"_a, "Qe"_a, "S"_a);
    m.def("tree_solve", &tree_solve, "model"_a, "Qe"_a, "c"_a, "G"_a, "S"_a, "lam"_a, "acc"_a);
    m.def("shape_many", &shape_many);
    m.def("pair_clearances", &pair_clearances, "Q"_a, "parents"_a, "radius"_a, "pairs"_a, "h"_a,
          "grad"_a);
    m.def("obstacle_clearances", &obstacle_clearances, "Q"_a, "parents"_a, "radius"_a,
          "spheres"_a, "floor"_a, "h"_a, "grad"_a);
    m.def("min_clearance", &min_clearance, "Q"_a, "parents"_a, "radius"_a, "spheres"_a,
          "floor"_a, "broad"_a = true);
    m.def("sinusoids_many", &sinusoids_many);
    m.def("flop_chain", &flop_chain, "iters"_a, "a"_a, "b"_a);
    m.def("flop_independent", &flop_independent, "iters"_a, "a"_a, "b"_a);
    nb::class_<Step>(m, "Step")
        .def(nb::init<nb::object, nb::object, nb::object, nb::object, nb::object, nb::object,
                      nb::object, nb::object, nb::object>(),
             "plant"_a, "ctrl"_a, "params"_a, "shape"_a, "forces"_a, "state"_a, "out"_a,
             "buf"_a, "contacts"_a = nb::none())
        .def("step", &Step::step, "lo"_a, "hi"_a)
        .def("place", &Step::place, "b"_a)
        .def_prop_ro("records", &Step::records);
}
