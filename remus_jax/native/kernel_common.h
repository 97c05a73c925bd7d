// What the native fleet kernels share (cascade_kernel.cc: the linear depth-plane plant, with
// tangents; sixdof_kernel.cc: Prestero's 6-DOF plant): the call's attributes, SIMD registers of
// vehicles, the cascade's controllers, the actuator and the cost fold, each the same recursion as
// its lax.scan reference in the same order of operations.

#ifndef REMUS_JAX_KERNEL_COMMON_H_
#define REMUS_JAX_KERNEL_COMMON_H_

#include <algorithm>
#include <cmath>
#include <cstdint>

#include <thread>
#include <vector>

#include <pmmintrin.h>
#include <xmmintrin.h>

#include "xla/ffi/api/ffi.h"

namespace {

namespace ffi = xla::ffi;

constexpr int kCosts = 13;
constexpr double kStateBound = 1e6;
constexpr double kSaturationBand = 0.01;

// The static attributes of a call (remus_jax.native._attributes), decoded by XLA's FFI.
struct Config {
  int64_t steps, delay;
  double ref_amp;
  int64_t ref_index;
  double ref_step;  // the ramp's move per step; 0: a step
  double guidance_reserve;  // the fin reserve that paces the ramp (Scenario.guidance_reserve); 0: none
  double guidance_filter;   // dt / GUIDANCE_FILTER: the guidance's low-pass of the delivered fin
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
  // The 6-DOF plant's settings (remus_jax.plants.flying.NonlinearPlant; unused by the linear one).
  int64_t substeps;
  double heading_gain;  // NaN: the rudder held at its trim
  double tumble_pitch, tumble_mark;
  int64_t threads;  // CPU threads the call's vehicle groups are spread over (remus_jax.native.THREADS)
};

// The width of one SIMD register of the target the kernels are compiled for (`-march=native` on the
// machine that builds them): 64 bytes with AVX-512, 32 with AVX or AVX2, 16 otherwise (SSE2, the
// x86-64 baseline). A vector wider than the target's registers would be split into several, and the
// loop, which holds every signal of a group in registers, would then spill to the stack.
#if defined(__AVX512F__)
constexpr int kVectorBytes = 64;
#elif defined(__AVX__)
constexpr int kVectorBytes = 32;
#else
constexpr int kVectorBytes = 16;
#endif

// One SIMD register of vehicles (GCC vector extensions): kVectorBytes / sizeof(T) of them.
template <typename T>
struct Lanes;
template <>
struct Lanes<float> {
  typedef float V __attribute__((vector_size(kVectorBytes)));
  typedef int32_t I __attribute__((vector_size(kVectorBytes)));
  static constexpr int exponent_bias = 127, mantissa_bits = 23;
  static constexpr float magic = 12582912.0f;  // 1.5 2^23: adding and subtracting it rounds to an integer
};
template <>
struct Lanes<double> {
  typedef double V __attribute__((vector_size(kVectorBytes)));
  typedef int64_t I __attribute__((vector_size(kVectorBytes)));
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
  static constexpr int pA = 0, pB = pA + NP * NP, pC = pB + NP * 2, pD = pC + NP, pW = pD + 2;
  static constexpr int dA = pW + 1, dB = dA + ND * ND, dC = dB + ND * 2, dD = dC + ND, dW = dD + 2;
  static constexpr int dH = dW + ND, mPhi = dH + ND, mG = mPhi + NM * NM, mC = mG + NM;
  static constexpr int pH = mC + NM;  // the pitch states held while saturated (a dynamic pitch controller's)
  static constexpr int size = pH + NP;
};

// y = A x (+ y0) for a static n x n block of coefficients starting at `at`.
template <int N, typename V>
inline V row_dot(const V* coefficients, int at, const V* x) {
  V s = V{};
  for (int j = 0; j < N; ++j) s = s + coefficients[at + j] * x[j];
  return s;
}

// lanes[i][l] = values[((first + l) / repeat) * stride + i] for a group of `count` vehicles from `first`
// (`repeat` consecutive vehicles sharing one row); a short group repeats its last vehicle.
template <typename V, typename T>
inline void load_lanes(V* lanes, const T* values, int size, int64_t stride, int64_t first, int64_t count,
                       int64_t repeat = 1) {
  constexpr int W = sizeof(V) / sizeof(T);
  for (int l = 0; l < W; ++l) {
    const int64_t v = (first + std::min<int64_t>(l, count - 1)) / repeat;
    for (int i = 0; i < size; ++i) lanes[i][l] = values[v * stride + i];
  }
}

// The scenario's signals at step k: the (ramped) reference and the disturbances of
// remus_jax.simulate.reference_signal and step_signal, and the measurement noise.
template <typename T>
struct Signals {
  T z_d, d, d1, n_z, n_theta, n_q, t;
  bool in_tail;  // inside the cost fold's settling window
};

template <typename T>
inline Signals<T> signals_at(const Config& c, const T* noise, int64_t k) {
  Signals<T> s;
  s.z_d = k < c.ref_index ? T(0)
          : c.ref_step > 0 ? std::copysign(std::min(T(std::fabs(c.ref_amp)), T(c.ref_step) * T(k - c.ref_index + 1)),
                                           T(c.ref_amp))
                           : T(c.ref_amp);
  s.d = k >= c.pitch_index ? T(c.pitch_amp) : T(0);
  s.d1 = k >= c.depth_index ? T(c.depth_amp) : T(0);
  s.n_z = noise[3 * k], s.n_theta = noise[3 * k + 1], s.n_q = noise[3 * k + 2];
  s.t = T(k) * T(c.dt);
  s.in_tail = c.settle && s.t >= T(c.settle_from - 0.5 * c.dt);
  return s;
}

// The depth command of a ramp paced by the fin's reserve (remus_jax.loop.guided_reference), from the
// command issued last step and the low-passed delivered fin, for a step k at or after the ramp's start.
template <typename V, typename I, typename T>
inline V guided_reference(const Config& c, V last_z_d, V filtered_fin, V fin_limit) {
  const V zero = V{};
  const V reserve = fin_limit - abs_value<V, I>(filtered_fin);
  const V pace = clip_value(reserve / T(c.guidance_reserve), zero, zero + T(1));
  const V ramp = min_value(zero + T(std::fabs(c.ref_amp)), abs_value<V, I>(last_z_d) + T(c.ref_step) * pace);
  return c.ref_amp < 0 ? -ramp : ramp;
}

// One step of the cascade's controllers (remus_jax.controllers.cascade.Cascade.command): the depth loop,
// theta_d = C x + D [e, r] and x' = A x + B [e, r], the pitch command limit with its
// back-calculation, the depth states held while the last fin was saturated (`saturated`: 1 or 0),
// and the pitch loop on the error its IMC model corrects (its held states, too).
template <typename V, int NP, int ND>
struct CascadeStep {
  V theta_d_raw, limited, e_theta, seen, command;
  V dnext[ND > 0 ? ND : 1], pnext[NP > 0 ? NP : 1];
};

template <int NP, int ND, int NM, typename V>
inline CascadeStep<V, NP, ND> cascade_step(const V* C, const V* pc, const V* dc, const V* m, V e_seen, V depth_rate,
                                           V pitch_output, V q_meas, V pitch_limit, V saturated) {
  using Lay = Layout<NP, ND, NM>;
  CascadeStep<V, NP, ND> s;
  V theta_d = row_dot<ND>(C, Lay::dC, dc) + C[Lay::dD] * e_seen;
  for (int i = 0; i < ND; ++i)
    s.dnext[i] = row_dot<ND>(C, Lay::dA + i * ND, dc) + C[Lay::dB + 2 * i] * e_seen +
                 C[Lay::dB + 2 * i + 1] * depth_rate;
  theta_d = theta_d + C[Lay::dD + 1] * depth_rate;
  s.theta_d_raw = theta_d;
  s.limited = clip_value(theta_d, -pitch_limit, pitch_limit);  // pitch_limit: already times |pitch weight|
  for (int i = 0; i < ND; ++i) s.dnext[i] = s.dnext[i] + C[Lay::dW + i] * (s.limited - s.theta_d_raw);
  for (int i = 0; i < ND; ++i) s.dnext[i] = s.dnext[i] + C[Lay::dH + i] * saturated * (dc[i] - s.dnext[i]);
  s.e_theta = s.limited - C[Lay::pW] * pitch_output;  // the pitch weight, 1 but for the loop-gain form
  s.seen = NM > 0 ? s.e_theta + row_dot<NM>(C, Lay::mC, m) : s.e_theta;
  s.command = row_dot<NP>(C, Lay::pC, pc) + C[Lay::pD] * s.seen + C[Lay::pD + 1] * q_meas;
  for (int i = 0; i < NP; ++i)
    s.pnext[i] = row_dot<NP>(C, Lay::pA + i * NP, pc) + C[Lay::pB + 2 * i] * s.seen + C[Lay::pB + 2 * i + 1] * q_meas;
  for (int i = 0; i < NP; ++i) s.pnext[i] = s.pnext[i] + C[Lay::pH + i] * saturated * (pc[i] - s.pnext[i]);
  return s;
}

// How far the fin fell short of its command, as the held depth states' weight from 0 to 1
// (remus_jax.controllers.cascade.Cascade.applied, HOLD_BAND).
constexpr double kHoldGain = 1000.0;  // 1 / HOLD_BAND, a multiply: a divide here lengthens every step
template <typename T, typename V, typename I>
inline V hold_weight(V applied, V raw) {
  return min_value(abs_value<V, I>(applied - raw) * T(kHoldGain), V{} + T(1));
}

// The IMC model told the fin shortfall (applied minus commanded) of this step (Cascade.applied).
template <int NP, int ND, int NM, typename V>
inline void model_step(const V* C, const V* m, V shortfall, V* mnext) {
  using Lay = Layout<NP, ND, NM>;
  for (int i = 0; i < NM; ++i) mnext[i] = row_dot<NM>(C, Lay::mPhi + i * NM, m) + C[Lay::mG + i] * shortfall;
}

// The actuator (remus_jax.simulate.limit_fin): saturation, then the rate limit from the last fin.
template <typename V>
struct Actuator {
  V saturated, change, applied;
};

template <typename V>
inline Actuator<V> limit_fin(V raw, V last, V fin_limit, V rate_bound, bool rate_limited) {
  Actuator<V> a;
  a.saturated = clip_value(raw, -fin_limit, fin_limit);
  a.change = a.saturated - last;
  a.applied = rate_limited ? last + clip_value(a.change, -rate_bound, rate_bound) : a.saturated;
  return a;
}

// The cost fold (remus_jax.costs.CostFold.update): this step's terms, then their accumulation.
template <typename T>
struct FoldConstants {
  T dt, inverse_dt, fold_limit, band_low, inverse_band;
  explicit FoldConstants(const Config& c)
      : dt(T(c.dt)), inverse_dt(T(1.0 / c.dt)), fold_limit(T(c.fold_limit)),
        band_low(T(c.fold_limit - kSaturationBand * c.fold_limit)),
        inverse_band(T(1.0 / (0.25 * kSaturationBand * c.fold_limit))) {}
};

template <typename V>
struct FoldTerms {
  V e_z, error, fin, magnitude, excess, at_limit, fin_rate, e_theta, abs_theta, abs_q, pitch_peak;
};

// e_z: the depth error; command and applied: the fin commanded and applied, `last` the one before;
// theta: the pitch reported.
template <typename V, typename I, typename T>
inline FoldTerms<V> fold_terms(const FoldConstants<T>& f, V e_z, V command, V applied, V last, V e_theta, V theta,
                               V q) {
  FoldTerms<V> s;
  s.e_z = e_z, s.e_theta = e_theta;
  s.error = abs_value<V, I>(e_z), s.fin = abs_value<V, I>(command), s.magnitude = abs_value<V, I>(applied);
  s.excess = max_value(s.fin - f.fold_limit, V{});
  s.at_limit = sigmoid((s.magnitude - f.band_low) * f.inverse_band);
  s.fin_rate = (applied - last) * f.inverse_dt;
  s.abs_theta = abs_value<V, I>(theta), s.abs_q = abs_value<V, I>(q);
  s.pitch_peak = max_value(s.abs_theta, s.abs_q);
  return s;
}

template <typename V>
inline void fold_init(V* acc, bool settle) {
  for (int i = 0; i < kCosts; ++i) acc[i] = V{};
  if (settle) {
    acc[11] = V{} - INFINITY;
    acc[12] = V{} + INFINITY;
  }
}

template <typename V, typename T>
// `tail_error`: the depth error the settling window judges (s.e_z, but for a paced ramp the error to the
// depth it was sent to: remus_jax.costs.CostFold.paced_target).
inline void fold_accumulate(V* acc, const FoldTerms<V>& s, V applied, T t, T dt, bool in_tail, V tail_error) {
  acc[0] += s.e_z * s.e_z * dt;
  acc[1] += s.error * dt;
  acc[2] += t * s.error * dt;
  acc[3] += applied * applied * dt;
  acc[4] += s.excess * s.excess * dt;
  acc[5] += s.fin_rate * s.fin_rate * dt;
  acc[6] += s.at_limit * dt;
  acc[7] += s.e_theta * s.e_theta * dt;
  acc[8] = max_value(acc[8], s.fin);
  acc[9] = max_value(acc[9], s.magnitude);
  acc[10] = max_value(acc[10], s.pitch_peak);
  if (in_tail) {
    acc[11] = max_value(acc[11], tail_error);
    acc[12] = min_value(acc[12], tail_error);
  }
}

// out[(first + l) * kCosts + i] = acc[i][l] for the group's real vehicles.
template <typename V, typename T>
inline void store_costs(const V* acc, T* out, int64_t first, int64_t count) {
  for (int64_t l = 0; l < count; ++l)
    for (int i = 0; i < kCosts; ++i) out[(first + l) * kCosts + i] = acc[i][l];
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

// run(first, count) for every group of W vehicles out of `vehicles`, the groups dealt in turn to
// `threads` threads, each with denormals flushed (the flag is per thread). Groups are independent
// and write disjoint outputs.
template <typename F>
void for_each_group(int64_t vehicles, int W, int64_t threads, F run) {
  const int64_t groups = (vehicles + W - 1) / W;
  const int64_t count = std::max<int64_t>(1, std::min(threads, groups));
  auto work = [&](int64_t thread) {
    FlushDenormals flush;
    for (int64_t g = thread; g < groups; g += count) run(g * W, std::min<int64_t>(W, vehicles - g * W));
  };
  if (count == 1) return work(0);
  std::vector<std::thread> pool;
  for (int64_t t = 1; t < count; ++t) pool.emplace_back(work, t);
  work(0);
  for (std::thread& thread : pool) thread.join();
}

int64_t vehicles_of(const ffi::AnyBuffer& buffer, int trailing) {
  auto dims = buffer.dimensions();
  int64_t count = 1;
  for (size_t i = 0; i + trailing < dims.size(); ++i) count *= dims[i];
  return count;
}


}  // namespace

XLA_FFI_REGISTER_STRUCT_ATTR_DECODING(
    Config, xla::ffi::StructMember<int64_t>("steps"), xla::ffi::StructMember<int64_t>("delay"),
    xla::ffi::StructMember<double>("ref_amp"), xla::ffi::StructMember<int64_t>("ref_index"),
    xla::ffi::StructMember<double>("ref_step"), xla::ffi::StructMember<double>("guidance_reserve"),
    xla::ffi::StructMember<double>("guidance_filter"), xla::ffi::StructMember<double>("pitch_amp"),
    xla::ffi::StructMember<int64_t>("pitch_index"), xla::ffi::StructMember<double>("depth_amp"),
    xla::ffi::StructMember<int64_t>("depth_index"), xla::ffi::StructMember<double>("fin_limit"),
    xla::ffi::StructMember<double>("rate_bound"), xla::ffi::StructMember<double>("pitch_limit"),
    xla::ffi::StructMember<double>("coupling"), xla::ffi::StructMember<double>("dt"),
    xla::ffi::StructMember<double>("fold_limit"), xla::ffi::StructMember<bool>("settle"),
    xla::ffi::StructMember<double>("settle_from"), xla::ffi::StructMember<int64_t>("np"),
    xla::ffi::StructMember<int64_t>("nd"), xla::ffi::StructMember<int64_t>("nm"),
    xla::ffi::StructMember<int64_t>("taps"), xla::ffi::StructMember<int64_t>("substeps"),
    xla::ffi::StructMember<double>("heading_gain"), xla::ffi::StructMember<double>("tumble_pitch"),
    xla::ffi::StructMember<double>("tumble_mark"), xla::ffi::StructMember<int64_t>("threads"));

#endif  // REMUS_JAX_KERNEL_COMMON_H_
