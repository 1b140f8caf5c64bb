// Solves with J = L_e ⊙ Q_e Q_e^T (the matrix of eq. (Lambda)): a dense Cholesky for small trees
// with a free root, the O(n) tree elimination beyond (and for every constrained root). Mirrors
// sar_gym/kernel.py's "solves with J" section function by function.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>

#include "records.hpp"

namespace sar {

// In-place lower Cholesky factor of a small SPD matrix J (ne, ne); false if it is not positive
// definite. The diagonal holds 1 / L_jj, so that the solves multiply instead of divide.
inline bool cholesky(double* J, int64_t ne) {
    for (int64_t j = 0; j < ne; ++j) {
        double s = J[j * ne + j];
        for (int64_t p = 0; p < j; ++p) s -= J[j * ne + p] * J[j * ne + p];
        if (!(s > 0.0)) return false;  // also catches NaN
        const double inv = 1.0 / std::sqrt(s);
        J[j * ne + j] = inv;
        for (int64_t i = j + 1; i < ne; ++i) {
            double t = J[i * ne + j];
            for (int64_t p = 0; p < j; ++p) t -= J[i * ne + p] * J[j * ne + p];
            J[i * ne + j] = t * inv;
        }
    }
    return true;
}

// Solve (L L^T) y = x in place, L from cholesky (reciprocal diagonal).
inline void cho_solve(const double* L, int64_t ne, double* x) {
    for (int64_t i = 0; i < ne; ++i) {
        double t = x[i];
        for (int64_t p = 0; p < i; ++p) t -= L[i * ne + p] * x[p];
        x[i] = t * L[i * ne + i];
    }
    for (int64_t i = ne - 1; i >= 0; --i) {
        double t = x[i];
        for (int64_t p = i + 1; p < ne; ++p) t -= L[p * ne + i] * x[p];
        x[i] = t * L[i * ne + i];
    }
}

// Floats of solver scratch: J when dense, else the tree elimination's A, s, b and T.
inline int64_t solver_size(int64_t n, int64_t d) {
    const int64_t ne = n - 1;
    const int64_t tree = n * d * d + ne + n * d + d * d;
    return ne <= DENSE_MAX_EDGES ? std::max(tree, ne * ne) : tree;
}

// The tree elimination's views of the solver memory S: A (n, d, d) each subtree's inverse
// articulated mass; s (n-1,) r_j^T A_head r_j; b (n, d) each subtree's bias acceleration; T (d, d).
struct TreeViews {
    double* A;
    double* s;
    double* b;
    double* T;
};

inline TreeViews tree_views(double* S, int64_t n, int64_t d) {
    int64_t o = n * d * d;
    TreeViews v{S, S + o, nullptr, nullptr};
    o += n - 1;
    v.b = S + o;
    o += n * d;
    v.T = S + o;
    return v;
}

// M <- M^-1 for a small SPD d x d matrix: in closed form for d = 2 and 3, else via Cholesky in
// T; false if not PD.
inline bool spd_inverse(double* M, int64_t d, double* T) {
    if (d == 2) {  // the planar case in closed form
        const double det = M[0] * M[3] - M[1] * M[2];
        if (!(M[0] > 0.0 && det > 0.0)) return false;
        const double inv = 1.0 / det;
        const double a = M[0], b = M[1], c = M[3];
        M[0] = c * inv;
        M[1] = -b * inv;
        M[2] = -b * inv;
        M[3] = a * inv;
        return true;
    }
    if (d == 3) {  // in space: the adjugate over the determinant (Sylvester's criterion for PD)
        const double a = M[0], b = M[1], c = M[2], e = M[4], f = M[5], k = M[8];
        const double c00 = e * k - f * f, c01 = c * f - b * k, c02 = b * f - c * e;
        const double c11 = a * k - c * c, c12 = b * c - a * f, c22 = a * e - b * b;
        const double det = a * c00 + b * c01 + c * c02;
        if (!(a > 0.0 && c22 > 0.0 && det > 0.0)) return false;
        const double inv = 1.0 / det;
        M[0] = c00 * inv;
        M[1] = M[3] = c01 * inv;
        M[2] = M[6] = c02 * inv;
        M[4] = c11 * inv;
        M[5] = M[7] = c12 * inv;
        M[8] = c22 * inv;
        return true;
    }
    for (int64_t i = 0; i < d * d; ++i) T[i] = M[i];
    if (!cholesky(T, d)) return false;
    for (int64_t c = 0; c < d; ++c) {  // column c of the inverse: solve (L L^T) x = e_c
        for (int64_t i = 0; i < d; ++i) {
            double t = i == c ? 1.0 : 0.0;
            for (int64_t p = 0; p < i; ++p) t -= T[i * d + p] * M[p * d + c];
            M[i * d + c] = t * T[i * d + i];
        }
        for (int64_t i = d - 1; i >= 0; --i) {
            double t = M[i * d + c];
            for (int64_t p = i + 1; p < d; ++p) t -= T[p * d + i] * M[p * d + c];
            M[i * d + c] = t * T[i * d + i];
        }
    }
    return true;
}

// The root's articulated inverse mass, in place: (m_0 I + Σ r_c r_cᵀ / s_c)^-1 when free;
// P (P A P)^+ P on the free axes P when constrained (infinite mass elsewhere): zero when pinned,
// 1 / A_xx on x alone on the rail. False if it is singular.
inline bool root_inverse(int64_t root, double* A0, int64_t d, double* T) {
    if (root == ROOT_FREE) return spd_inverse(A0, d, T);
    const double axx = A0[0];
    for (int64_t i = 0; i < d * d; ++i) A0[i] = 0.0;
    if (root == ROOT_RAIL) {
        if (!(axx > 0.0)) return false;
        A0[0] = 1.0 / axx;
    }
    return true;
}

// Factor J = L_e ⊙ Q_e Q_e^T along the tree, in O(n); false if J is singular.
//
// Leaves to root, each subtree hanging from node i answers a force f at i with the acceleration
// A_i f + b_i, where A_i = (m_i I + Σ_children r_c r_cᵀ / s_c)^-1 and s_c = r_cᵀ A_c r_c: the
// articulated-body elimination of the KKT system [M Aᵀ; A 0] of the constrained Euler-Lagrange
// equation (eq. (EL) with the twice-differentiated eq. (hol)), leaves first, without fill-in.
inline bool tree_factor(const Model& model, const double* Qe, int64_t d, double* S) {
    const int64_t n = model.n;
    TreeViews v = tree_views(S, n, d);
    double* A = v.A;
    const int64_t dd = d * d;
    for (int64_t i = 0; i < n; ++i) {
        for (int64_t e = 0; e < dd; ++e) A[i * dd + e] = 0.0;
        for (int64_t a = 0; a < d; ++a) A[i * dd + a * d + a] = model.m[i];
    }
    for (int64_t p = n - 1; p >= 0; --p) {  // children before parents
        const int64_t i = model.order[p];
        if (i == 0) return root_inverse(model.root, A, d, v.T);
        double* Ai = A + i * dd;
        if (!spd_inverse(Ai, d, v.T)) return false;
        const int64_t j = i - 1;
        const double* r = Qe + j * d;
        double sj = 0.0;
        for (int64_t a = 0; a < d; ++a)
            for (int64_t c = 0; c < d; ++c) sj += r[a] * Ai[a * d + c] * r[c];
        if (!(sj > 0.0)) return false;
        v.s[j] = sj;
        double* Ak = A + model.parents[i] * dd;
        for (int64_t a = 0; a < d; ++a)
            for (int64_t c = 0; c < d; ++c) Ak[a * d + c] += r[a] * r[c] / sj;
    }
    return true;
}

// Given tree_factor, solve for the multipliers and the node accelerations of
//
//     M Q̈ + D Λ Q_e = G,   r_jᵀ (q̈_head − q̈_tail) = −c_j  for every edge j.
//
// With G = F − M g e_d and c_j = |ṙ_ej|² this is Theorem 1: λ of eq. (Lambda) and Q̈ of
// eq. (consensus). With G = 0 it returns λ = J^-1 c, the solve the projection needs.
// lam may be c and acc may be G.
inline void tree_solve(const Model& model, const double* Qe, const double* c, const double* G,
                       int64_t d, double* S, double* lam, double* acc) {
    const int64_t n = model.n, dd = d * d;
    TreeViews v = tree_views(S, n, d);
    const double *A = v.A, *s = v.s;
    double* b = v.b;
    for (int64_t i = 0; i < n * d; ++i)
        acc[i] = G[i];  // acc holds each node's accumulated force until the forward pass
    for (int64_t p = n - 1; p >= 0; --p) {
        const int64_t i = model.order[p];
        for (int64_t a = 0; a < d; ++a) {
            double t = 0.0;
            for (int64_t e = 0; e < d; ++e) t += A[i * dd + a * d + e] * acc[i * d + e];
            b[i * d + a] = t;
        }
        if (i == 0) break;
        const int64_t j = i - 1;
        double rb = 0.0;
        for (int64_t a = 0; a < d; ++a) rb += Qe[j * d + a] * b[i * d + a];
        const double w = (rb + c[j]) / s[j];
        const int64_t k = model.parents[i];
        for (int64_t a = 0; a < d; ++a) acc[k * d + a] += Qe[j * d + a] * w;
    }
    for (int64_t a = 0; a < d; ++a) acc[a] = b[a];
    for (int64_t p = 1; p < n; ++p) {  // root to leaves
        const int64_t i = model.order[p], j = i - 1, k = model.parents[i];
        double t = c[j];
        for (int64_t a = 0; a < d; ++a) t += Qe[j * d + a] * (b[i * d + a] - acc[k * d + a]);
        lam[j] = t / s[j];
        for (int64_t a = 0; a < d; ++a) {
            double Ar = 0.0;
            for (int64_t e = 0; e < d; ++e) Ar += A[i * dd + a * d + e] * Qe[j * d + e];
            acc[i * d + a] = b[i * d + a] - lam[j] * Ar;
        }
    }
}

// Factor J = L_e ⊙ Q_e Q_e^T into J (dense, (ne, ne)) or the solver memory S; false if it is
// singular. Dense Cholesky with the model's L_e for small trees, tree_factor beyond.
// J is the first ne * ne floats of S.
inline bool factor(const Model& model, const double* Qe, int64_t d, double* S) {
    const int64_t ne = model.n - 1;
    if (!dense_solve(model, ne)) return tree_factor(model, Qe, d, S);
    const double* L_e = model.L_e;
    double* J = S;
    for (int64_t j = 0; j < ne; ++j) {
        for (int64_t k = 0; k <= j; ++k) {
            const double w = L_e[j * ne + k];
            if (w != 0.0) {
                double t = 0.0;
                for (int64_t a = 0; a < d; ++a) t += Qe[j * d + a] * Qe[k * d + a];
                J[j * ne + k] = w * t;
            } else {
                J[j * ne + k] = 0.0;
            }
        }
    }
    return cholesky(J, ne);
}

// X <- X - M^-1 D diag(w) Q_e: the node response to internal rod forces w_j r_ej, which push the
// head of rod j by -w_j r_ej and its tail by +w_j r_ej (Γ = D Λ Q_e, eq. (Gamma_thm)). A
// constrained root does not move along its constrained axes (infinite mass there).
inline void subtract_internal(const Model& model, double* X, const double* w, const double* Qe,
                              int64_t d) {
    for (int64_t j = 0; j < model.n - 1; ++j) {
        const int64_t i = j + 1, k = model.parents[i];
        for (int64_t a = 0; a < d; ++a) {
            const double f = w[j] * Qe[j * d + a];
            X[i * d + a] -= model.inv_m[i] * f;
            if (k != 0 || root_moves(model.root, a)) X[k * d + a] += model.inv_m[k] * f;
        }
    }
}

// Given factor, the multipliers and node accelerations of
//
//     M Q̈ + D Λ Q_e = G,   r_jᵀ (q̈_head − q̈_tail) = −c_j  for every edge j,
//
// i.e. J λ = diagV(D^T M^-1 G Q_e^T) + c and Q̈ = M^-1 (G − D Λ Q_e). With G = F − M g e_d and
// c_j = |ṙ_ej|² this is Theorem 1 (eqs. (Lambda) and (consensus)); with G = 0 it is the plain
// solve J λ = c of the projection. lam may be c and acc may be G.
inline void solve(const Model& model, const double* Qe, const double* c, const double* G,
                  int64_t d, double* S, double* lam, double* acc) {
    const int64_t ne = model.n - 1;
    if (!dense_solve(model, ne)) {
        tree_solve(model, Qe, c, G, d, S, lam, acc);
        return;
    }
    const int64_t* parents = model.parents;
    const double* inv_m = model.inv_m;
    for (int64_t j = 0; j < ne; ++j) {
        const int64_t i = j + 1, k = parents[i];
        double b = c[j];
        for (int64_t a = 0; a < d; ++a)
            b += (G[i * d + a] * inv_m[i] - G[k * d + a] * inv_m[k]) * Qe[j * d + a];
        lam[j] = b;
    }
    cho_solve(S, ne, lam);
    for (int64_t i = 0; i < ne + 1; ++i)
        for (int64_t a = 0; a < d; ++a) acc[i * d + a] = G[i * d + a] * inv_m[i];
    subtract_internal(model, acc, lam, Qe, d);
}

// c <- J^-1 c, given factor; Z (n, d) is scratch for the tree solve.
inline void solve_J(const Model& model, const double* Qe, double* c, int64_t d, double* S,
                    double* Z) {
    const int64_t ne = model.n - 1;
    if (!dense_solve(model, ne)) {
        for (int64_t i = 0; i < model.n * d; ++i) Z[i] = 0.0;
        tree_solve(model, Qe, c, Z, d, S, c, Z);
    } else {
        cho_solve(S, ne, c);
    }
}

}  // namespace sar
