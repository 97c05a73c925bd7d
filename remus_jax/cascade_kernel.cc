// The linear delayed cascade of remus_jax.simulate.rollout, folded into its running costs
// (remus_jax.costs.CostFold), as an XLA FFI kernel for the CPU, with forward tangents.
//
// Same recursion as the lax.scan reference, step for step, in the same order of
// operations; the difference is the loop order. XLA's scan runs time outer and
// vehicles inner, streaming the whole batch's state through memory every step; here
// a group of vehicles, one SIMD register per signal, keeps its state in registers for
// the whole run. Non-smooth operations take the derivatives JAX gives them.
//
// Buffers (leading dimensions of every argument are flattened into vehicles):
//   plant    (..., 13 + 3 taps)  Phi (3x3, row-major), Gamma (taps x 3), Gamma_d (3), U
//   control  (..., Pc)           pitch A, B (n x 2), C, D (2); depth A, B, C, D, windup; model Phi, Gamma, C
//   noise    (steps, 3)          n_z, n_theta, n_q (zeros without noise)
//   tangent  (..., K, Pc)        (jvp only) tangents of `control`; the plant's are zero
//   costs    (..., 13)           RunningCosts, in its field order
//   dcosts   (..., K, 13)        (jvp only)

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

#include <pmmintrin.h>
#include <xmmintrin.h>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr int kCosts = 13;
constexpr double kStateBound = 1e6;
constexpr double kSaturationBand = 0.01;

// The static attributes of a call (remus_jax.native._attributes), decoded by XLA's FFI.
struct Config {
  int64_t steps, delay;
  double ref_amp;
  int64_t ref_index;
  double ref_step;  // the ramp's move per step; 0: a step
  double pitch_amp;
  int64_t pitch_index;
  double depth_amp;
  int64_t depth_index;
  double fin_limit, rate_bound, pitch_limit;  // +inf: no limit
  double coupling, dt;
  double fold_limit;
  bool settle;
  double settle_from;
  int64_t np, nd, nm, taps;  // the controllers' state sizes and the delay line's taps
};

// One 64-byte SIMD register of vehicles (GCC vector extensions): 16 in float32, 8 in float64.
template <typename T>
struct Lanes;
template <>
struct Lanes<float> {
  typedef float V __attribute__((vector_size(64)));
  typedef int32_t I __attribute__((vector_size(64)));
  static constexpr int exponent_bias = 127, mantissa_bits = 23;
  static constexpr float magic = 12582912.0f;  // 1.5 2^23: adding and subtracting it rounds to an integer
};
template <>
struct Lanes<double> {
  typedef double V __attribute__((vector_size(64)));
  typedef int64_t I __attribute__((vector_size(64)));
  static constexpr int exponent_bias = 1023, mantissa_bits = 52;
  static constexpr double magic = 6755399441055744.0;  // 1.5 2^52
};

template <typename V>
inline V max_value(V a, V b) { return a < b ? b : a; }
template <typename V>
inline V min_value(V a, V b) { return b < a ? b : a; }
template <typename V>
inline V clip_value(V x, V lo, V hi) { return min_value(hi, max_value(lo, x)); }
template <typename V, typename I>
inline V abs_value(V x) {
  const V negative_zero = -V{};  // only the sign bit set
  return (V)((I)x & ~(I)negative_zero);
}

// Derivative weights as JAX gives them, computed once per step and shared by every tangent
// direction: d max(a, b)/da is 1 where a > b, 0 where a < b and 1/2 at a tie (min alike),
// clip(x, lo, hi) = min(hi, max(lo, x)), and d|x|/dx = +1 at x = 0.
template <typename V>
inline V max_weight(V a, V b) { return a > b ? V{} + 1 : (a < b ? V{} : V{} + 0.5); }
template <typename V>
inline V min_weight(V a, V b) { return a < b ? V{} + 1 : (a > b ? V{} : V{} + 0.5); }
template <typename V>
inline V sign_weight(V x) { return x >= V{} ? V{} + 1 : V{} - 1; }
template <typename V, typename I>
inline V clip_weight(V x, V bound) {  // of clip(x, -bound, bound): 1 inside, 1/2 on a bound, 0 outside
  const V magnitude = abs_value<V, I>(x);
  return magnitude < bound ? V{} + 1 : (magnitude == bound ? V{} + 0.5 : V{});
}

