// The env's step as named stages over B systems: sar_gym/envs/step.py's stages, function by
// function, composed by step_batch and place. Runs without the GIL (bindings.cpp releases it), so
// threads can step disjoint ranges of one batch at once.
#pragma once

#include <cmath>
#include <cstdint>

#include <limits>

#include "geometry.hpp"
#include "integrate.hpp"
#include "records.hpp"
#include "trajectories.hpp"

namespace sar {

// Shared with sar_gym/envs/spec.py and sar_gym/conditions.py (checked at import by step.py).
constexpr int64_t DIRECTION = 0, RATE = 1, DESIRED_DIRECTION = 2, DESIRED_RATE = 3,
                  DESIRED_ACCELERATION = 4, N_FIELDS = 5;
constexpr int64_t REWARD = 0, TRACKING = 1, VELOCITY = 2, EFFORT = 3, MSE = 4, RESIDUAL = 5,
                  PEAK_OMEGA = 6, SATURATION = 7, N_STAT = 8;
constexpr int64_t ANGULAR_SPEED = 4, COLLISION = 5;
// The collisions modes (sar_gym.geometry.COLLISION_MODES) and the columns of Outputs.safety.
constexpr int64_t COLLISIONS_OFF = 0, COLLISIONS_COST = 1, COLLISIONS_TERMINATE = 2;
constexpr int64_t MIN_CLEARANCE = 0, COST = 1, CONTACTS = 2, N_SAFETY = 3;
constexpr int64_t FF_EXACT = 0, FF_NONE = 1, FF_DELAYED = 2;

// A Model with a leading system axis on its tree, masses, lengths and L_e (batch.py's _batched).
struct BatchModel {
    const int64_t *parents, *order;
    const double *m, *inv_m, *lengths, *L_e;
    double g;
    int64_t dim, root, n;
    bool has_L_e;  // L_e is (B, ne, ne), not (B, 0, 0)

