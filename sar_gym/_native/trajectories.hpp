// Desired edge trajectories Q_e,d(t) and leader forces f_l(t), with exact derivatives: the
// compiled *_at functions of sar_gym/trajectories.py.
#pragma once

#include <cmath>
#include <cstdint>

namespace sar {

// r_ej,d = l_j (cos phi_j, sin phi_j), phi_j = phi0_j + A_j cos(omega t + psi_j), is row j of
// Q_e,d(t): Rd, Rd_dot, Rd_ddot (ne, 2) receive Q_e,d and its exact derivatives.
inline void edge_angles_at(double t, const double* lengths, int64_t ne, const double* phi0,
                           const double* amp, double omega, const double* phase, double* Rd,
                           double* Rd_dot, double* Rd_ddot) {
    for (int64_t j = 0; j < ne; ++j) {
        const double c_arg = std::cos(omega * t + phase[j]);
        const double s_arg = std::sin(omega * t + phase[j]);
        const double phi = phi0[j] + amp[j] * c_arg;
        const double phi_dot = -amp[j] * omega * s_arg;
        const double phi_ddot = -amp[j] * omega * omega * c_arg;
        const double c = std::cos(phi), s = std::sin(phi);  // radial (c, s); tangent (-s, c)
        const double ell = lengths[j];
        Rd[j * 2] = ell * c;
        Rd[j * 2 + 1] = ell * s;
        Rd_dot[j * 2] = -ell * phi_dot * s;
        Rd_dot[j * 2 + 1] = ell * phi_dot * c;
        Rd_ddot[j * 2] = -ell * (phi_ddot * s + phi_dot * phi_dot * c);
        Rd_ddot[j * 2 + 1] = ell * (phi_ddot * c - phi_dot * phi_dot * s);
    }
}

// r_ej,d = l_j (cos χ cos φ, sin χ, cos χ sin φ) with φ_j = φ0_j + A_j cos(ω t + ψ_j) and
// χ_j = χ0_j + B_j cos(ω t + ψ'_j): row j of Q_e,d(t) in space, with its exact derivatives, into
// Rd, Rd_dot, Rd_ddot (ne, 3). χ = 0 is the planar shape in the x-z plane.
inline void spatial_angles_at(double t, const double* lengths, int64_t ne, const double* phi0,
                              const double* amp, double omega, const double* phase,
                              const double* chi0, const double* chi_amp, const double* chi_phase,
                              double* Rd, double* Rd_dot, double* Rd_ddot) {
    for (int64_t j = 0; j < ne; ++j) {
        const double ca = std::cos(omega * t + phase[j]);
        const double sa = std::sin(omega * t + phase[j]);
        const double cb = std::cos(omega * t + chi_phase[j]);
        const double sb = std::sin(omega * t + chi_phase[j]);
        const double phi = phi0[j] + amp[j] * ca;
        const double p1 = -amp[j] * omega * sa;
        const double p2 = -amp[j] * omega * omega * ca;
        const double chi = chi0[j] + chi_amp[j] * cb;
        const double x1 = -chi_amp[j] * omega * sb;
        const double x2 = -chi_amp[j] * omega * omega * cb;
        const double c1 = std::cos(phi), s1 = std::sin(phi), c2 = std::cos(chi),
                     s2 = std::sin(chi);
        const double ell = lengths[j];
        double* R = Rd + j * 3;
        double* V = Rd_dot + j * 3;
        double* A = Rd_ddot + j * 3;
        R[0] = ell * c1 * c2;
        R[1] = ell * s2;
        R[2] = ell * s1 * c2;
        V[0] = ell * (-s1 * c2 * p1 - c1 * s2 * x1);
        V[1] = ell * c2 * x1;
        V[2] = ell * (c1 * c2 * p1 - s1 * s2 * x1);
        const double w2 = p1 * p1 + x1 * x1;
        A[0] = ell * (-c1 * c2 * w2 + 2.0 * s1 * s2 * p1 * x1 - s1 * c2 * p2 - c1 * s2 * x2);
        A[1] = ell * (-s2 * x1 * x1 + c2 * x2);
        A[2] = ell * (-s1 * c2 * w2 - 2.0 * c1 * s2 * p1 * x1 + c1 * c2 * p2 - s1 * s2 * x2);
    }
}

// Q_e,d(t) and its derivatives in the plane (edge_angles_at, d = 2) or in space
// (spatial_angles_at, d = 3).
inline void shape_at(double t, const double* lengths, int64_t ne, int64_t d, const double* phi0,
                     const double* amp, double omega, const double* phase, const double* chi0,
                     const double* chi_amp, const double* chi_phase, double* Rd, double* Rd_dot,
                     double* Rd_ddot) {
    if (d == 2)
        edge_angles_at(t, lengths, ne, phi0, amp, omega, phase, Rd, Rd_dot, Rd_ddot);
    else
        spatial_angles_at(t, lengths, ne, phi0, amp, omega, phase, chi0, chi_amp, chi_phase, Rd,
                          Rd_dot, Rd_ddot);
}

// f(t) = offset + sum_k amp_k cos(omega_k t + phase_k), written into out (d,); amp (K, d).
inline void sinusoids_at(double t, const double* amp, int64_t K, const double* omega,
                         const double* phase, const double* offset, int64_t d, double* out) {
    for (int64_t a = 0; a < d; ++a) out[a] = offset[a];
    for (int64_t k = 0; k < K; ++k) {
        const double c = std::cos(omega[k] * t + phase[k]);
        for (int64_t a = 0; a < d; ++a) out[a] += amp[k * d + a] * c;
    }
}

}  // namespace sar