// exp by Cody-Waite reduction and a polynomial (Cephes' expf in float32, Taylor to r^13 in float64),
// within an ulp or two of the libm value.
inline Lanes<float>::V exp_lanes(Lanes<float>::V x) {
  using L = Lanes<float>;
  using V = L::V;
  x = clip_value(x, V{} - 88.0f, V{} + 88.0f);
  const V n = (x * 1.44269504088896341f + L::magic) - L::magic;
  V r = x - n * 0.693359375f;
  r = r + n * 2.12194440e-4f;
  V p = V{} + 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * r * r + r + 1.0f;
  const L::I bits = (__builtin_convertvector(n, L::I) + L::exponent_bias) << L::mantissa_bits;
  return p * (V)bits;
}

inline Lanes<double>::V exp_lanes(Lanes<double>::V x) {
  using L = Lanes<double>;
  using V = L::V;
  x = clip_value(x, V{} - 708.0, V{} + 708.0);
  const V n = (x * 1.4426950408889634 + L::magic) - L::magic;
  V r = x - n * 6.93147180369123816490e-01;
  r = r - n * 1.90821492927058770002e-10;
  V p = V{} + 1.0 / 6227020800.0;
  const double inverse_factorials[] = {1.0 / 479001600.0, 1.0 / 39916800.0, 1.0 / 3628800.0, 1.0 / 362880.0,
                                       1.0 / 40320.0, 1.0 / 5040.0, 1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0,
                                       1.0 / 6.0, 0.5, 1.0, 1.0};
  for (double c : inverse_factorials) p = p * r + c;
  const L::I bits = (__builtin_convertvector(n, L::I) + L::exponent_bias) << L::mantissa_bits;
  return p * (V)bits;
}

template <typename V>
inline V sigmoid(V x) { return 1.0 / (1.0 + exp_lanes(-x)); }

// Offsets of each block of the control vector, for pitch, depth and model sizes NP, ND, NM.
template <int NP, int ND, int NM>
struct Layout {
  static constexpr int pA = 0, pB = pA + NP * NP, pC = pB + NP * 2, pD = pC + NP;
  static constexpr int dA = pD + 2, dB = dA + ND * ND, dC = dB + ND * 2, dD = dC + ND, dW = dD + 2;
  static constexpr int mPhi = dW + ND, mG = mPhi + NM * NM, mC = mG + NM;
  static constexpr int size = mC + NM;
};

// The control vector's three blocks, in order: the pitch controller, the depth controller with its
// windup gains, and the IMC model. A tangent direction that is zero on a whole block (the pitch
// controller's, for a change of the depth loop's knob alone) skips that block's forcing.
enum Block { kPitch, kDepth, kModel, kBlocks };

// y = A x (+ y0) for a static n x n block of coefficients starting at `at`.
template <int N, typename V>
inline V row_dot(const V* coefficients, int at, const V* x) {
  V s = V{};
  for (int j = 0; j < N; ++j) s = s + coefficients[at + j] * x[j];
  return s;
}