    // System b's Model (step.model_row).
    Model row(int64_t b) const {
        const int64_t ne = n - 1;
        return Model{parents + b * n, order + b * n, m + b * n, inv_m + b * n,
                     lengths + b * ne, g, dim, has_L_e ? L_e + b * ne * ne : nullptr, root, n};
    }
};

// step.StepParams
struct StepParams {
    double dt, h;
    int64_t substeps;
    double u_max, omega_max, w_tracking, w_velocity, w_effort;
    bool sampled_force;
    int64_t feedforward;
    double a_max;
    bool frame;
    int64_t collisions;  // COLLISIONS_OFF, _COST or _TERMINATE
};

// The batch's records (step.Shape, LeaderForces, State, Outputs, Buffers), as pointers to their
// (B, ...) arrays; sizes: B systems, n nodes, ne rods, d dimensions, k inputs per rod.
struct StepRecords {
    BatchModel plant, ctrl;
    StepParams params;
    // Shape
    const double *phi0, *amplitude, *omega, *phase, *chi0, *chi_amplitude, *chi_phase;
    // LeaderForces: amplitude (B, K, d), omega, phase (B, K), offset (B, d), samples and
    // ff_samples (B, S, d), push (B, n, d)
    const double *f_amplitude, *f_omega, *f_phase, *f_offset;
    double *samples, *ff_samples, *push;
    int64_t K, S;
    // State
    double *Q, *Qdot, *t;
    int64_t* status;
    double* frame;
    // Outputs
    float* obs;
    int64_t obs_size;
    double *stat, *edge_error, *leader_force, *Rd3, *rod_terms;
    // Buffers: actions (B, ne, k), the batched EdgeInputs, the Trace (B, 2, ...), work (B, W)
    double* actions;
    int64_t mode;
    double *w, *in_frame;
    const double *kc, *kv, *Rd, *Rd_dot, *Rd_ddot;
    int64_t rd_samples;
    double *tr_Q, *tr_Qdot, *tr_F, *tr_lam, *work;
    int64_t work_size;
    // Contacts (when params.collisions is on): the geometry, safety (B, N_SAFETY), rod_cost
    // (B, ne) and the broad phase's scratch order (B, ne + 2), box (B, 2 ne d)
    Geometry geo;
    double *safety, *rod_cost, *box;
    int64_t* order;
    int64_t B, n, ne, d, k;
};

// -- the stages ---------------------------------------------------------------------------------

// r_ej / |r_ej| of a rod in space, into u[3].
inline void unit_edge(const double* Q, const int64_t* parents, int64_t j, double* u) {
    const int64_t i = j + 1, k = parents[i];
    const double x = Q[i * 3] - Q[k * 3], y = Q[i * 3 + 1] - Q[k * 3 + 1],
                 z = Q[i * 3 + 2] - Q[k * 3 + 2];
    const double inv = 1.0 / std::sqrt(x * x + y * y + z * z);
    u[0] = x * inv;
    u[1] = y * inv;
    u[2] = z * inv;
}

// A first frame vector b_j ⊥ the unit vector r: the out-of-plane axis y made orthogonal to r
// (x when r is within ~25° of ±y), normalised, into frame[j]. In the x-z plane this is y itself,
// so that r̂ × b_j is the plane's tangent n̂_j of the planar tangential input.
inline void seed_frame(double r0, double r1, double r2, double* frame, int64_t j) {
    double x, y, z;
    if (std::fabs(r1) < 0.9) {
        x = -r1 * r0, y = 1.0 - r1 * r1, z = -r1 * r2;
    } else {
        x = 1.0 - r0 * r0, y = -r0 * r1, z = -r0 * r2;
    }
    const double inv = 1.0 / std::sqrt(x * x + y * y + z * z);
    frame[j * 3] = x * inv;
    frame[j * 3 + 1] = y * inv;
    frame[j * 3 + 2] = z * inv;
}

// Every rod's frame vector b_j from its direction alone (seed_frame): at the start of an
// episode, or wherever a state is placed.
inline void init_frame(const double* Q, const int64_t* parents, int64_t ne, double* frame) {
    double u[3];
    for (int64_t j = 0; j < ne; ++j) {
        unit_edge(Q, parents, j, u);
        seed_frame(u[0], u[1], u[2], frame, j);
    }
}

// Carry each rod's frame vector b_j from its direction u at the start of the step to its
// direction v now by the smallest rotation between them (Rodrigues, about u × v), then
// re-orthonormalise it against v. A frame that is a function of the direction alone must be
// singular somewhere on the sphere (the hairy-ball theorem); the transported one is nowhere
// singular and turns only as the rod does.
inline void transport_frame(const double* Q_old, const double* Q, const int64_t* parents,
                            int64_t ne, double* frame) {
    double u[3], v[3];
    for (int64_t j = 0; j < ne; ++j) {
        unit_edge(Q_old, parents, j, u);
        unit_edge(Q, parents, j, v);
        const double c = u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
        if (!(c > -0.9)) {  // no rod turns ~150° in one step; re-seed rather than divide by ~0
            seed_frame(v[0], v[1], v[2], frame, j);
            continue;
        }
        const double w0 = u[1] * v[2] - u[2] * v[1], w1 = u[2] * v[0] - u[0] * v[2],
                     w2 = u[0] * v[1] - u[1] * v[0];
        const double b0 = frame[j * 3], b1 = frame[j * 3 + 1], b2 = frame[j * 3 + 2];
        const double c0 = w1 * b2 - w2 * b1, c1 = w2 * b0 - w0 * b2,
                     c2 = w0 * b1 - w1 * b0;  // w × b
        const double s = 1.0 / (1.0 + c);      // R b = b + w × b + w × (w × b) / (1 + c)
        double x0 = b0 + c0 + (w1 * c2 - w2 * c1) * s;
        double x1 = b1 + c1 + (w2 * c0 - w0 * c2) * s;
        double x2 = b2 + c2 + (w0 * c1 - w1 * c0) * s;
        const double p = x0 * v[0] + x1 * v[1] + x2 * v[2];
        x0 = x0 - p * v[0], x1 = x1 - p * v[1], x2 = x2 - p * v[2];
        const double inv = 1.0 / std::sqrt(x0 * x0 + x1 * x1 + x2 * x2);
        frame[j * 3] = x0 * inv;
        frame[j * 3 + 1] = x1 * inv;
        frame[j * 3 + 2] = x2 * inv;
    }
}

// w_j = u_max · clip(a_j, -a_max, a_max) (the kernel applies it as u_j = w_j n̂_j, on the rod's
// frame in space, or P_j w_j); ‖a_j‖² into rod_terms[j, 2]; returns Σ‖a_j‖² of the clipped
// action and the number of clipped entries in *clipped.
inline double edge_inputs_from_action(const StepParams& params, const double* action, int64_t ne,
                                      int64_t k, double* w, double* rod_terms, int64_t* clipped) {
    double effort = 0.0;
    int64_t n_clipped = 0;
    const double a_max = params.a_max;
    for (int64_t j = 0; j < ne; ++j) {
        for (int64_t c = 0; c < k; ++c) {
            double a = action[j * k + c];
            if (a < -a_max || a > a_max) {
                ++n_clipped;
                a = pymin(pymax(a, -a_max), a_max);
            }
            effort += a * a;
            w[j * k + c] = params.u_max * a;
        }
    }
    for (int64_t j = 0; j < ne; ++j) {  // a loop of its own, as in step.py
        double rod = 0.0;
        for (int64_t c = 0; c < k; ++c) {
            const double a = pymin(pymax(action[j * k + c], -a_max), a_max);
            rod += a * a;
        }
        rod_terms[j * 3 + 2] = rod;
    }
    *clipped = n_clipped;
    return effort;
}

// f_l(t) of system b from its sinusoids, into out (d,).
inline void leader_force_at(const StepRecords& R, int64_t b, double t, double* out) {
    sinusoids_at(t, R.f_amplitude + b * R.K * R.d, R.K, R.f_omega + b * R.K, R.f_phase + b * R.K,
                 R.f_offset + b * R.d, R.d, out);
}

// f_l at the RK4 stage times t + k h/2, k = 0 .. 2 substeps, into f_l (S, d).
inline void leader_force_samples(const StepRecords& R, int64_t b, double t, double* f_l) {
    for (int64_t k = 0; k < R.S; ++k) leader_force_at(R, b, t + 0.5 * R.params.h * k, f_l + k * R.d);
}

// The f̄_1 the followers feed forward at the stage times (see sar_gym.conditions): f_l itself
// (FF_EXACT), zeros (FF_NONE), or f_l(max(s − dt, 0)) at each stage time s (FF_DELAYED; the
// Python side fills it for a sampled force).
inline const double* feedforward_samples(const StepRecords& R, int64_t b, double t) {
    const StepParams& params = R.params;
    if (params.feedforward == FF_EXACT) return R.samples + b * R.S * R.d;
    double* ff = R.ff_samples + b * R.S * R.d;
    if (params.feedforward == FF_NONE) {
        for (int64_t i = 0; i < R.S * R.d; ++i) ff[i] = 0.0;
    } else if (params.feedforward == FF_DELAYED && !params.sampled_force) {
        for (int64_t k = 0; k < R.S; ++k)
            leader_force_at(R, b, pymax(t + 0.5 * params.h * k - params.dt, 0.0), ff + k * R.d);
    }
    return ff;
}

// One control period: n_steps projected RK4 steps of the kernel (0: only evaluate F and λ at the
// current state).
inline int64_t transition(const Model& plant, const Model& ctrl, const EdgeInputs& inputs,
                          const Exogenous& exo, double* Q, double* Qdot, int64_t d, double h,
                          int64_t n_steps, const Trace& trace, double* work) {
    const int64_t every = n_steps > 1 ? n_steps : 1;
    return integrator(d, plant.n, ctrl.n)(plant, ctrl, inputs, exo, Q, Qdot, h, n_steps, every,
                                           trace, work);
}

// System b's Q_e,d(t), Q̇_e,d(t), Q̈_e,d(t) into Rd3 (3, ne, d), with exact derivatives.
inline void desired(const StepRecords& R, int64_t b, const double* lengths, double t,
                    double* Rd3) {
    const int64_t ne = R.ne, o = b * ne;
    shape_at(t, lengths, ne, R.d, R.phi0 + o, R.amplitude + o, R.omega[b], R.phase + o,
             R.chi0 + o, R.chi_amplitude + o, R.chi_phase + o, Rd3, Rd3 + ne * R.d,
             Rd3 + 2 * ne * R.d);
}

// Per rod j: r_ej/ℓ_j, ṙ_ej/ℓ_j, r_ej,d/ℓ_j, ṙ_ej,d/ℓ_j, r̈_ej,d/ℓ_j (the inputs of
// eq. (proposed_future_control)), clipped to the observation bounds; then the rod's frame vector
// b_j when the action is on it (params.frame); then, when the row has room for the tree's fields
// (spec.TREE_FIELDS), the upstream rod's number and ℓ_j/u_max.
inline void observation(const Model& model, const StepParams& params, const double* Q,
                        const double* Qdot, const double* Rd3, const double* frame, int64_t d,
                        int64_t obs_size, float* obs) {
    const int64_t ne = model.n - 1;
    const int64_t per_rod = obs_size / ne;
    const int64_t base = N_FIELDS * d + (params.frame ? d : 0);
    const bool tree = per_rod > base;
    const double omega_max = params.omega_max, w2 = omega_max * omega_max;
    const double *R0 = Rd3, *R1 = Rd3 + ne * d, *R2 = Rd3 + 2 * ne * d;
    for (int64_t j = 0; j < ne; ++j) {
        const int64_t i = j + 1, k = model.parents[i];
        const double inv = 1.0 / model.lengths[j];
        float* o = obs + per_rod * j;
        for (int64_t a = 0; a < d; ++a) {
            o[DIRECTION * d + a] =
                static_cast<float>(pymin(pymax((Q[i * d + a] - Q[k * d + a]) * inv, -1.0), 1.0));
            o[RATE * d + a] = static_cast<float>(pymin(
                pymax((Qdot[i * d + a] - Qdot[k * d + a]) * inv, -omega_max), omega_max));
            o[DESIRED_DIRECTION * d + a] =
                static_cast<float>(pymin(pymax(R0[j * d + a] * inv, -1.0), 1.0));
            o[DESIRED_RATE * d + a] =
                static_cast<float>(pymin(pymax(R1[j * d + a] * inv, -omega_max), omega_max));
            o[DESIRED_ACCELERATION * d + a] =
                static_cast<float>(pymin(pymax(R2[j * d + a] * inv, -w2), w2));
        }
        if (params.frame)
            for (int64_t a = 0; a < d; ++a)
                o[N_FIELDS * d + a] = static_cast<float>(frame[j * d + a]);
        if (tree) {
            o[base] = static_cast<float>(k);
            o[base + 1] = static_cast<float>(model.lengths[j] / params.u_max);
        }
    }
}

inline double sq(double x) { return x * x; }

// The reward's error terms Σ‖e_c,j‖²/ℓ_j² and Σ‖e_v,j‖²/ℓ_j², the mean squared edge error, the
// rod-length residual max_j |‖r_ej‖ − ℓ_j| and the fastest link's rate, into stat;
// ‖r_ej − r_ej,d‖ into edge_error; each rod's two error terms into rod_terms[j, :2].
inline void measurements(const Model& model, const double* Q, const double* Qdot,
                         const double* Rd3, int64_t d, double* stat, double* edge_error,
                         double* rod_terms) {
    const int64_t ne = model.n - 1;
    const double *R0 = Rd3, *R1 = Rd3 + ne * d;
    double track = 0.0, vel = 0.0, sq_err = 0.0, worst = 0.0, fastest = 0.0;
    for (int64_t j = 0; j < ne; ++j) {
        const int64_t i = j + 1, k = model.parents[i];
        const double inv = 1.0 / model.lengths[j];
        double rr = 0.0, ee = 0.0, vv = 0.0;
        for (int64_t a = 0; a < d; ++a) {
            const double r = Q[i * d + a] - Q[k * d + a];
            const double v = Qdot[i * d + a] - Qdot[k * d + a];
            rr += r * r;
            ee += sq(r - R0[j * d + a]);
            vv += v * v;
            track += sq(r * inv - R0[j * d + a] * inv);
            vel += sq(v * inv - R1[j * d + a] * inv);
        }
        edge_error[j] = std::sqrt(ee);
        sq_err += ee;
        worst = pymax(worst, std::fabs(std::sqrt(rr) - model.lengths[j]));
        fastest = pymax(fastest, std::sqrt(vv) * inv);
    }
    stat[TRACKING] = track;
    stat[VELOCITY] = vel;
    for (int64_t j = 0; j < ne; ++j) {  // each rod's share, in a loop of its own as in step.py
        const int64_t i = j + 1, k = model.parents[i];
        const double inv = 1.0 / model.lengths[j];
        double tj = 0.0, vj = 0.0;
        for (int64_t a = 0; a < d; ++a) {
            tj += sq((Q[i * d + a] - Q[k * d + a]) * inv - R0[j * d + a] * inv);
            vj += sq((Qdot[i * d + a] - Qdot[k * d + a]) * inv - R1[j * d + a] * inv);
        }
        rod_terms[j * 3] = tj;
        rod_terms[j * 3 + 1] = vj;
    }
    stat[MSE] = sq_err / ne;
    stat[RESIDUAL] = worst;
    stat[PEAK_OMEGA] = fastest;
}

// r = −(w_c tracking + w_v velocity + w_u effort) / (n−1), into stat[REWARD].
inline void reward(const StepParams& params, int64_t n_edges, double* stat) {
    stat[REWARD] = -(params.w_tracking * stat[TRACKING] + params.w_velocity * stat[VELOCITY]
                     + params.w_effort * stat[EFFORT]) / n_edges;
}

// The step's status: the kernel's failure code, else ANGULAR_SPEED if a link spun faster than
// omega_max, else COLLISION if collisions terminate and one happened in the period, else OK.
inline int64_t terminal(const StepParams& params, int64_t status, const double* stat,
                        const double* safety) {
    if (status == OK && !(stat[PEAK_OMEGA] <= params.omega_max)) return ANGULAR_SPEED;
    if (status == OK && params.collisions == COLLISIONS_TERMINATE && safety[COST] > 0.0)
        return COLLISION;
    return status;
}

// System b's record of the coming period's contacts: the smallest clearance starts at +inf and
// every rod's flag at 0 (the scan after each substep lowers and raises them).
inline PeriodContacts period_contacts(const StepRecords& R, int64_t b, const int64_t* parents,
                                      int64_t* contacts) {
    double* safety = R.safety + b * N_SAFETY;
    double* rod_hit = R.rod_cost + b * R.ne;
    safety[MIN_CLEARANCE] = std::numeric_limits<double>::infinity();
    for (int64_t j = 0; j < R.ne; ++j) rod_hit[j] = 0.0;
    *contacts = 0;
    return PeriodContacts{R.geo, parents, safety + MIN_CLEARANCE, contacts, rod_hit,
                          R.order + b * (R.ne + 2), R.box + b * 2 * R.ne * R.d};
}

// cost: 1.0 if a clearance was negative at a substep of the period, else 0.0; the contacts at
// its end (the last state scanned).
inline void period_cost(const StepRecords& R, int64_t b, int64_t contacts) {
    double* safety = R.safety + b * N_SAFETY;
    safety[COST] = safety[MIN_CLEARANCE] < 0.0 ? 1.0 : 0.0;
    safety[CONTACTS] = static_cast<double>(contacts);
}

// Desired shape, observation, measurements and f_l at system b's current time.
inline void report(const StepRecords& R, const Model& plant, int64_t b) {
    const int64_t nd = R.n * R.d, ne = R.ne, d = R.d;
    const double t = R.t[b];
    double* Rd3 = R.Rd3 + b * 3 * ne * d;
    desired(R, b, plant.lengths, t, Rd3);
    observation(plant, R.params, R.Q + b * nd, R.Qdot + b * nd, Rd3, R.frame + b * ne * d, d,
                R.obs_size, R.obs + b * R.obs_size);
    measurements(plant, R.Q + b * nd, R.Qdot + b * nd, Rd3, d, R.stat + b * N_STAT,
                 R.edge_error + b * ne, R.rod_terms + b * ne * 3);
    if (!R.params.sampled_force) leader_force_at(R, b, t, R.leader_force + b * d);
}

inline Trace trace_row(const StepRecords& R, int64_t b) {
    const int64_t nd = R.n * R.d;
    return Trace{R.tr_Q + b * 2 * nd, R.tr_Qdot + b * 2 * nd, R.tr_F + b * 2 * nd,
                 R.tr_lam + b * 2 * R.ne, 2};
}

// -- the composed step --------------------------------------------------------------------------

// Advance systems lo <= b < hi one control period under the actions (B, ne, k); returns false,
// changing nothing, if any of their actions is not finite (step.step_batch).
inline bool step_batch(const StepRecords& R, int64_t lo, int64_t hi) {
    const int64_t ne = R.ne, k = R.k, d = R.d, nd = R.n * d, sd = R.S * d;
    for (int64_t b = lo; b < hi; ++b)
        if (!all_finite(R.actions + b * ne * k, ne * k)) return false;
    const int64_t rd = R.rd_samples * ne * d;
    for (int64_t b = lo; b < hi; ++b) {
        // in space the tangential inputs act on the rods' frames, b_j
        const EdgeInputs inputs{R.mode, R.w + b * ne * k, k, R.kc + b * ne, R.kv + b * ne,
                                R.Rd + b * rd, R.Rd_dot + b * rd, R.Rd_ddot + b * rd,
                                R.frame + b * ne * d};
        double* rod_terms = R.rod_terms + b * ne * 3;
        int64_t clipped = 0;
        const double effort = edge_inputs_from_action(R.params, R.actions + b * ne * k, ne, k,
                                                      inputs.w, rod_terms, &clipped);
        if (!R.params.sampled_force) leader_force_samples(R, b, R.t[b], R.samples + b * sd);
        const Model plant_b = R.plant.row(b);
        int64_t contacts = 0;
        const bool collide = R.params.collisions != COLLISIONS_OFF;
        PeriodContacts pc{};
        if (collide) pc = period_contacts(R, b, plant_b.parents, &contacts);
        const Exogenous exo{R.samples + b * sd, feedforward_samples(R, b, R.t[b]),
                            R.push + b * nd, collide ? &pc : nullptr};
        const Trace trace = trace_row(R, b);
        const int64_t status =
            transition(plant_b, R.ctrl.row(b), inputs, exo, R.Q + b * nd, R.Qdot + b * nd, d,
                       R.params.h, R.params.substeps, trace, R.work + b * R.work_size);
        if (status == OK) R.t[b] += R.params.dt;
        if (R.params.frame)
            transport_frame(trace.Q, R.Q + b * nd, plant_b.parents, ne, R.frame + b * ne * d);
        double* stat = R.stat + b * N_STAT;
        stat[EFFORT] = effort;
        stat[SATURATION] = static_cast<double>(clipped) / static_cast<double>(ne * k);
        report(R, plant_b, b);
        reward(R.params, ne, stat);
        if (collide) period_cost(R, b, contacts);
        R.status[b] = terminal(R.params, status, stat, collide ? R.safety + b * N_SAFETY : nullptr);
    }
    return true;
}

// Report system b at its current state, as at the start of an episode: F and λ of a zero action
// (the leader force and gravity compensation only), the observation, no reward (step.place).
inline void place(const StepRecords& R, int64_t b) {
    const int64_t ne = R.ne, k = R.k, d = R.d, nd = R.n * d, sd = R.S * d;
    const int64_t rd = R.rd_samples * ne * d;
    const EdgeInputs inputs{R.mode, R.w + b * ne * k, k, R.kc + b * ne, R.kv + b * ne,
                            R.Rd + b * rd, R.Rd_dot + b * rd, R.Rd_ddot + b * rd,
                            R.in_frame + b * ne * d};
    for (int64_t i = 0; i < ne * k; ++i) inputs.w[i] = 0.0;
    const double t = R.t[b];
    if (!R.params.sampled_force) leader_force_samples(R, b, t, R.samples + b * sd);
    double* push = R.push + b * nd;
    for (int64_t i = 0; i < nd; ++i) push[i] = 0.0;  // a push acts only during a step
    const Exogenous exo{R.samples + b * sd, feedforward_samples(R, b, t), push};
    const Trace trace = trace_row(R, b);
    const Model plant_b = R.plant.row(b);
    if (R.params.frame) init_frame(R.Q + b * nd, plant_b.parents, ne, R.frame + b * ne * d);
    const int64_t status = transition(plant_b, R.ctrl.row(b), inputs, exo, R.Q + b * nd,
                                      R.Qdot + b * nd, d, R.params.h, 0, trace,
                                      R.work + b * R.work_size);
    copy_into(trace.F + nd, trace.F, nd);  // reported as the end of a step
    copy_into(trace.lam + ne, trace.lam, ne);
    double* stat = R.stat + b * N_STAT;
    for (int64_t i = 0; i < N_STAT; ++i) stat[i] = 0.0;
    for (int64_t j = 0; j < ne; ++j) R.rod_terms[(b * ne + j) * 3 + 2] = 0.0;
    report(R, plant_b, b);
    if (R.params.collisions != COLLISIONS_OFF) {  // the start's clearances, no cost yet
        int64_t contacts = 0;
        const PeriodContacts pc = period_contacts(R, b, plant_b.parents, &contacts);
        pc.order[ne] = -1;  // a new state, perhaps a new tree: the broad phase sorts afresh
        scan_into(pc, R.Q + b * nd, ne, d);
        period_cost(R, b, contacts);
        R.safety[b * N_SAFETY + COST] = 0.0;
    }
    R.status[b] = status;
}

}  // namespace sar
