// The robot's parts as capsules: rods of radius r around their segments, optional sphere (disc)
// obstacles and a floor plane (sar_gym/geometry.py's docs in full). Clearances are distances
// minus radii, so a negative one is a contact. The env step runs contacts_at on the state after
// every RK4 substep when collisions are on (step.hpp); the Python API calls the same functions.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>

#include "records.hpp"

namespace sar {

// The closest points of segments p1 + s (q1 - p1) and p2 + t (q2 - p2), s, t in [0, 1]
// (Ericson, Real-Time Collision Detection, section 5.1.9, ClosestPtSegmentSegment): returns the
// squared distance and writes s and t. Degenerate segments are points; parallel ones take s = 0
// first, which the clamps of t then correct.
inline double closest_segments(const double* p1, const double* q1, const double* p2,
                               const double* q2, int64_t d, double* s_out, double* t_out) {
    double d1[3], d2[3], r[3];
    double a = 0.0, e = 0.0, f = 0.0, c = 0.0, b = 0.0;
    for (int64_t k = 0; k < d; ++k) {
        d1[k] = q1[k] - p1[k];
        d2[k] = q2[k] - p2[k];
        r[k] = p1[k] - p2[k];
        a += d1[k] * d1[k];
        e += d2[k] * d2[k];
        f += d2[k] * r[k];
        c += d1[k] * r[k];
        b += d1[k] * d2[k];
    }
    constexpr double EPS = 1e-300;
    double s = 0.0, t = 0.0;
    auto clamp01 = [](double x) { return x < 0.0 ? 0.0 : (x > 1.0 ? 1.0 : x); };
    if (a <= EPS && e <= EPS) {
        s = t = 0.0;
    } else if (a <= EPS) {
        t = clamp01(f / e);
    } else if (e <= EPS) {
        s = clamp01(-c / a);
    } else {
        // a e - b² = |d1 × d2|² and b f - c e = (d1 × d2)·(d2 × r) (Lagrange's identity), formed
        // from the cross products so that nearly parallel rods lose no digits to cancellation
        double denom, num;
        if (d == 2) {
            const double w = d1[0] * d2[1] - d1[1] * d2[0], v = d2[0] * r[1] - d2[1] * r[0];
            denom = w * w;
            num = w * v;
        } else {
            const double w0 = d1[1] * d2[2] - d1[2] * d2[1], w1 = d1[2] * d2[0] - d1[0] * d2[2],
                         w2 = d1[0] * d2[1] - d1[1] * d2[0];
            const double v0 = d2[1] * r[2] - d2[2] * r[1], v1 = d2[2] * r[0] - d2[0] * r[2],
                         v2 = d2[0] * r[1] - d2[1] * r[0];
            denom = w0 * w0 + w1 * w1 + w2 * w2;
            num = w0 * v0 + w1 * v1 + w2 * v2;
        }
        s = denom > 0.0 ? clamp01(num / denom) : 0.0;  // parallel: any s, the clamps of t fix it
        t = (b * s + f) / e;
        if (t < 0.0) {
            t = 0.0;
            s = clamp01(-c / a);
        } else if (t > 1.0) {
            t = 1.0;
            s = clamp01((b - c) / a);
        }
    }
    double dist2 = 0.0;
    for (int64_t k = 0; k < d; ++k) {
        const double x = r[k] + s * d1[k] - t * d2[k];
        dist2 += x * x;
    }
    *s_out = s;
    *t_out = t;
    return dist2;
}

// The closest point p + t (q - p) of a segment to the point c: returns the squared distance and
// writes t.
inline double closest_point(const double* p, const double* q, const double* c, int64_t d,
                            double* t_out) {
    double dd = 0.0, dc = 0.0;
    for (int64_t k = 0; k < d; ++k) {
        const double x = q[k] - p[k];
        dd += x * x;
        dc += x * (c[k] - p[k]);
    }
    double t = dd > 1e-300 ? dc / dd : 0.0;
    t = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
    double dist2 = 0.0;
    for (int64_t k = 0; k < d; ++k) {
        const double x = p[k] + t * (q[k] - p[k]) - c[k];
        dist2 += x * x;
    }
    *t_out = t;
    return dist2;
}

// True if rods j1 and j2 (edge j = (parents[j+1], j+1)) share a node: such pairs never count.
inline bool share_node(const int64_t* parents, int64_t j1, int64_t j2) {
    const int64_t a1 = parents[j1 + 1], b1 = j1 + 1, a2 = parents[j2 + 1], b2 = j2 + 1;
    return a1 == a2 || a1 == b2 || b1 == a2 || b1 == b2;
}

// Rod pair (j1, j2)'s clearance, the distance of their segments minus 2 r, and, if grad is given,
// its gradient with respect to the four end nodes, grad (4, d): tail 1, head 1, tail 2, head 2.
// With the closest points c1 = p1 + s d1 and c2 = p2 + t d2 unique, the gradient is the unit
// normal n = (c1 - c2) / |c1 - c2| spread by s and t (the envelope theorem); zero where they touch.
inline double pair_clearance(const double* Q, const int64_t* parents, int64_t d, double radius,
                             int64_t j1, int64_t j2, double* grad) {
    double s, t;
    const double* p1 = Q + parents[j1 + 1] * d;
    const double* q1 = Q + (j1 + 1) * d;
    const double* p2 = Q + parents[j2 + 1] * d;
    const double* q2 = Q + (j2 + 1) * d;
    const double dist = std::sqrt(closest_segments(p1, q1, p2, q2, d, &s, &t));
    if (grad) {
        for (int64_t k = 0; k < d; ++k) {
            const double x = (p1[k] + s * (q1[k] - p1[k])) - (p2[k] + t * (q2[k] - p2[k]));
            const double n = dist > 0.0 ? x / dist : 0.0;
            grad[k] = (1.0 - s) * n;
            grad[d + k] = s * n;
            grad[2 * d + k] = -(1.0 - t) * n;
            grad[3 * d + k] = -t * n;
        }
    }
    return dist - 2.0 * radius;
}

// The robot's capsules and obstacles (sar_gym.envs.step.Contacts of one system).
struct Geometry {
    double radius;          // the rods' radius r
    const double* spheres;  // (m, d + 1): centre, radius
    int64_t m;
    bool has_floor;
    double floor;  // the floor's height on the last axis (y in the plane, z in space)
};

// What contacts_at finds at one state: the smallest clearance, the pairs and rod-obstacle
// contacts with a negative one, and each rod's contact flag (1.0 if it is in one) in rod_hit.
struct ContactScan {
    double min_clearance;
    int64_t contacts;
};

// Rods up to this many are scanned pair by pair; more go through sweep and prune.
constexpr int64_t BROAD_PHASE_MIN_RODS = 24;

// Rod pair (j1, j2)'s clearance: segment distance minus 2 r, folded into scan and rod_hit.
inline void pair_into(const double* Q, const int64_t* parents, int64_t d, double two_r,
                      int64_t j1, int64_t j2, ContactScan& scan, double* rod_hit) {
    double s, t;
    const double* p1 = Q + parents[j1 + 1] * d;
    const double* q1 = Q + (j1 + 1) * d;
    const double* p2 = Q + parents[j2 + 1] * d;
    const double* q2 = Q + (j2 + 1) * d;
    const double c = std::sqrt(closest_segments(p1, q1, p2, q2, d, &s, &t)) - two_r;
    if (c < scan.min_clearance) scan.min_clearance = c;
    if (c < 0.0) {
        ++scan.contacts;
        if (rod_hit) rod_hit[j1] = rod_hit[j2] = 1.0;
    }
}

// Every counted rod pair by sweep and prune along x: the rods' bounding boxes sorted by their
// low x; rod i is compared with the rods after it whose low x is within the window of its high
// x, the window being the smallest distance found so far, but at least 2 r (so that no contact
// is missed). A pair further apart in x, y or z than the window can neither be the smallest nor a
// contact, so the result is that of the scan of all pairs. Between calls on one system the
// state moves little (temporal coherence): the order is kept and repaired by insertion sort, and
// the last closest pair's distance bounds the window from the start. order: ne + 2 ints (the
// sorted rods, then the last closest pair; order[ne] < 0: none yet, sort afresh), box: 2 ne d.
inline void sweep_and_prune(const double* Q, const int64_t* parents, int64_t ne, int64_t d,
                            double two_r, ContactScan& scan, double* rod_hit, int64_t* order,
                            double* box) {
    for (int64_t j = 0; j < ne; ++j) {
        const double* p = Q + parents[j + 1] * d;
        const double* q = Q + (j + 1) * d;
        for (int64_t k = 0; k < d; ++k) {
            box[(2 * j) * d + k] = std::min(p[k], q[k]);
            box[(2 * j + 1) * d + k] = std::max(p[k], q[k]);
        }
    }
    auto low_x = [box, d](int64_t j) { return box[2 * j * d]; };
    double bound = std::numeric_limits<double>::infinity();
    if (order[ne] < 0) {
        for (int64_t j = 0; j < ne; ++j) order[j] = j;
        std::sort(order, order + ne, [&](int64_t a, int64_t b) { return low_x(a) < low_x(b); });
    } else {
        for (int64_t u = 1; u < ne; ++u) {  // insertion sort: O(ne) when nearly sorted
            const int64_t j = order[u];
            const double x = low_x(j);
            int64_t v = u;
            for (; v > 0 && low_x(order[v - 1]) > x; --v) order[v] = order[v - 1];
            order[v] = j;
        }
        double s, t;
        const int64_t j1 = order[ne], j2 = order[ne + 1];
        bound = std::sqrt(closest_segments(Q + parents[j1 + 1] * d, Q + (j1 + 1) * d,
                                           Q + parents[j2 + 1] * d, Q + (j2 + 1) * d, d, &s, &t));
    }
    int64_t best1 = -1, best2 = -1;
    for (int64_t u = 0; u < ne; ++u) {
        const int64_t i = order[u];
        const double* lo_i = box + 2 * i * d;
        const double* hi_i = lo_i + d;
        for (int64_t v = u + 1; v < ne; ++v) {
            const int64_t j = order[v];
            const double window = std::max(std::min(scan.min_clearance + two_r, bound), two_r);
            const double* lo_j = box + 2 * j * d;
            if (lo_j[0] - hi_i[0] > window) break;
            const double* hi_j = lo_j + d;
            bool apart = false;
            for (int64_t k = 1; k < d; ++k)
                apart = apart || lo_j[k] - hi_i[k] > window || lo_i[k] - hi_j[k] > window;
            if (apart || share_node(parents, i, j)) continue;
            const double before = scan.min_clearance;
            pair_into(Q, parents, d, two_r, std::min(i, j), std::max(i, j), scan, rod_hit);
            if (scan.min_clearance < before) best1 = std::min(i, j), best2 = std::max(i, j);
        }
    }
    if (best1 >= 0) order[ne] = best1, order[ne + 1] = best2;
}

// Rod j's clearance to obstacle o (sphere o < m, else the floor), and, if grad is given, its
// gradient with respect to the rod's tail and head, grad[0..d) and grad[d..2d).
inline double obstacle_clearance(const double* Q, const int64_t* parents, int64_t d,
                                 const Geometry& geo, int64_t j, int64_t o, double* grad) {
    const double* p = Q + parents[j + 1] * d;
    const double* q = Q + (j + 1) * d;
    if (o < geo.m) {
        const double* c = geo.spheres + o * (d + 1);
        double t;
        const double dist = std::sqrt(closest_point(p, q, c, d, &t));
        if (grad) {
            for (int64_t k = 0; k < d; ++k) {
                const double x = p[k] + t * (q[k] - p[k]) - c[k];
                const double n = dist > 0.0 ? x / dist : 0.0;
                grad[k] = (1.0 - t) * n;
                grad[d + k] = t * n;
            }
        }
        return dist - c[d] - geo.radius;
    }
    const double hp = p[d - 1], hq = q[d - 1];
    if (grad) {
        for (int64_t k = 0; k < 2 * d; ++k) grad[k] = 0.0;
        grad[(hp <= hq ? 0 : d) + d - 1] = 1.0;
    }
    return std::min(hp, hq) - geo.floor - geo.radius;
}

// The clearances of state Q (n, d): every counted rod pair (pair by pair for small trees, sweep
// and prune for large ones, the same result) and every rod against every obstacle. rod_hit (ne,)
// may be null; its entries of rods in contact are set to 1.0, the others left as they are.
inline ContactScan contacts_at(const double* Q, const int64_t* parents, int64_t ne, int64_t d,
                               const Geometry& geo, double* rod_hit, int64_t* order,
                               double* box) {
    ContactScan scan{std::numeric_limits<double>::infinity(), 0};
    const double two_r = 2.0 * geo.radius;
    if (ne < BROAD_PHASE_MIN_RODS || order == nullptr) {
        for (int64_t j1 = 0; j1 < ne; ++j1)
            for (int64_t j2 = j1 + 1; j2 < ne; ++j2)
                if (!share_node(parents, j1, j2))
                    pair_into(Q, parents, d, two_r, j1, j2, scan, rod_hit);
    } else {
        sweep_and_prune(Q, parents, ne, d, two_r, scan, rod_hit, order, box);
    }
    const int64_t n_obstacles = geo.m + (geo.has_floor ? 1 : 0);
    for (int64_t j = 0; j < ne; ++j)
        for (int64_t o = 0; o < n_obstacles; ++o) {
            const double c = obstacle_clearance(Q, parents, d, geo, j, o, nullptr);
            if (c < scan.min_clearance) scan.min_clearance = c;
            if (c < 0.0) {
                ++scan.contacts;
                if (rod_hit) rod_hit[j] = 1.0;
            }
        }
    return scan;
}

// What the step accumulates over a control period (Exogenous.contacts): the geometry, the
// period's smallest clearance, its contacts at the last state scanned, each rod's flag (1.0 if
// it touched at any substep), and the broad phase's scratch.
struct PeriodContacts {
    Geometry geo;
    const int64_t* parents;
    double* min_clearance;
    int64_t* contacts;
    double* rod_hit;  // (ne,)
    int64_t* order;   // (ne + 2,), kept between calls (sweep_and_prune)
    double* box;      // (2 ne d)
};

// Fold the clearances of state Q into the period's record (called after every RK4 substep).
inline void scan_into(const PeriodContacts& pc, const double* Q, int64_t ne, int64_t d) {
    const ContactScan scan = contacts_at(Q, pc.parents, ne, d, pc.geo, pc.rod_hit, pc.order,
                                         pc.box);
    if (scan.min_clearance < *pc.min_clearance) *pc.min_clearance = scan.min_clearance;
    *pc.contacts = scan.contacts;
}

}  // namespace sar