// One register of W vehicles through the whole run, with K tangent directions.
template <typename T, int NP, int ND, int NM, int TAPS, int K>
void run_group(const Config& c, const T* plant, const T* control, const T* tangent, const T* noise, int64_t first,
               int64_t count, T* costs_out, T* dcosts_out) {
  using V = typename Lanes<T>::V;
  using I = typename Lanes<T>::I;
  constexpr int W = sizeof(V) / sizeof(T);
  using Lay = Layout<NP, ND, NM>;
  constexpr int PV = 13 + 3 * TAPS, PC = Lay::size, H = TAPS > 1 ? TAPS - 1 : 1;
  constexpr int KK = K > 0 ? K : 1, NP1 = NP > 0 ? NP : 1, ND1 = ND > 0 ? ND : 1, NM1 = NM > 0 ? NM : 1;
  V P[PV], C[PC], dC[KK][PC];
  for (int l = 0; l < W; ++l) {
    const int64_t v = first + std::min<int64_t>(l, count - 1);  // a short group repeats its last vehicle
    for (int i = 0; i < PV; ++i) P[i][l] = plant[v * PV + i];
    for (int i = 0; i < PC; ++i) C[i][l] = control[v * PC + i];
    for (int j = 0; j < K; ++j)
      for (int i = 0; i < PC; ++i) dC[j][i][l] = tangent[(v * K + j) * PC + i];
  }
  // Which blocks of each direction's tangent are nonzero in any lane (NaN counts as nonzero).
  constexpr int starts[kBlocks + 1] = {Lay::pA, Lay::dA, Lay::mPhi, Lay::size};
  bool active[KK][kBlocks] = {};
  for (int j = 0; j < K; ++j)
    for (int b = 0; b < kBlocks; ++b)
      for (int i = starts[b]; i < starts[b + 1]; ++i)
        for (int l = 0; l < W; ++l) active[j][b] = active[j][b] || !(dC[j][i][l] == T(0));
  const int64_t n = c.delay;
  // The pending commands (and their tangents) of the delay line, slot k mod n; without a delay the
  // one slot is scratch and the command is applied at once.
  std::vector<V> ring(std::max<int64_t>(n, 1) * (1 + K), V{});

  V x[3] = {}, pc[NP1] = {}, dc[ND1] = {}, m[NM1] = {}, hist[H] = {}, acc[kCosts] = {};
  V tx[KK][3] = {}, tpc[KK][NP1] = {}, tdc[KK][ND1] = {}, tm[KK][NM1] = {}, thist[KK][H] = {};
  V tacc[KK][kCosts] = {};
  if (c.settle) {
    acc[11] = V{} - INFINITY;
    acc[12] = V{} + INFINITY;
  }
  const V zero = V{};
  const T dt = T(c.dt);
  const V fin_limit = zero + T(c.fin_limit), rate_bound = zero + T(c.rate_bound);
  const V pitch_limit = zero + T(c.pitch_limit), bound = zero + T(kStateBound);
  const T coupling = T(c.coupling), fold_limit = T(c.fold_limit);
  const T band_low = T(c.fold_limit - kSaturationBand * c.fold_limit);
  const T inverse_band = T(1.0 / (0.25 * kSaturationBand * c.fold_limit));
  const T inverse_dt = T(1.0 / c.dt);
  const T tail_from = T(c.settle_from - 0.5 * c.dt);
  const bool delayed = n > 0, rate_limited = c.rate_bound < INFINITY;
  const bool fin_limited = c.fin_limit < INFINITY, pitch_limited = c.pitch_limit < INFINITY;
  const V U = P[12 + 3 * TAPS];

  for (int64_t k = 0; k < c.steps; ++k) {
    const T z_d = k < c.ref_index ? T(0)
                  : c.ref_step > 0 ? std::copysign(std::min(T(std::fabs(c.ref_amp)),
                                                            T(c.ref_step) * T(k - c.ref_index + 1)), T(c.ref_amp))
                                   : T(c.ref_amp);
    const T d = k >= c.pitch_index ? T(c.pitch_amp) : T(0);
    const T d1 = k >= c.depth_index ? T(c.depth_amp) : T(0);
    const T n_z = noise[3 * k], n_theta = noise[3 * k + 1], n_q = noise[3 * k + 2];
    const T t = T(k) * dt;
    const bool in_tail = c.settle && t >= tail_from;
    V* slot = ring.data() + (delayed ? k % n : 0) * (1 + K);

    const V q = x[0], z = x[1], theta = x[2];
    const V z_meas = z + d1 + n_z;
    const V depth_rate = -U * (theta + coupling * d);
    const V e_seen = z_d - z_meas;
    // Depth controller: theta_d = C x + D [e, r]; x' = A x + B [e, r], then the pitch command limit
    // with its back-calculation (remus_jax.controllers.Cascade.command).
    V theta_d = row_dot<ND>(C, Lay::dC, dc) + C[Lay::dD] * e_seen;
    V dnext[ND1];
    for (int i = 0; i < ND; ++i)
      dnext[i] = row_dot<ND>(C, Lay::dA + i * ND, dc) + C[Lay::dB + 2 * i] * e_seen +
                 C[Lay::dB + 2 * i + 1] * depth_rate;
    theta_d = theta_d + C[Lay::dD + 1] * depth_rate;
    const V theta_d_raw = theta_d;
    const V limited = clip_value(theta_d, -pitch_limit, pitch_limit);
    for (int i = 0; i < ND; ++i) dnext[i] = dnext[i] + C[Lay::dW + i] * (limited - theta_d_raw);
    const V e_theta = limited - (theta + d + n_theta);
    const V seen = NM > 0 ? e_theta + row_dot<NM>(C, Lay::mC, m) : e_theta;
    const V q_meas = q + n_q;
    // Pitch controller.
    const V command = row_dot<NP>(C, Lay::pC, pc) + C[Lay::pD] * seen + C[Lay::pD + 1] * q_meas;
    V pnext[NP1];
    for (int i = 0; i < NP; ++i)
      pnext[i] = row_dot<NP>(C, Lay::pA + i * NP, pc) + C[Lay::pB + 2 * i] * seen + C[Lay::pB + 2 * i + 1] * q_meas;
    // The delay line and the actuator (remus_jax.simulate.limit_fin).
    const V raw = delayed ? slot[0] : command;
    const V saturated = clip_value(raw, -fin_limit, fin_limit);
    const V last = hist[0];
    const V change = saturated - last;
    const V applied = rate_limited ? last + clip_value(change, -rate_bound, rate_bound) : saturated;
    V mnext[NM1];
    for (int i = 0; i < NM; ++i) mnext[i] = row_dot<NM>(C, Lay::mPhi + i * NM, m) + C[Lay::mG + i] * (applied - raw);
    // The plant.
    V xraw[3], xnext[3];
    for (int i = 0; i < 3; ++i) {
      V s = row_dot<3>(P, 3 * i, x) + P[9 + i] * applied + P[9 + 3 * TAPS + i] * d;
      for (int tap = 1; tap < TAPS; ++tap) s = s + P[9 + 3 * tap + i] * hist[tap - 1];
      xraw[i] = s;
      xnext[i] = clip_value(s, -bound, bound);
    }
    // The cost fold (remus_jax.costs.CostFold.update).
    const V e_z = z_d - (z + d1);
    const V error = abs_value<V, I>(e_z), fin = abs_value<V, I>(command), magnitude = abs_value<V, I>(applied);
    const V excess = max_value(fin - fold_limit, zero);
    const V at_limit = sigmoid((magnitude - band_low) * inverse_band);
    const V fin_rate = (applied - last) * inverse_dt;
    const V abs_theta = abs_value<V, I>(theta), abs_q = abs_value<V, I>(q);
    const V pitch_peak = max_value(abs_theta, abs_q);

    // Tangents, one direction at a time: the same recursion, differentiated (the plant's tangents are
    // zero). The step's derivative weights and the fold's gradients are computed once, here, for all.
    if constexpr (K > 0) {
      const V one = zero + 1;
      const V w_limited = pitch_limited ? clip_weight<V, I>(theta_d_raw, pitch_limit) : one;
      const V w_saturated = fin_limited ? clip_weight<V, I>(raw, fin_limit) : one;
      const V w_rate = rate_limited ? clip_weight<V, I>(change, rate_bound) : zero;
      V w_state[3];
      for (int i = 0; i < 3; ++i) w_state[i] = clip_weight<V, I>(xraw[i], bound);
      const V s_error = sign_weight(e_z), s_command = sign_weight(command), s_applied = sign_weight(applied);
      // d(fold)/d(signal) * dt for the integrals, and the peaks' weights.
      const V g_ise = (2 * dt) * e_z, g_iae = dt * s_error, g_itae = (t * dt) * s_error;
      const V g_energy = (2 * dt) * applied;
      const V g_excess = (2 * dt) * excess * s_command;  // excess > 0 only where its max takes weight 1
      const V g_rate = 2 * fin_rate;  // d(fin_rate^2 dt) = 2 fin_rate (t_applied - t_last) / dt * dt
      const V g_saturated = at_limit * (1 - at_limit) * (dt * inverse_band) * s_applied;
      const V g_pitch = (2 * dt) * e_theta;
      // Weights of a max's two arguments sum to 1.
      const V keep_fin = max_weight(acc[8], fin), g_peak_fin = (1 - keep_fin) * s_command;
      const V keep_applied = max_weight(acc[9], magnitude), g_peak_applied = (1 - keep_applied) * s_applied;
      const V keep_peak = max_weight(acc[10], pitch_peak), theta_peak = max_weight(abs_theta, abs_q);
      const V g_peak_theta = (1 - keep_peak) * theta_peak * sign_weight(theta);
      const V g_peak_q = (1 - keep_peak) * (1 - theta_peak) * sign_weight(q);
      V keep_high = zero, keep_low = zero;
      if (in_tail) keep_high = max_weight(acc[11], e_z), keep_low = min_weight(acc[12], e_z);
      for (int jt = 0; jt < K; ++jt) {
        const V* dc_t = dC[jt];
        const bool* on = active[jt];
        const V tq = tx[jt][0], tz = tx[jt][1], ttheta = tx[jt][2];
        const V t_depth_rate = -U * ttheta;
        const V t_e = -tz;
        // Each signal's tangent: the loop's coefficients times the tangent state, plus the forcing by
        // the coefficients' own tangents, added block by block where a direction has any.
        V t_theta_d = row_dot<ND>(C, Lay::dC, tdc[jt]) + C[Lay::dD] * t_e + C[Lay::dD + 1] * t_depth_rate;
        if (on[kDepth])
          t_theta_d = t_theta_d + row_dot<ND>(dc_t, Lay::dC, dc) + dc_t[Lay::dD] * e_seen + dc_t[Lay::dD + 1] * depth_rate;
        V tdnext[ND1];
        for (int i = 0; i < ND; ++i)
          tdnext[i] = row_dot<ND>(C, Lay::dA + i * ND, tdc[jt]) + C[Lay::dB + 2 * i] * t_e +
                      C[Lay::dB + 2 * i + 1] * t_depth_rate;
        if (on[kDepth])
          for (int i = 0; i < ND; ++i)
            tdnext[i] = tdnext[i] + row_dot<ND>(dc_t, Lay::dA + i * ND, dc) + dc_t[Lay::dB + 2 * i] * e_seen +
                        dc_t[Lay::dB + 2 * i + 1] * depth_rate;
        const V t_limited = w_limited * t_theta_d;
        for (int i = 0; i < ND; ++i) tdnext[i] = tdnext[i] + C[Lay::dW + i] * (t_limited - t_theta_d);
        if (on[kDepth])
          for (int i = 0; i < ND; ++i) tdnext[i] = tdnext[i] + dc_t[Lay::dW + i] * (limited - theta_d_raw);
        const V t_e_theta = t_limited - ttheta;
        V t_seen = t_e_theta;
        if constexpr (NM > 0) {
          t_seen = t_seen + row_dot<NM>(C, Lay::mC, tm[jt]);
          if (on[kModel]) t_seen = t_seen + row_dot<NM>(dc_t, Lay::mC, m);
        }
        V t_command = row_dot<NP>(C, Lay::pC, tpc[jt]) + C[Lay::pD] * t_seen + C[Lay::pD + 1] * tq;
        if (on[kPitch])
          t_command = t_command + row_dot<NP>(dc_t, Lay::pC, pc) + dc_t[Lay::pD] * seen + dc_t[Lay::pD + 1] * q_meas;
        V tpnext[NP1];
        for (int i = 0; i < NP; ++i)
          tpnext[i] = row_dot<NP>(C, Lay::pA + i * NP, tpc[jt]) + C[Lay::pB + 2 * i] * t_seen +
                      C[Lay::pB + 2 * i + 1] * tq;
        if (on[kPitch])
          for (int i = 0; i < NP; ++i)
            tpnext[i] = tpnext[i] + row_dot<NP>(dc_t, Lay::pA + i * NP, pc) + dc_t[Lay::pB + 2 * i] * seen +
                        dc_t[Lay::pB + 2 * i + 1] * q_meas;
        const V t_raw = delayed ? slot[1 + jt] : t_command;
        const V t_saturated = w_saturated * t_raw;
        const V t_last = thist[jt][0];
        const V t_applied = rate_limited ? t_last + w_rate * (t_saturated - t_last) : t_saturated;
        V tmnext[NM1];
        for (int i = 0; i < NM; ++i)
          tmnext[i] = row_dot<NM>(C, Lay::mPhi + i * NM, tm[jt]) + C[Lay::mG + i] * (t_applied - t_raw);
        if (on[kModel])
          for (int i = 0; i < NM; ++i)
            tmnext[i] = tmnext[i] + row_dot<NM>(dc_t, Lay::mPhi + i * NM, m) + dc_t[Lay::mG + i] * (applied - raw);
        V txnext[3];
        for (int i = 0; i < 3; ++i) {
          V s = row_dot<3>(P, 3 * i, tx[jt]) + P[9 + i] * t_applied;
          for (int tap = 1; tap < TAPS; ++tap) s = s + P[9 + 3 * tap + i] * thist[jt][tap - 1];
          txnext[i] = w_state[i] * s;
        }
        // The fold's tangents (t_e_z = -tz).
        V* ta = tacc[jt];
        ta[0] -= g_ise * tz;
        ta[1] -= g_iae * tz;
        ta[2] -= g_itae * tz;
        ta[3] += g_energy * t_applied;
        ta[4] += g_excess * t_command;
        ta[5] += g_rate * (t_applied - t_last);
        ta[6] += g_saturated * t_applied;
        ta[7] += g_pitch * t_e_theta;
        ta[8] = keep_fin * ta[8] + g_peak_fin * t_command;
        ta[9] = keep_applied * ta[9] + g_peak_applied * t_applied;
        ta[10] = keep_peak * ta[10] + g_peak_theta * ttheta + g_peak_q * tq;
        if (in_tail) {
          ta[11] = keep_high * ta[11] - (1 - keep_high) * tz;
          ta[12] = keep_low * ta[12] - (1 - keep_low) * tz;
        }
        // Advance this direction.
        slot[1 + jt] = t_command;
        for (int i = 0; i < 3; ++i) tx[jt][i] = txnext[i];
        for (int i = 0; i < NP; ++i) tpc[jt][i] = tpnext[i];
        for (int i = 0; i < ND; ++i) tdc[jt][i] = tdnext[i];
        for (int i = 0; i < NM; ++i) tm[jt][i] = tmnext[i];
        for (int i = H - 1; i > 0; --i) thist[jt][i] = thist[jt][i - 1];
        thist[jt][0] = t_applied;
      }
    }

    // Advance the primal.
    acc[0] += e_z * e_z * dt;
    acc[1] += error * dt;
    acc[2] += t * error * dt;
    acc[3] += applied * applied * dt;
    acc[4] += excess * excess * dt;
    acc[5] += fin_rate * fin_rate * dt;
    acc[6] += at_limit * dt;
    acc[7] += e_theta * e_theta * dt;
    acc[8] = max_value(acc[8], fin);
    acc[9] = max_value(acc[9], magnitude);
    acc[10] = max_value(acc[10], pitch_peak);
    if (in_tail) {
      acc[11] = max_value(acc[11], e_z);
      acc[12] = min_value(acc[12], e_z);
    }
    slot[0] = command;
    for (int i = 0; i < 3; ++i) x[i] = xnext[i];
    for (int i = 0; i < NP; ++i) pc[i] = pnext[i];
    for (int i = 0; i < ND; ++i) dc[i] = dnext[i];
    for (int i = 0; i < NM; ++i) m[i] = mnext[i];
    for (int i = H - 1; i > 0; --i) hist[i] = hist[i - 1];
    hist[0] = applied;
  }
  for (int64_t l = 0; l < count; ++l) {
    for (int i = 0; i < kCosts; ++i) costs_out[(first + l) * kCosts + i] = acc[i][l];
    for (int j = 0; j < K; ++j)
      for (int i = 0; i < kCosts; ++i) dcosts_out[((first + l) * K + j) * kCosts + i] = tacc[j][i][l];
  }
}

