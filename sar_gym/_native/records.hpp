// The records the kernel reads, as C++ views of the arrays of sar_gym/model.py's named tuples.
//
// A view holds raw pointers into C-contiguous arrays that the Python records own (bindings.cpp
// checks dtype, contiguity and shape once, when a record is bound, and keeps the record alive).
// Views are per system: the batched entry points offset the pointers by the system's row.
#pragma once

#include <cmath>
#include <cstdint>

namespace sar {

// Codes shared with sar_gym/model.py (checked at import by sar_gym/kernel.py).
constexpr int64_t LAW = 0, TANGENTIAL = 1, PROJECTED = 2, PASSIVE = 3, JOINT_TORQUE = 4;
constexpr int64_t ROOT_FREE = 0, ROOT_PINNED = 1, ROOT_RAIL = 2;
constexpr int64_t DENSE_MAX_EDGES = 10;
// The kernel's status codes (kernel.STATUS_MESSAGES).
constexpr int64_t OK = 0, NONFINITE = 1, SINGULAR = 2, DIVERGED = 3;

// Python's max and min of two floats (numba follows them): the first argument unless the second
// is strictly greater (smaller), so a NaN propagates only from the first argument. The kernel's
// NaN checks rely on exactly this order.
inline double pymax(double a, double b) { return b > a ? b : a; }
inline double pymin(double a, double b) { return b < a ? b : a; }

// Model (sar_gym.model.Model) of one system: n nodes in d dimensions, ne = n - 1 rods.
struct Model {
    const int64_t* parents;  // (n,) edge j = (parents[j+1], j+1)
    const int64_t* order;    // (n,) root to leaves
    const double* m;         // (n,) M = diagM(m)
    const double* inv_m;     // (n,) M^-1
    const double* lengths;   // (ne,) the rod lengths l_j
    double g;
    int64_t dim;
    const double* L_e;  // (ne, ne) D^T M^-1 D of Theorem 1 when the dense solve is used, else null
    int64_t root;
    int64_t n;
};

// EdgeInputs (sar_gym.model.EdgeInputs) of one system.
struct EdgeInputs {
    int64_t mode;
    double* w;  // (ne, k) the agent's inputs (the env step writes them); JOINT_TORQUE: the
                // torque of the motor at rod j's tail, N m (zero where there is none)
    int64_t k;
    const double* kc;  // (ne,)
    const double* kv;  // (ne,)
    const double* Rd;  // (S, ne, d) Q_e,d at the stage samples (LAW), else at least one sample
    const double* Rd_dot;
    const double* Rd_ddot;
    const double* frame;  // (ne, d) each rod's frame vector b_j
};

struct PeriodContacts;  // geometry.hpp

// Exogenous (sar_gym.model.Exogenous) of one system: S = 2 n_steps + 1 stage samples; and, when
// the env checks collisions, where the state after every RK4 substep is scanned into.
struct Exogenous {
    const double* f_l;   // (S, d)
    const double* f_ff;  // (S, d)
    const double* push;  // (n, d)
    const PeriodContacts* contacts = nullptr;
};

// Trace (sar_gym.model.Trace) of one system: R rows.
struct Trace {
    double* Q;     // (R, n, d)
    double* Qdot;  // (R, n, d)
    double* F;     // (R, n, d)
    double* lam;   // (R, ne)
    int64_t rows;
};

// -- small helpers on row-major (rows, d) blocks ------------------------------------------------
inline bool all_finite(const double* X, int64_t size) {
    for (int64_t i = 0; i < size; ++i)
        if (!std::isfinite(X[i])) return false;
    return true;
}

inline void copy_into(double* dst, const double* src, int64_t size) {
    for (int64_t i = 0; i < size; ++i) dst[i] = src[i];
}

// True if the root may move along axis a: every axis when free, x alone on the rail.
inline bool root_moves(int64_t root, int64_t a) {
    if (root == ROOT_FREE) return true;
    return root == ROOT_RAIL && a == 0;
}

// True if J is solved densely: a free root and at most DENSE_MAX_EDGES rods.
inline bool dense_solve(const Model& model, int64_t ne) {
    return ne <= DENSE_MAX_EDGES && model.root == ROOT_FREE;
}

// Q_e = D^T Q, eq. (Qe): row j is r_ej = q_head - q_tail. Also maps Qdot to Qe_dot.
inline void edge_coordinates_one(const double* Q, const int64_t* parents, int64_t n, int64_t d,
                                 double* Qe) {
    for (int64_t j = 0; j < n - 1; ++j) {
        const int64_t i = j + 1, k = parents[i];
        for (int64_t a = 0; a < d; ++a) Qe[j * d + a] = Q[i * d + a] - Q[k * d + a];
    }
}

}  // namespace sar
