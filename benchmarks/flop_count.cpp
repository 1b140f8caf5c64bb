// Counts the floating-point operations of sar_gym's integrator (benchmarks/floor.py compiles and
// runs this): the kernel's own source, sar_gym/_native/integrate.hpp, compiled with every
// `double` replaced by Counted, a double that counts each +, -, *, / and sqrt it does.
//
// stdin, whitespace-separated: n d root g mode k h, then parents (n), order (n), m (n),
// inv_m (n), lengths (n-1), L_e ((n-1)^2 numbers, or one 0 when the model has none), w ((n-1) k),
// f_l (S d), push (n d), Q (n d), Qdot (n d), where S = 2 * max_steps + 1 stage samples of f_l
// (the followers feed forward f_l itself), then max_steps.
// stdout: one line per n_steps = 1 .. max_steps:
//   n_steps status add mul div sqrt cmp
// (add counts subtractions too; cmp the comparisons, which are not flops).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <iostream>
#include <type_traits>
#include <vector>

namespace tally {
long long add = 0, mul = 0, div = 0, sqrt = 0, cmp = 0;
}

struct Counted {
    double v;
    Counted() = default;
    template <class T, class = std::enable_if_t<std::is_arithmetic_v<T>>>
    constexpr Counted(T x) : v(static_cast<double>(x)) {}
    explicit operator float() const { return static_cast<float>(v); }
    friend Counted operator+(Counted a, Counted b) { ++tally::add; return a.v + b.v; }
    friend Counted operator-(Counted a, Counted b) { ++tally::add; return a.v - b.v; }
    friend Counted operator*(Counted a, Counted b) { ++tally::mul; return a.v * b.v; }
    friend Counted operator/(Counted a, Counted b) { ++tally::div; return a.v / b.v; }
    friend Counted operator-(Counted a) { return -a.v; }  // a sign flip, not a flop
    Counted& operator+=(Counted o) { return *this = *this + o; }
    Counted& operator-=(Counted o) { return *this = *this - o; }
    Counted& operator*=(Counted o) { return *this = *this * o; }
    Counted& operator/=(Counted o) { return *this = *this / o; }
    friend bool operator<(Counted a, Counted b) { ++tally::cmp; return a.v < b.v; }
    friend bool operator>(Counted a, Counted b) { ++tally::cmp; return a.v > b.v; }
    friend bool operator<=(Counted a, Counted b) { ++tally::cmp; return a.v <= b.v; }
    friend bool operator>=(Counted a, Counted b) { ++tally::cmp; return a.v >= b.v; }
    friend bool operator==(Counted a, Counted b) { ++tally::cmp; return a.v == b.v; }
    friend bool operator!=(Counted a, Counted b) { ++tally::cmp; return a.v != b.v; }
};

namespace std {
inline Counted sqrt(Counted x) { ++tally::sqrt; return std::sqrt(x.v); }
inline Counted fabs(Counted x) { return std::fabs(x.v); }  // a sign clear, not a flop
inline bool isfinite(Counted x) { return std::isfinite(x.v); }
}  // namespace std

#define double Counted
#include "integrate.hpp"
#undef double

template <class T>
std::vector<T> take(std::istream& in, int64_t size) {
    std::vector<T> out(static_cast<size_t>(size));
    for (auto& x : out) {
        double v;
        in >> v;
        x = static_cast<T>(v);
    }
    return out;
}

int main() {
    std::istream& in = std::cin;
    int64_t n, d, root, mode, k;
    double g, h;
    in >> n >> d >> root >> g >> mode >> k >> h;
    const int64_t ne = n - 1;
    auto parents = take<int64_t>(in, n), order = take<int64_t>(in, n);
    auto m = take<Counted>(in, n), inv_m = take<Counted>(in, n), lengths = take<Counted>(in, ne);
    double has_L_e;
    in >> has_L_e;
    std::vector<Counted> L_e;
    if (has_L_e != 0.0) {
        L_e = take<Counted>(in, ne * ne - 1);
        L_e.insert(L_e.begin(), Counted(has_L_e));
    }
    auto w = take<Counted>(in, ne * k);
    int64_t max_steps = 0;
    std::vector<double> rest;
    for (double x; in >> x;) rest.push_back(x);
    max_steps = static_cast<int64_t>(rest.back());
    const int64_t S = 2 * max_steps + 1, nd = n * d;
    if (static_cast<int64_t>(rest.size()) != S * d + 3 * nd + 1) {
        std::fprintf(stderr, "flop_count: expected %lld numbers after w, got %zu\n",
                     static_cast<long long>(S * d + 3 * nd + 1), rest.size());
        return 2;
    }
    std::vector<Counted> f_l(rest.begin(), rest.begin() + S * d);
    std::vector<Counted> push(rest.begin() + S * d, rest.begin() + S * d + nd);
    std::vector<Counted> Q0(rest.begin() + S * d + nd, rest.begin() + S * d + 2 * nd);
    std::vector<Counted> Qdot0(rest.begin() + S * d + 2 * nd, rest.begin() + S * d + 3 * nd);

    const sar::Model model{parents.data(), order.data(), m.data(), inv_m.data(), lengths.data(),
                           Counted(g), d, L_e.empty() ? nullptr : L_e.data(), root, n};
    std::vector<Counted> zeros(static_cast<size_t>(S * ne * d + ne * d), Counted(0.0));
    const sar::EdgeInputs inputs{mode, w.data(), k, zeros.data(), zeros.data(), zeros.data(),
                                 zeros.data(), zeros.data(), zeros.data()};
    const sar::Exogenous exo{f_l.data(), f_l.data(), push.data()};
    std::vector<Counted> tQ(2 * nd), tQd(2 * nd), tF(2 * nd), tl(2 * ne);
    const sar::Trace trace{tQ.data(), tQd.data(), tF.data(), tl.data(), 2};
    std::vector<Counted> work(static_cast<size_t>(sar::workspace_size(n, d)));
    for (int64_t steps = 1; steps <= max_steps; ++steps) {
        std::vector<Counted> Q = Q0, Qdot = Qdot0;
        tally::add = tally::mul = tally::div = tally::sqrt = tally::cmp = 0;
        const int64_t every = steps > 1 ? steps : 1;
        const int64_t status =
            d == 2 ? sar::integrate_in<2>(model, model, inputs, exo, Q.data(), Qdot.data(),
                                          Counted(h), steps, every, trace, work.data())
                   : sar::integrate_in<3>(model, model, inputs, exo, Q.data(), Qdot.data(),
                                          Counted(h), steps, every, trace, work.data());
        std::printf("%lld %lld %lld %lld %lld %lld %lld\n", static_cast<long long>(steps),
                    static_cast<long long>(status), tally::add, tally::mul, tally::div,
                    tally::sqrt, tally::cmp);
    }
    return 0;
}