// Denormals flushed to zero, as XLA:CPU runs its own loops: a settled loop's errors and their
// squares decay into the denormal range, where every operation is many times slower.
class FlushDenormals {
 public:
  FlushDenormals() : saved_(_mm_getcsr()) { _mm_setcsr(saved_ | _MM_FLUSH_ZERO_ON | _MM_DENORMALS_ZERO_ON); }
  ~FlushDenormals() { _mm_setcsr(saved_); }

 private:
  unsigned int saved_;
};

template <typename T, int NP, int ND, int NM, int TAPS, int K>
void run_all(const Config& c, const T* plant, const T* control, const T* tangent, const T* noise, int64_t vehicles,
             T* costs, T* dcosts) {
  constexpr int W = sizeof(typename Lanes<T>::V) / sizeof(T);
  FlushDenormals flush;
  for (int64_t first = 0; first < vehicles; first += W)
    run_group<T, NP, ND, NM, TAPS, K>(c, plant, control, tangent, noise, first,
                                         std::min<int64_t>(W, vehicles - first), costs, dcosts);
}

template <typename T, int NP, int ND, int NM, int TAPS>
bool dispatch_k(int64_t k, const Config& c, const T* plant, const T* control, const T* tangent, const T* noise,
                int64_t vehicles, T* costs, T* dcosts) {
  switch (k) {
    case 0: run_all<T, NP, ND, NM, TAPS, 0>(c, plant, control, tangent, noise, vehicles, costs, dcosts); return true;
    case 1: run_all<T, NP, ND, NM, TAPS, 1>(c, plant, control, tangent, noise, vehicles, costs, dcosts); return true;
    case 2: run_all<T, NP, ND, NM, TAPS, 2>(c, plant, control, tangent, noise, vehicles, costs, dcosts); return true;
    case 3: run_all<T, NP, ND, NM, TAPS, 3>(c, plant, control, tangent, noise, vehicles, costs, dcosts); return true;
    default: return false;
  }
}

