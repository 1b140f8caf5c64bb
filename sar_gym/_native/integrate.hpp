// Theorem 1, the force structure of Section IV and the projected RK4 integrator: sar_gym/kernel.py's
// "Theorem 1", "Section IV" and "the integrator" sections, function by function.
#pragma once

#include <cmath>
#include <cstdint>

#include "geometry.hpp"
#include "records.hpp"
#include "solve.hpp"

namespace sar {

// A position projection stops once every |h_j| / l_j^2 is below PROJECTION_TOL (h_j of
// eq. (hol)), and fails (DIVERGED) if after PROJECTION_ITERS Newton steps it is above
// PROJECTION_FAIL.
constexpr double PROJECTION_TOL = 1e-15;
constexpr double PROJECTION_FAIL = 1e-10;
constexpr int PROJECTION_ITERS = 4;

// Floats of scratch memory integrate_one needs for n nodes in d dimensions: O(n).
inline int64_t workspace_size(int64_t n, int64_t d) {
    return (n - 1) * (3 * d + 1) + n * d * 12 + solver_size(n, d);
}

// Views into one flat work array (workspace_size floats), so that the hot loop never allocates;
// the layout of kernel.Scratch.
struct Scratch {
    double *Qe, *Qe_dot, *U, *S, *Z, *lam, *F, *K_Q, *K_Qdot, *Q_stage, *Qdot_stage;
};

inline Scratch scratch(double* work, int64_t n, int64_t d) {
    const int64_t ne = n - 1, nd = n * d;
    Scratch sc;
    sc.Qe = work;
    sc.Qe_dot = sc.Qe + ne * d;
    sc.U = sc.Qe_dot + ne * d;
    sc.S = sc.U + ne * d;
    sc.Z = sc.S + solver_size(n, d);
    sc.lam = sc.Z + nd;
    sc.F = sc.lam + ne;
    sc.K_Q = sc.F + nd;
    sc.K_Qdot = sc.K_Q + 4 * nd;
    sc.Q_stage = sc.K_Qdot + 4 * nd;
    sc.Qdot_stage = sc.Q_stage + nd;
    return sc;
}

// Theorem 1 given Q_e = D^T Q and Q̇_e, by factor and solve:
// λ = J^-1 diagV(D^T M^-1 F Q_e^T + Q̇_e Q̇_e^T) (eq. (Lambda)), and
// Q̈ = -M^-1 L_w Q + M^-1 F - G with L_w Q = Γ = D Λ Q_e (eqs. (consensus), (Gamma_thm)).
// lam doubles as scratch for |ṙ_ej|^2. Returns false if J is singular.
inline bool accelerations_from_edges(const Model& model, const double* Qe, const double* Qe_dot,
                                     const double* F, int64_t d, double* S, double* lam,
                                     double* Qddot) {
    const int64_t n = model.n;
    if (!factor(model, Qe, d, S)) return false;
    for (int64_t j = 0; j < n - 1; ++j) {
        double v = 0.0;
        for (int64_t a = 0; a < d; ++a) v += Qe_dot[j * d + a] * Qe_dot[j * d + a];
        lam[j] = v;
    }
    for (int64_t i = 0; i < n; ++i) {  // Qddot holds F - M g e_d until solve overwrites it
        for (int64_t a = 0; a < d; ++a) Qddot[i * d + a] = F[i * d + a];
        Qddot[i * d + d - 1] -= model.g * model.m[i];
    }
    solve(model, Qe, lam, Qddot, d, S, lam, Qddot);
    return true;
}

// Theorem 1 at one state: λ into lam and Q̈ into Qddot; false if J is singular.
inline bool accelerations_one(const Model& model, const double* Q, const double* Qdot,
                              const double* F, int64_t d, const Scratch& sc, double* lam,
                              double* Qddot) {
    edge_coordinates_one(Q, model.parents, model.n, d, sc.Qe);
    edge_coordinates_one(Qdot, model.parents, model.n, d, sc.Qe_dot);
    return accelerations_from_edges(model, sc.Qe, sc.Qe_dot, F, d, sc.S, lam, Qddot);
}

// -- Section IV: the edge inputs and the force structure ---------------------------------------

// U of Section IV from an EdgeInputs record at stage sample idx (JOINT_TORQUE: the joint
// torques τ_j instead, see joint_forces_one).
//
// LAW: u_j = P_j(-k_c e_c,j - k_v e_v,j + r̈_ej,d), eq. (proposed_future_control);
// PROJECTED: u_j = P_j w_j; TANGENTIAL: u_j = w_j n̂_j with n̂_j = r_ej turned +90° over ℓ_j in
// the plane, and u_j = w_j0 P_j b_j + w_j1 (r_ej/ℓ_j) × b_j on the rod's frame vector b_j in
// space. P_j = I - r_ej r_ej^T / ℓ_j^2 is applied with |r_ej|^2 in place of ℓ_j^2, equal on the
// constraint manifold, so that u_j ⊥ r_ej holds exactly also at RK stages off it (Proposition 1).
inline void edge_inputs_one(const EdgeInputs& inputs, int64_t idx, const double* Qe,
                            const double* Qe_dot, const double* lengths, int64_t ne, int64_t d,
                            double* U) {
    const int64_t mode = inputs.mode, k = inputs.k;
    const double* w = inputs.w;
    if (mode == JOINT_TORQUE && d == 2) {  // the torque τ_j itself (a scalar in the plane)
        for (int64_t j = 0; j < ne; ++j) {
            U[j * 2] = w[j * k];
            U[j * 2 + 1] = 0.0;
        }
        return;
    }
    if (mode != LAW && mode != PROJECTED) {  // tangential, or the torque vector τ_j in space
        if (d == 2) {
            for (int64_t j = 0; j < ne; ++j) {
                const double s = w[j * k] / lengths[j];
                U[j * 2] = -s * Qe[j * 2 + 1];
                U[j * 2 + 1] = s * Qe[j * 2];
            }
            return;
        }
        const double* frame = inputs.frame;
        for (int64_t j = 0; j < ne; ++j) {
            const double r0 = Qe[j * 3], r1 = Qe[j * 3 + 1], r2 = Qe[j * 3 + 2];
            const double b0 = frame[j * 3], b1 = frame[j * 3 + 1], b2 = frame[j * 3 + 2];
            const double c = (r0 * b0 + r1 * b1 + r2 * b2) / (r0 * r0 + r1 * r1 + r2 * r2);
            const double s0 = w[j * k];
            const double s1 = w[j * k + 1] / lengths[j];
            U[j * 3] = s0 * (b0 - c * r0) + s1 * (r1 * b2 - r2 * b1);
            U[j * 3 + 1] = s0 * (b1 - c * r1) + s1 * (r2 * b0 - r0 * b2);
            U[j * 3 + 2] = s0 * (b2 - c * r2) + s1 * (r0 * b1 - r1 * b0);
        }
        return;
    }
    const double* Rd = inputs.Rd + idx * ne * d;
    const double* Rd_dot = inputs.Rd_dot + idx * ne * d;
    const double* Rd_ddot = inputs.Rd_ddot + idx * ne * d;
    for (int64_t j = 0; j < ne; ++j) {
        double* u = U + j * d;
        const double* r = Qe + j * d;
        if (mode == LAW) {
            for (int64_t a = 0; a < d; ++a)
                u[a] = (-inputs.kc[j] * (r[a] - Rd[j * d + a])
                        - inputs.kv[j] * (Qe_dot[j * d + a] - Rd_dot[j * d + a])
                        + Rd_ddot[j * d + a]);
        } else {
            for (int64_t a = 0; a < d; ++a) u[a] = w[j * k + a];
        }
        double rr = 0.0, ra = 0.0;
        for (int64_t a = 0; a < d; ++a) {
            rr += r[a] * r[a];
            ra += r[a] * u[a];
        }
        const double c = ra / rr;
        for (int64_t a = 0; a < d; ++a) u[a] -= c * r[a];
    }
}

// The decentralized follower law, Section IV-B: f_i = f̄_i + m_i g e_d with
// f̄_i = m_i (f̄_k / m_k + u_j) for edge e_j = (v_k, v_i), and f̄_1 = f_l at the leader; walks
// the tree from the root. Equals F = M(1 f_l^T / m_1 + G + H^T U), eq. (proposed_controller).
// model is the controller's. The leader applies f_l, the followers feed forward f_ff:
// F = M(1 f_ffᵀ/m_1 + G + HᵀU) + e_1 (f_l − f_ff)ᵀ. With a constrained root the followers feed
// forward only the free part of f_ff (nothing when pinned, the x part on the rail).
inline void recursive_forces_one(const Model& model, const double* U, const double* f_l,
                                 const double* f_ff, int64_t d, double* F) {
    const int64_t n = model.n;
    for (int64_t a = 0; a < d; ++a) F[a] = root_moves(model.root, a) ? f_ff[a] : 0.0;
    for (int64_t p = 1; p < n; ++p) {
        const int64_t i = model.order[p], k = model.parents[i];
        for (int64_t a = 0; a < d; ++a)
            F[i * d + a] = model.m[i] * (F[k * d + a] * model.inv_m[k] + U[(i - 1) * d + a]);
    }
    for (int64_t a = 0; a < d; ++a) F[a] = f_l[a];
    for (int64_t i = 0; i < n; ++i) F[i * d + d - 1] += model.m[i] * model.g;
}

// A couple of torque τ on the rod r = q_head − q_tail, times sign: the force pair ±f at head and
// tail with f = (τ × r)/|r|², which turns the rod with torque r × f = P_r τ (τ's part ⊥ r: a rod
// of point masses takes no torque about its own axis). In the plane τ is a scalar along +z, so
// f = τ (−r_y, r_x)/|r|²: τ > 0 turns the rod counter-clockwise, from x toward y.
inline void add_couple(const double* tau, const double* r, int64_t head, int64_t tail,
                       double sign, int64_t d, double* F) {
    double rr = 0.0;
    for (int64_t a = 0; a < d; ++a) rr += r[a] * r[a];
    const double s = sign / rr;
    double f[3];
    if (d == 2) {
        f[0] = -s * tau[0] * r[1];
        f[1] = s * tau[0] * r[0];
    } else {
        f[0] = s * (tau[1] * r[2] - tau[2] * r[1]);
        f[1] = s * (tau[2] * r[0] - tau[0] * r[2]);
        f[2] = s * (tau[0] * r[1] - tau[1] * r[0]);
    }
    for (int64_t a = 0; a < d; ++a) {
        F[head * d + a] += f[a];
        F[tail * d + a] -= f[a];
    }
}

// Joint torques as node forces, added into F (issue 22; SARSystem.joint_forces). The motor of rod
// j sits at its tail k = parents[j+1] and its torque τ_j (tau row j: a scalar in the plane, a
// vector in space) acts +τ_j on rod j and −τ_j on the rod upstream: the parent rod (head k); at
// a free root the first rod leaving it, which has no motor of its own (internal torques: the
// total force and, in the plane, the total torque stay zero); at a pinned or railed root the
// ground, as a motor fixed to the base (MuJoCo's hinge motors), so nothing acts in the tree.
inline void joint_forces_one(const Model& model, const double* Qe, const double* tau, int64_t d,
                             double* F) {
    const int64_t ne = model.n - 1;
    int64_t first = -1;  // the first rod leaving the root
    for (int64_t j = 0; j < ne && first < 0; ++j)
        if (model.parents[j + 1] == 0) first = j;
    for (int64_t j = 0; j < ne; ++j) {
        const double* t = tau + j * d;
        bool zero = true;
        for (int64_t a = 0; a < d; ++a) zero = zero && t[a] == 0.0;
        // no motor, or no torque: F stays bitwise as it was; a free root's first rod has no
        // motor whatever its row holds (nothing upstream could take the reaction)
        if (zero || (j == first && model.root == ROOT_FREE)) continue;
        const int64_t i = j + 1, k = model.parents[i];
        add_couple(t, Qe + j * d, i, k, 1.0, d, F);
        if (k != 0) {
            add_couple(t, Qe + (k - 1) * d, k, model.parents[k], -1.0, d, F);
        } else if (model.root == ROOT_FREE && j != first) {
            add_couple(t, Qe + first * d, first + 1, 0, -1.0, d, F);
        }
    }
}

// F at stage sample idx: the edge inputs, then the force structure (zero if PASSIVE; the
// leader's f_l and the joint torques' couples, nothing else, if JOINT_TORQUE), plus the pushes
// exo.push.
inline void forces_one(const Model& ctrl, const EdgeInputs& inputs, int64_t idx,
                       const Exogenous& exo, const double* Qe, const double* Qe_dot, int64_t d,
                       double* U, double* F) {
    const int64_t n = ctrl.n;
    if (inputs.mode == PASSIVE) {
        for (int64_t i = 0; i < n * d; ++i) F[i] = 0.0;
    } else if (inputs.mode == JOINT_TORQUE) {
        for (int64_t i = 0; i < n * d; ++i) F[i] = 0.0;
        for (int64_t a = 0; a < d; ++a) F[a] = exo.f_l[idx * d + a];
        edge_inputs_one(inputs, idx, Qe, Qe_dot, ctrl.lengths, n - 1, d, U);
        joint_forces_one(ctrl, Qe, U, d, F);
    } else {
        edge_inputs_one(inputs, idx, Qe, Qe_dot, ctrl.lengths, n - 1, d, U);
        recursive_forces_one(ctrl, U, exo.f_l + idx * d, exo.f_ff + idx * d, d, F);
    }
    for (int64_t i = 0; i < n * d; ++i)
        if (exo.push[i] != 0.0) F[i] += exo.push[i];  // no push leaves F bitwise as it was
}

// -- the integrator -----------------------------------------------------------------------------

// Mass-weighted projection onto the position and velocity constraints; returns a status.
//
// Positions: Newton on h_j(Q) = 0 (eq. (hol)) along internal constraint forces,
// Q <- Q - M^-1 D diag(mu) Q_e with J mu = diagV(Q_e Q_e^T - l^2)/2. Velocities: the constraint
// of eq. (vel_const) is linear, so one solve J nu = diagV(Q_e Q̇_e^T) is exact. Both corrections
// are internal forces, so the centre of mass and the total momentum are unchanged.
inline int64_t project_one(const Model& model, double* Q, double* Qdot, int64_t d,
                           const Scratch& sc) {
    const int64_t n = model.n, ne = n - 1;
    const double* lengths = model.lengths;
    double* mu = sc.lam;
    for (int it = 0; it <= PROJECTION_ITERS; ++it) {
        edge_coordinates_one(Q, model.parents, n, d, sc.Qe);
        double worst = 0.0;
        for (int64_t j = 0; j < ne; ++j) {
            double rr = 0.0;
            for (int64_t a = 0; a < d; ++a) rr += sc.Qe[j * d + a] * sc.Qe[j * d + a];
            const double c = 0.5 * (rr - lengths[j] * lengths[j]);
            mu[j] = c;
            worst = pymax(worst, std::fabs(c) / (lengths[j] * lengths[j]));
        }
        if (!(worst < 1.0)) return DIVERGED;  // NaN, or a rod ~70% off its length
        if (it > 0 && worst < PROJECTION_TOL) break;
        if (it == PROJECTION_ITERS) {
            if (worst > PROJECTION_FAIL) return DIVERGED;
            break;
        }
        if (!factor(model, sc.Qe, d, sc.S)) return SINGULAR;
        solve_J(model, sc.Qe, mu, d, sc.S, sc.Z);
        subtract_internal(model, Q, mu, sc.Qe, d);
    }
    edge_coordinates_one(Q, model.parents, n, d, sc.Qe);
    edge_coordinates_one(Qdot, model.parents, n, d, sc.Qe_dot);
    for (int64_t j = 0; j < ne; ++j) {  // mu now holds nu, the velocity multipliers
        double r_rdot = 0.0;
        for (int64_t a = 0; a < d; ++a) r_rdot += sc.Qe[j * d + a] * sc.Qe_dot[j * d + a];
        mu[j] = r_rdot;
    }
    // J nu = diagV(Q_e Q̇_e^T), J from the last Newton step (O(|h|) away from J(Q), itself O(h^5))
    solve_J(model, sc.Qe, mu, d, sc.S, sc.Z);
    subtract_internal(model, Qdot, mu, sc.Qe, d);
    return OK;
}

// Angular momentum about the centre of mass, L_c = Σ_i m_i (q_i - c) × (q̇_i - ċ), in the plane;
// the polar moment of inertia about c into *inertia, and c into com (2 floats).
inline double planar_momentum(const Model& model, const double* Q, const double* Qdot,
                              double* com, double* inertia) {
    const int64_t n = model.n;
    double mass = 0.0, cx = 0.0, cy = 0.0, vx = 0.0, vy = 0.0;
    for (int64_t i = 0; i < n; ++i) {
        mass += model.m[i];
        cx += model.m[i] * Q[2 * i];
        cy += model.m[i] * Q[2 * i + 1];
        vx += model.m[i] * Qdot[2 * i];
        vy += model.m[i] * Qdot[2 * i + 1];
    }
    cx /= mass, cy /= mass, vx /= mass, vy /= mass;
    double L = 0.0, I = 0.0;
    for (int64_t i = 0; i < n; ++i) {
        const double x = Q[2 * i] - cx, y = Q[2 * i + 1] - cy;
        L += model.m[i] * (x * (Qdot[2 * i + 1] - vy) - y * (Qdot[2 * i] - vx));
        I += model.m[i] * (x * x + y * y);
    }
    com[0] = cx, com[1] = cy;
    *inertia = I;
    return L;
}

// True if, over this call, every force on a planar free tree is internal or uniform gravity: joint
// torques or none (their couples cancel in pairs), no leader force, no push. Then L_c is an
// invariant of the motion, and momentum_projection may restore it.
inline bool conserves_planar_momentum(const Model& plant, const EdgeInputs& inputs,
                                      const Exogenous& exo, int64_t d, int64_t n_steps) {
    if (d != 2 || plant.root != ROOT_FREE) return false;
    if (inputs.mode != JOINT_TORQUE && inputs.mode != PASSIVE) return false;
    for (int64_t i = 0; i < plant.n * d; ++i)
        if (exo.push[i] != 0.0) return false;
    if (inputs.mode == JOINT_TORQUE)
        for (int64_t i = 0; i < (2 * n_steps + 1) * d; ++i)
            if (exo.f_l[i] != 0.0) return false;
    return true;
}

// Restore the angular momentum L0 about the centre of mass after a step (a projection onto an
// invariant, Hairer, Lubich & Wanner, Geometric Numerical Integration, IV.4): RK4 keeps the
// linear momentum exactly but the angular one, quadratic, only to O(h^4), and the position
// projection moves Q without Q̇. The smallest correction in the kinetic-energy metric is a rigid
// rotation about c, q̇_i += ω J (q_i - c) with I ω = L0 - L_c: it keeps every velocity
// constraint r_ej · ṙ_ej = 0 and the linear momentum exactly.
inline void momentum_projection(const Model& model, const double* Q, double* Qdot, double L0) {
    double com[2], inertia;
    const double L = planar_momentum(model, Q, Qdot, com, &inertia);
    if (!(inertia > 0.0)) return;
    const double omega = (L0 - L) / inertia;
    for (int64_t i = 0; i < model.n; ++i) {
        Qdot[2 * i] -= omega * (Q[2 * i + 1] - com[1]);
        Qdot[2 * i + 1] += omega * (Q[2 * i] - com[0]);
    }
}

// The right-hand side at stage sample idx: the force law (the controller's model), then
// Theorem 1 (the plant's).
inline bool rhs(const Model& plant, const Model& ctrl, const EdgeInputs& inputs,
                const Exogenous& exo, int64_t idx, const double* Q, const double* Qdot, int64_t d,
                const Scratch& sc, double* Qddot) {
    edge_coordinates_one(Q, plant.parents, plant.n, d, sc.Qe);
    edge_coordinates_one(Qdot, plant.parents, plant.n, d, sc.Qe_dot);
    forces_one(ctrl, inputs, idx, exo, sc.Qe, sc.Qe_dot, d, sc.U, sc.F);
    return accelerations_from_edges(plant, sc.Qe, sc.Qe_dot, sc.F, d, sc.S, sc.lam, Qddot);
}

// Advance one system n_steps RK4 steps of size h, projecting after each step (kernel.py's integrate_one),
// and, where the angular momentum is an invariant (conserves_planar_momentum), restoring it.
//
// plant moves; ctrl is the model the force structure compensates. Exogenous inputs are sampled
// at the RK4 stage times: index 2k is t_k, 2k+1 is t_k + h/2. Every record_every steps (and at the
// end) the state, F and λ are written to the next row of the trace. On failure the state is left
// at the last good step and the status code is returned. work: workspace_size floats.
inline int64_t integrate_one(const Model& plant, const Model& ctrl, const EdgeInputs& inputs,
                             const Exogenous& exo, double* Q, double* Qdot, int64_t d, double h,
                             int64_t n_steps, int64_t record_every, const Trace& trace,
                             double* work) {
    const int64_t n = plant.n, nd = n * d, ne = n - 1;
    const Scratch sc = scratch(work, n, d);
    double *K_Q = sc.K_Q, *K_Qdot = sc.K_Qdot, *Qs = sc.Q_stage, *Qdots = sc.Qdot_stage;
    const bool keep_L = conserves_planar_momentum(plant, inputs, exo, d, n_steps);
    double com[2], inertia;
    const double L0 = keep_L ? planar_momentum(plant, Q, Qdot, com, &inertia) : 0.0;
    int64_t r = 0;
    for (int64_t step = 0; step <= n_steps; ++step) {
        const int64_t idx = 2 * step;
        if (!rhs(plant, ctrl, inputs, exo, idx, Q, Qdot, d, sc, K_Qdot))
            return all_finite(sc.F, nd) ? SINGULAR : NONFINITE;
        if (step % record_every == 0 || step == n_steps) {
            if (!(all_finite(sc.F, nd) && all_finite(sc.lam, ne))) return NONFINITE;
            if (r < trace.rows) {
                copy_into(trace.Q + r * nd, Q, nd);
                copy_into(trace.Qdot + r * nd, Qdot, nd);
                copy_into(trace.F + r * nd, sc.F, nd);
                copy_into(trace.lam + r * ne, sc.lam, ne);
            }
            ++r;
        }
        if (step == n_steps) break;
        copy_into(K_Q, Qdot, nd);
        for (int stage = 1; stage < 4; ++stage) {
            const double c = stage < 3 ? 0.5 * h : h;
            const double* kq = K_Q + (stage - 1) * nd;
            const double* kv = K_Qdot + (stage - 1) * nd;
            for (int64_t i = 0; i < nd; ++i) {
                Qs[i] = Q[i] + c * kq[i];
                Qdots[i] = Qdot[i] + c * kv[i];
            }
            copy_into(K_Q + stage * nd, Qdots, nd);
            const int64_t sidx = stage < 3 ? idx + 1 : idx + 2;
            if (!rhs(plant, ctrl, inputs, exo, sidx, Qs, Qdots, d, sc, K_Qdot + stage * nd)) {
                const bool finite =
                    all_finite(sc.F, nd) && all_finite(Qs, nd) && all_finite(Qdots, nd);
                return finite ? SINGULAR : NONFINITE;
            }
        }
        const double h6 = h / 6.0;
        for (int64_t i = 0; i < nd; ++i) {
            Qs[i] = Q[i] + h6 * (K_Q[i] + 2.0 * K_Q[nd + i] + 2.0 * K_Q[2 * nd + i]
                                 + K_Q[3 * nd + i]);
            Qdots[i] = Qdot[i] + h6 * (K_Qdot[i] + 2.0 * K_Qdot[nd + i]
                                       + 2.0 * K_Qdot[2 * nd + i] + K_Qdot[3 * nd + i]);
        }
        if (!(all_finite(Qs, nd) && all_finite(Qdots, nd))) return NONFINITE;
        const int64_t code = project_one(plant, Qs, Qdots, d, sc);
        if (code != OK) return code;
        if (keep_L) momentum_projection(plant, Qs, Qdots, L0);
        if (!(all_finite(Qs, nd) && all_finite(Qdots, nd))) return NONFINITE;
        copy_into(Q, Qs, nd);
        copy_into(Qdot, Qdots, nd);
        if (exo.contacts) scan_into(*exo.contacts, Q, ne, d);  // the clearance stage
    }
    return OK;
}

// integrate_one in D dimensions, every call inlined into it (flatten) so that the compiler sees
// d as the constant D in every loop of the kernel and unrolls them: the planar and the spatial
// kernels are compiled separately from the one source, as numba compiled one per array type.
// With N > 0 the node count is the constant N as well (the caller checks plant.n == ctrl.n == N):
// the models are copied with n = N, so every loop over nodes, rods and the dense Cholesky has a
// constant trip count and is unrolled. The operations and their order are those of
// integrate_one, so the results are the same to the last bit; only the loop overhead goes.
template <int64_t D, int64_t N = 0>
#if defined(__GNUC__)
__attribute__((flatten))
#endif
int64_t integrate_in(const Model& plant, const Model& ctrl, const EdgeInputs& inputs,
                     const Exogenous& exo, double* Q, double* Qdot, double h, int64_t n_steps,
                     int64_t record_every, const Trace& trace, double* work) {
    if constexpr (N > 0) {
        Model p = plant, c = ctrl;
        p.n = N;
        c.n = N;
        return integrate_one(p, c, inputs, exo, Q, Qdot, D, h, n_steps, record_every, trace,
                             work);
    } else {
        return integrate_one(plant, ctrl, inputs, exo, Q, Qdot, D, h, n_steps, record_every,
                             trace, work);
    }
}

using Integrator = int64_t (*)(const Model&, const Model&, const EdgeInputs&, const Exogenous&,
                               double*, double*, double, int64_t, int64_t, const Trace&,
                               double*);

// The integrate_in for d dimensions and n nodes: one compiled for that n where the registered
// envs use it (TwoLink's 3 nodes, FiveLink's 6 in the plane and in space), else the general one.
inline Integrator integrator(int64_t d, int64_t n_plant, int64_t n_ctrl) {
    const int64_t n = n_plant == n_ctrl ? n_plant : 0;
    if (d == 2) {
        if (n == 3) return &integrate_in<2, 3>;
        if (n == 6) return &integrate_in<2, 6>;
        return &integrate_in<2>;
    }
    if (n == 6) return &integrate_in<3, 6>;
    return &integrate_in<3>;
}

}  // namespace sar