template <typename T, int NP, int ND, int NM>
bool dispatch_taps(int64_t taps, int64_t k, const Config& c, const T* plant, const T* control, const T* tangent,
                   const T* noise, int64_t vehicles, T* costs, T* dcosts) {
  switch (taps) {
    case 1: return dispatch_k<T, NP, ND, NM, 1>(k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
    case 2: return dispatch_k<T, NP, ND, NM, 2>(k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
    case 3: return dispatch_k<T, NP, ND, NM, 3>(k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
    case 4: return dispatch_k<T, NP, ND, NM, 4>(k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
    case 5: return dispatch_k<T, NP, ND, NM, 5>(k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
    default: return false;
  }
}

// The controller shapes of remus_jax.controllers: H2 with and without its IMC model, the
// PD on the error (one state) and the PD on the measured rate (none). Keep in step with
// remus_jax.native.SHAPES.
template <typename T>
bool dispatch(int64_t np, int64_t nd, int64_t nm, int64_t taps, int64_t k, const Config& c, const T* plant,
              const T* control, const T* tangent, const T* noise, int64_t vehicles, T* costs, T* dcosts) {
  if (np == 2 && nd == 3 && nm == 2)
    return dispatch_taps<T, 2, 3, 2>(taps, k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
  if (np == 2 && nd == 3 && nm == 0)
    return dispatch_taps<T, 2, 3, 0>(taps, k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
  if (np == 1 && nd == 0 && nm == 0)
    return dispatch_taps<T, 1, 0, 0>(taps, k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
  if (np == 0 && nd == 0 && nm == 0)
    return dispatch_taps<T, 0, 0, 0>(taps, k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
  return false;
}

int64_t vehicles_of(const ffi::AnyBuffer& buffer, int trailing) {
  auto dims = buffer.dimensions();
  int64_t count = 1;
  for (size_t i = 0; i + trailing < dims.size(); ++i) count *= dims[i];
  return count;
}

ffi::Error run(const Config& c, int64_t k, ffi::AnyBuffer plant,
               ffi::AnyBuffer control, const ffi::AnyBuffer* tangent, ffi::AnyBuffer noise,
               ffi::Result<ffi::AnyBuffer> costs, ffi::Result<ffi::AnyBuffer>* dcosts) {
  const int64_t vehicles = vehicles_of(plant, 1);
  if (vehicles_of(control, 1) != vehicles || vehicles_of(*costs, 1) != vehicles ||
      (tangent && vehicles_of(*tangent, 2) != vehicles) || (dcosts && vehicles_of(**dcosts, 2) != vehicles))
    return ffi::Error::InvalidArgument("remus_cascade: the buffers hold different numbers of vehicles");
  if (static_cast<int64_t>(noise.element_count()) < 3 * c.steps)
    return ffi::Error::InvalidArgument("remus_cascade: the noise holds fewer than 3 values per step");
  const auto type = plant.element_type();
  bool done = false;
  if (type == ffi::DataType::F32) {
    done = dispatch<float>(c.np, c.nd, c.nm, c.taps, k, c, plant.typed_data<float>(), control.typed_data<float>(),
                           tangent ? tangent->typed_data<float>() : nullptr, noise.typed_data<float>(), vehicles,
                           costs->typed_data<float>(), dcosts ? (*dcosts)->typed_data<float>() : nullptr);
  } else if (type == ffi::DataType::F64) {
    done = dispatch<double>(c.np, c.nd, c.nm, c.taps, k, c, plant.typed_data<double>(), control.typed_data<double>(),
                            tangent ? tangent->typed_data<double>() : nullptr, noise.typed_data<double>(), vehicles,
                            costs->typed_data<double>(), dcosts ? (*dcosts)->typed_data<double>() : nullptr);
  } else {
    return ffi::Error::InvalidArgument("remus_cascade: only float32 and float64 are supported");
  }
  if (!done) return ffi::Error::InvalidArgument("remus_cascade: this controller shape, tap count or direction count "
                                                "has no compiled kernel");
  return ffi::Error::Success();
}

ffi::Error primal(ffi::AnyBuffer plant, ffi::AnyBuffer control, ffi::AnyBuffer noise,
                  ffi::Result<ffi::AnyBuffer> costs, Config c) {
  return run(c, 0, plant, control, nullptr, noise, costs, nullptr);
}

ffi::Error tangents(ffi::AnyBuffer plant, ffi::AnyBuffer control, ffi::AnyBuffer tangent, ffi::AnyBuffer noise,
                    ffi::Result<ffi::AnyBuffer> costs, ffi::Result<ffi::AnyBuffer> dcosts, Config c) {
  auto dims = tangent.dimensions();
  const int64_t k = dims.size() >= 2 ? dims[dims.size() - 2] : 0;
  return run(c, k, plant, control, &tangent, noise, costs, &dcosts);
}

}  // namespace

XLA_FFI_REGISTER_STRUCT_ATTR_DECODING(
    Config, xla::ffi::StructMember<int64_t>("steps"), xla::ffi::StructMember<int64_t>("delay"),
    xla::ffi::StructMember<double>("ref_amp"), xla::ffi::StructMember<int64_t>("ref_index"),
    xla::ffi::StructMember<double>("ref_step"),    xla::ffi::StructMember<double>("pitch_amp"), xla::ffi::StructMember<int64_t>("pitch_index"),
    xla::ffi::StructMember<double>("depth_amp"), xla::ffi::StructMember<int64_t>("depth_index"),
    xla::ffi::StructMember<double>("fin_limit"), xla::ffi::StructMember<double>("rate_bound"),
    xla::ffi::StructMember<double>("pitch_limit"), xla::ffi::StructMember<double>("coupling"),
    xla::ffi::StructMember<double>("dt"), xla::ffi::StructMember<double>("fold_limit"),
    xla::ffi::StructMember<bool>("settle"), xla::ffi::StructMember<double>("settle_from"),
    xla::ffi::StructMember<int64_t>("np"), xla::ffi::StructMember<int64_t>("nd"),
    xla::ffi::StructMember<int64_t>("nm"), xla::ffi::StructMember<int64_t>("taps"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(RemusCascade, primal,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Ret<ffi::AnyBuffer>()
                                  .Attrs<Config>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(RemusCascadeTangents, tangents,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Ret<ffi::AnyBuffer>()
                                  .Ret<ffi::AnyBuffer>()
                                  .Attrs<Config>());
