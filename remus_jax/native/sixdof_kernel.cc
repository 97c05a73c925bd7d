// The delayed cascade flying Prestero's nonlinear 6-DOF REMUS (remus_jax.plants.flying.rollout), folded
// into its running costs, as an XLA FFI kernel for the CPU, with forward tangents of the control
// vector by central differences of the same recursion in float64 (`difference_tangents`).
//
// Same recursion as the lax.scan reference, step for step, in the same order of operations
// (remus_jax.plants.sixdof.forces, kinematics, remus_jax.integrate.rk4); as in cascade_kernel.cc, a
// group of vehicles, one SIMD register per signal, keeps its 12 states in registers for the
// whole run instead of streaming the batch's state through memory at every step.
//
// Buffers (leading dimensions of every argument are flattened into vehicles):
//   plant    (..., 108)  the 44 coefficients (remus_jax.plants.sixdof.COEFFICIENT_NAMES order), the 14
//                        rigid-body values (SixDofParams' field order), the inverse mass matrix
//                        (6x6, row-major), the trim state (12) and fins (2)
//   control  (..., Pc)   as cascade_kernel.cc
//   noise    (steps, 3)  n_z, n_theta, n_q (zeros without noise)
//   tangent  (..., K, Pc) (remus_sixdof_tangents only) tangents of `control`
//   costs    (..., 13)   RunningCosts, in its field order
//   dcosts   (..., K, 13) (remus_sixdof_tangents only)

#include "kernel_common.h"

namespace {

// Offsets in a vehicle's row of the plant buffer.
enum Coefficient {
  X_uu, X_udot, X_wq, X_qq, X_vr, X_rr,
  Y_vv, Y_rr, Y_uv, Y_vdot, Y_rdot, Y_ur, Y_wp, Y_pq, Y_uudr,
  Z_ww, Z_qq, Z_uw, Z_wdot, Z_qdot, Z_uq, Z_vp, Z_rp, Z_uuds,
  K_pp, K_pdot,
  M_ww, M_qq, M_uw, M_wdot, M_qdot, M_uq, M_vp, M_rp, M_uuds,
  N_vv, N_rr, N_uv, N_vdot, N_rdot, N_ur, N_wp, N_pq, N_uudr,
  // rigid body
  R_m, R_W, R_B, R_x_g, R_y_g, R_z_g, R_x_b, R_y_b, R_z_b, R_I_xx, R_I_yy, R_I_zz, R_X_prop, R_K_prop,
  INVERSE_MASS, TRIM_STATE = INVERSE_MASS + 36, TRIM_INPUTS = TRIM_STATE + 12, PLANT_SIZE = TRIM_INPUTS + 2
};

// sin and cos: reduction by pi/2 in three parts (Cody and Waite), then Cephes' polynomials on
// [-pi/4, pi/4], within an ulp or two of the libm values.
inline void sincos_lanes(Lanes<float>::V x, Lanes<float>::V& s, Lanes<float>::V& c) {
  using L = Lanes<float>;
  using V = L::V;
  const V n = (x * 0.636619772367581343f + L::magic) - L::magic;
  const V r = ((x - n * 1.5703125f) - n * 4.837512969970703125e-4f) - n * 7.54978995489188216e-8f;
  const V z = r * r;
  const V sine = ((-1.9515295891e-4f * z + 8.3321608736e-3f) * z - 1.6666654611e-1f) * z * r + r;
  const V cosine = ((2.443315711809948e-5f * z - 1.388731625493765e-3f) * z + 4.166664568298827e-2f) * z * z -
                   0.5f * z + 1.0f;
  const L::I quadrant = __builtin_convertvector(n, L::I);
  const L::I swap = (quadrant & 1) != 0;
  const V sin_r = swap ? cosine : sine, cos_r = swap ? sine : cosine;
  s = (quadrant & 2) != 0 ? -sin_r : sin_r;
  c = ((quadrant + 1) & 2) != 0 ? -cos_r : cos_r;
}

inline void sincos_lanes(Lanes<double>::V x, Lanes<double>::V& s, Lanes<double>::V& c) {
  using L = Lanes<double>;
  using V = L::V;
  const V n = (x * 0.63661977236758134308 + L::magic) - L::magic;
  const V r = ((x - n * 1.57079632673412561417e+00) - n * 6.07710050630396597660e-11) - n * 2.02226624879595063154e-21;
  const V z = r * r;
  V ps = V{} + 1.58962301576546568060e-10;
  for (double k : {-2.50507477628578072866e-8, 2.75573136213857245213e-6, -1.98412698295895385996e-4,
                   8.33333333332211858878e-3, -1.66666666666666307295e-1})
    ps = ps * z + k;
  V pc = V{} - 1.13585365213876817300e-11;
  for (double k : {2.08757008419747316778e-9, -2.75573141792967388112e-7, 2.48015872888517045348e-5,
                   -1.38888888888730564116e-3, 4.16666666666665929218e-2})
    pc = pc * z + k;
  const V sine = r + r * z * ps;
  const V cosine = 1.0 - 0.5 * z + z * z * pc;
  const L::I quadrant = __builtin_convertvector(n, L::I);
  const L::I swap = (quadrant & 1) != 0;
  const V sin_r = swap ? cosine : sine, cos_r = swap ? sine : cosine;
  s = (quadrant & 2) != 0 ? -sin_r : sin_r;
  c = ((quadrant + 1) & 2) != 0 ? -cos_r : cos_r;
}

// dx/dt of the 12-state REMUS (remus_jax.plants.sixdof.derivative): forces, the inverse mass, kinematics.
template <typename V, typename I>
inline void derivative(const V* P, const V* x, V delta_s, V delta_r, V* dx) {
  const V u = x[0], v = x[1], w = x[2], p = x[3], q = x[4], r = x[5];
  V s_phi, c_phi, s_theta, c_theta, s_psi, c_psi;
  sincos_lanes(x[9], s_phi, c_phi);
  sincos_lanes(x[10], s_theta, c_theta);
  sincos_lanes(x[11], s_psi, c_psi);
  const V m = P[R_m], W = P[R_W], B = P[R_B], x_g = P[R_x_g], y_g = P[R_y_g], z_g = P[R_z_g];
  const V x_b = P[R_x_b], y_b = P[R_y_b], z_b = P[R_z_b];
  const V abs_u = abs_value<V, I>(u), abs_v = abs_value<V, I>(v), abs_w = abs_value<V, I>(w);
  const V abs_p = abs_value<V, I>(p), abs_q = abs_value<V, I>(q), abs_r = abs_value<V, I>(r);
  V X = -(W - B) * s_theta + P[X_uu] * u * abs_u + P[X_wq] * w * q + P[X_qq] * q * q + P[X_vr] * v * r +
        P[X_rr] * r * r + P[R_X_prop];
  V Y = (W - B) * c_theta * s_phi + P[Y_vv] * v * abs_v + P[Y_rr] * r * abs_r + P[Y_ur] * u * r +
        P[Y_wp] * w * p + P[Y_pq] * p * q + P[Y_uv] * u * v + P[Y_uudr] * u * u * delta_r;
  V Z = (W - B) * c_theta * c_phi + P[Z_ww] * w * abs_w + P[Z_qq] * q * abs_q + P[Z_uq] * u * q +
        P[Z_vp] * v * p + P[Z_rp] * r * p + P[Z_uw] * u * w + P[Z_uuds] * u * u * delta_s;
  V K = -(y_g * W - y_b * B) * c_theta * c_phi - (z_g * W - z_b * B) * c_theta * s_phi + P[K_pp] * p * abs_p +
        P[R_K_prop];
  V M = -(z_g * W - z_b * B) * s_theta - (x_g * W - x_b * B) * c_theta * c_phi + P[M_ww] * w * abs_w +
        P[M_qq] * q * abs_q + P[M_uq] * u * q + P[M_vp] * v * p + P[M_rp] * r * p + P[M_uw] * u * w +
        P[M_uuds] * u * u * delta_s;
  V N = -(x_g * W - x_b * B) * c_theta * s_phi - (y_g * W - y_b * B) * s_theta + P[N_vv] * v * abs_v +
        P[N_rr] * r * abs_r + P[N_ur] * u * r + P[N_wp] * w * p + P[N_pq] * p * q + P[N_uv] * u * v +
        P[N_uudr] * u * u * delta_r;
  // The rigid body's terms without accelerations, moved to the right-hand side.
  const V I_xx = P[R_I_xx], I_yy = P[R_I_yy], I_zz = P[R_I_zz];
  X = X - m * (-v * r + w * q - x_g * (q * q + r * r) + y_g * p * q + z_g * p * r);
  Y = Y - m * (-w * p + u * r - y_g * (r * r + p * p) + z_g * q * r + x_g * q * p);
  Z = Z - m * (-u * q + v * p - z_g * (p * p + q * q) + x_g * r * p + y_g * r * q);
  K = K - ((I_zz - I_yy) * q * r + m * (y_g * (-u * q + v * p) - z_g * (-w * p + u * r)));
  M = M - ((I_xx - I_zz) * r * p + m * (z_g * (-v * r + w * q) - x_g * (-u * q + v * p)));
  N = N - ((I_yy - I_xx) * p * q + m * (x_g * (-w * p + u * r) - y_g * (-v * r + w * q)));
  // nu_dot = inverse mass times the forces (remus_jax.linalg.matvec: column by column).
  const V F[6] = {X, Y, Z, K, M, N};
  for (int i = 0; i < 6; ++i) {
    V s = V{};
    for (int j = 0; j < 6; ++j) s = s + P[INVERSE_MASS + 6 * i + j] * F[j];
    dx[i] = s;
  }
  // Kinematics: the body velocity turned by roll, then pitch, then yaw; the Euler angles' rates.
  const V v_roll = c_phi * v - s_phi * w;
  const V w_roll = s_phi * v + c_phi * w;
  const V u_pitch = c_theta * u + s_theta * w_roll;
  dx[6] = c_psi * u_pitch - s_psi * v_roll;
  dx[7] = s_psi * u_pitch + c_psi * v_roll;
  dx[8] = -s_theta * u + c_theta * w_roll;
  const V turn = s_phi * q + c_phi * r;
  const V secant = 1.0 / c_theta;
  dx[9] = p + turn * s_theta * secant;
  dx[10] = c_phi * q - s_phi * r;
  dx[11] = turn * secant;
}

// One classical RK4 step of length h with the fins held (remus_jax.integrate.rk4_step).
template <typename V, typename I, typename T>
inline void rk4_step(const V* P, V* x, V delta_s, V delta_r, T h) {
  V k1[12], k2[12], k3[12], k4[12], y[12];
  const T half = T(0.5 * h), sixth = T(h / 6.0);
  derivative<V, I>(P, x, delta_s, delta_r, k1);
  for (int i = 0; i < 12; ++i) y[i] = x[i] + half * k1[i];
  derivative<V, I>(P, y, delta_s, delta_r, k2);
  for (int i = 0; i < 12; ++i) y[i] = x[i] + half * k2[i];
  derivative<V, I>(P, y, delta_s, delta_r, k3);
  for (int i = 0; i < 12; ++i) y[i] = x[i] + T(h) * k3[i];
  derivative<V, I>(P, y, delta_s, delta_r, k4);
  for (int i = 0; i < 12; ++i) x[i] = x[i] + sixth * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

// One register of W vehicles through the whole run (remus_jax.plants.flying.rollout's step).
template <typename T, int NP, int ND, int NM>
void fly_group(const Config& c, const T* plant, int64_t repeat, const T* control, const T* noise, int64_t first,
               int64_t count, T* costs_out) {
  using V = typename Lanes<T>::V;
  using I = typename Lanes<T>::I;
  using Lay = Layout<NP, ND, NM>;
  constexpr int PC = Lay::size, NP1 = NP > 0 ? NP : 1, ND1 = ND > 0 ? ND : 1, NM1 = NM > 0 ? NM : 1;
  V P[PLANT_SIZE], C[PC];
  load_lanes(P, plant, PLANT_SIZE, PLANT_SIZE, first, count, repeat);
  load_lanes(C, control, PC, PC, first, count);
  const int64_t n = c.delay;
  std::vector<V> ring(std::max<int64_t>(n, 1), V{});  // the pending commands, slot k mod n

  const V* x0 = P + TRIM_STATE;
  const V fin0 = P[TRIM_INPUTS], rudder0 = P[TRIM_INPUTS + 1], speed = x0[0];
  V x[12], pc[NP1] = {}, dc[ND1] = {}, m[NM1] = {}, acc[kCosts];
  for (int i = 0; i < 12; ++i) x[i] = x0[i];
  V last = fin0, saturated = V{};
  V guide_z_d = V{}, guide_fin = fin0;  // the fin-paced ramp's memory (remus_jax.loop.Guidance)
  const bool guided = c.guidance_reserve > 0;
  I tumbled = I{};
  fold_init(acc, c.settle);
  const V zero = V{};
  const FoldConstants<T> fold(c);
  const V fin_limit = zero + T(c.fin_limit), rate_bound = zero + T(c.rate_bound);
  const V pitch_limit = zero + T(c.pitch_limit), bound = zero + T(kStateBound);
  const V tumble_pitch = zero + T(c.tumble_pitch), tumble_mark = zero + T(c.tumble_mark);
  const T coupling = T(c.coupling), h = T(c.dt / c.substeps);
  const T heading_gain = T(c.heading_gain);
  const bool delayed = n > 0, rate_limited = c.rate_bound < INFINITY, heading_hold = !std::isnan(c.heading_gain);
  // The pitch command limit as a bound on theta_d: times |w| for a weighted pitch loop (Cascade.pitch_weight).
  const V demand_limit = c.pitch_limit < INFINITY ? pitch_limit * abs_value<V, I>(C[Lay::pW]) : pitch_limit;

  int64_t position = 0;  // k mod n, counted rather than divided
  for (int64_t k = 0; k < c.steps; ++k, position = position + 1 < n ? position + 1 : 0) {
    const Signals<T> sig = signals_at(c, noise, k);
    V* slot = ring.data() + position;
    const V z = x[8] - x0[8], theta = x[10] - x0[10], q = x[4];
    const V z_meas = z + sig.d1 + sig.n_z;
    const V z_d = !guided ? zero + sig.z_d
                  : k < c.ref_index ? zero
                                    : guided_reference<V, I, T>(c, guide_z_d, guide_fin, fin_limit);
    const CascadeStep<V, NP, ND> cs =
        cascade_step<NP, ND, NM>(C, pc, dc, m, z_d - z_meas, -speed * (theta + coupling * sig.d),
                                 theta + sig.d + sig.n_theta, q + sig.n_q, demand_limit, saturated);
    const V raw = fin0 + (delayed ? slot[0] : cs.command);
    const V fin = limit_fin(raw, last, fin_limit, rate_bound, rate_limited).applied;
    V mnext[NM1];
    model_step<NP, ND, NM>(C, m, fin - raw, mnext);
    // Positive rudder gives a negative yaw moment, so it turns a heading error back.
    const V rudder = heading_hold ? rudder0 + heading_gain * ((x[11] - x0[11]) + x[5]) : rudder0;
    V next[12];
    for (int i = 0; i < 12; ++i) next[i] = x[i];
    for (int64_t i = 0; i < c.substeps; ++i) rk4_step<V, I>(P, next, fin, rudder, h);
    I broken = abs_value<V, I>(clip_value(next[10], -bound, bound)) > tumble_pitch;
    for (int i = 0; i < 12; ++i) {
      next[i] = clip_value(next[i], -bound, bound);
      broken = broken | (next[i] != next[i]);  // NaN
    }
    tumbled = tumbled | broken;
    const V reported = tumbled ? tumble_mark : theta;
    const FoldTerms<V> terms = fold_terms<V, I>(fold, z_d - (z + sig.d1), fin0 + cs.command, fin, last,
                                                cs.e_theta, reported, q);
    // A paced ramp may never arrive: its settling is judged against the depth it was sent to.
    const V tail_error = guided ? terms.e_z + (T(c.ref_amp) - z_d) : terms.e_z;
    fold_accumulate(acc, terms, fin, sig.t, fold.dt, sig.in_tail, tail_error);
    // Advance: a tumbled vehicle stays frozen where it was.
    slot[0] = cs.command;
    for (int i = 0; i < 12; ++i) x[i] = tumbled ? x[i] : next[i];
    for (int i = 0; i < NP; ++i) pc[i] = cs.pnext[i];
    for (int i = 0; i < ND; ++i) dc[i] = cs.dnext[i];
    for (int i = 0; i < NM; ++i) m[i] = mnext[i];
    last = fin;
    saturated = hold_weight<T, V, I>(fin, raw);
    if (guided) {
      guide_z_d = z_d;
      guide_fin = guide_fin + T(c.guidance_filter) * (fin - guide_fin);
    }
  }
  store_costs(acc, costs_out, first, count);
}

// Every vehicle; vehicle v flies plant row v / repeat with control row v.
template <typename T, int NP, int ND, int NM>
void fly_all(const Config& c, const T* plant, int64_t repeat, const T* control, const T* noise, int64_t vehicles,
             T* costs) {
  constexpr int W = sizeof(typename Lanes<T>::V) / sizeof(T);
  for_each_group(vehicles, W, c.threads, [&](int64_t first, int64_t count) {
    fly_group<T, NP, ND, NM>(c, plant, repeat, control, noise, first, count, costs);
  });
}

// The controller shapes of remus_jax.native.SHAPES, as in cascade_kernel.cc.
template <typename T>
bool dispatch(const Config& c, const T* plant, int64_t repeat, const T* control, const T* noise, int64_t vehicles,
              T* costs) {
  if (c.np == 2 && c.nd == 3 && c.nm == 2)
    return fly_all<T, 2, 3, 2>(c, plant, repeat, control, noise, vehicles, costs), true;
  if (c.np == 2 && c.nd == 3 && c.nm == 0)
    return fly_all<T, 2, 3, 0>(c, plant, repeat, control, noise, vehicles, costs), true;
  if (c.np == 4 && c.nd == 0 && c.nm == 0)
    return fly_all<T, 4, 0, 0>(c, plant, repeat, control, noise, vehicles, costs), true;
  if (c.np == 2 && c.nd == 0 && c.nm == 0)
    return fly_all<T, 2, 0, 0>(c, plant, repeat, control, noise, vehicles, costs), true;
  if (c.np == 1 && c.nd == 0 && c.nm == 0)
    return fly_all<T, 1, 0, 0>(c, plant, repeat, control, noise, vehicles, costs), true;
  if (c.np == 0 && c.nd == 0 && c.nm == 0)
    return fly_all<T, 0, 0, 0>(c, plant, repeat, control, noise, vehicles, costs), true;
  return false;
}

// Forward tangents of the costs for tangents of the control vector, by central differences of this
// kernel's own recursion in float64 whatever the buffers' type: each direction moves the control
// vector by +-h d, h chosen so that the largest relative change of a coefficient is kDifferenceStep.
// With float64's rounding (about 1e-16 of a cost summed over the run) the difference is exact to
// about 1e-9 relative; the truncation, h^2 times the third derivative, is smaller still.
// A cost equal in both runs (an unset tail: +-inf) has tangent 0, and so has every cost of a vehicle
// that tumbles in one run and not the other (a derivative that does not exist).
constexpr double kDifferenceStep = 1e-5;
constexpr int kPeakPitch = 10;  // RunningCosts.peak_pitch, which a tumbled vehicle reports as the mark

template <typename T>
bool difference_tangents(const Config& c, const T* plant, const T* control, const T* tangent, const T* noise,
                         int64_t vehicles, int64_t k, int64_t pc, T* dcosts) {
  const int64_t runs = 2 * k;
  std::vector<double> plant64(plant, plant + vehicles * PLANT_SIZE), noise64(noise, noise + 3 * c.steps);
  std::vector<double> controls(vehicles * runs * pc), steps(vehicles * k, 0.0), out(vehicles * runs * kCosts);
  for (int64_t v = 0; v < vehicles; ++v) {
    const T* base = control + v * pc;
    double largest = 0.0;
    for (int64_t i = 0; i < pc; ++i) largest = std::max(largest, std::fabs(double(base[i])));
    const double floor = std::max(largest * 1e-3, 1e-300);
    for (int64_t j = 0; j < k; ++j) {
      const T* d = tangent + (v * k + j) * pc;
      double relative = 0.0;
      for (int64_t i = 0; i < pc; ++i) relative = std::max(relative, std::fabs(double(d[i])) / std::max(std::fabs(double(base[i])), floor));
      const double h = relative > 0 && std::isfinite(relative) ? kDifferenceStep / relative : 0.0;
      steps[v * k + j] = h;
      double* plus = controls.data() + ((v * k + j) * 2) * pc;
      double* minus = plus + pc;
      for (int64_t i = 0; i < pc; ++i) {
        plus[i] = double(base[i]) + h * double(d[i]);
        minus[i] = double(base[i]) - h * double(d[i]);
      }
    }
  }
  if (!dispatch<double>(c, plant64.data(), runs, controls.data(), noise64.data(), vehicles * runs, out.data()))
    return false;
  for (int64_t v = 0; v < vehicles; ++v)
    for (int64_t j = 0; j < k; ++j) {
      const double h = steps[v * k + j];
      const double* plus = out.data() + ((v * k + j) * 2) * kCosts;
      const double* minus = plus + kCosts;
      const bool straddles = (plus[kPeakPitch] == c.tumble_mark) != (minus[kPeakPitch] == c.tumble_mark);
      for (int i = 0; i < kCosts; ++i)
        dcosts[(v * k + j) * kCosts + i] =
            h == 0.0 || straddles || plus[i] == minus[i] ? T(0) : T((plus[i] - minus[i]) / (2.0 * h));
    }
  return true;
}

ffi::Error check(const ffi::AnyBuffer& plant, const ffi::AnyBuffer& control, const ffi::AnyBuffer& noise,
                 const ffi::AnyBuffer& costs, const Config& c) {
  const int64_t vehicles = vehicles_of(plant, 1);
  if (plant.dimensions()[plant.dimensions().size() - 1] != PLANT_SIZE)
    return ffi::Error::InvalidArgument("remus_sixdof: each vehicle's plant row must hold 108 values");
  if (vehicles_of(control, 1) != vehicles || vehicles_of(costs, 1) != vehicles)
    return ffi::Error::InvalidArgument("remus_sixdof: the buffers hold different numbers of vehicles");
  if (static_cast<int64_t>(noise.element_count()) < 3 * c.steps)
    return ffi::Error::InvalidArgument("remus_sixdof: the noise holds fewer than 3 values per step");
  if (c.substeps < 1) return ffi::Error::InvalidArgument("remus_sixdof: substeps must be >= 1");
  if (plant.element_type() != ffi::DataType::F32 && plant.element_type() != ffi::DataType::F64)
    return ffi::Error::InvalidArgument("remus_sixdof: only float32 and float64 are supported");
  return ffi::Error::Success();
}

template <typename T>
bool primal_costs(const Config& c, const ffi::AnyBuffer& plant, const ffi::AnyBuffer& control,
                  const ffi::AnyBuffer& noise, ffi::AnyBuffer& costs) {
  return dispatch<T>(c, plant.typed_data<T>(), 1, control.typed_data<T>(), noise.typed_data<T>(),
                     vehicles_of(plant, 1), costs.typed_data<T>());
}

ffi::Error fly(ffi::AnyBuffer plant, ffi::AnyBuffer control, ffi::AnyBuffer noise, ffi::Result<ffi::AnyBuffer> costs,
               Config c) {
  ffi::Error error = check(plant, control, noise, *costs, c);
  if (!error.success()) return error;
  const bool done = plant.element_type() == ffi::DataType::F32 ? primal_costs<float>(c, plant, control, noise, *costs)
                                                               : primal_costs<double>(c, plant, control, noise, *costs);
  if (!done) return ffi::Error::InvalidArgument("remus_sixdof: this controller shape has no compiled kernel");
  return ffi::Error::Success();
}

// The costs, and their tangents (..., K, 13) for control tangents (..., K, Pc) by `difference_tangents`.
ffi::Error fly_tangents(ffi::AnyBuffer plant, ffi::AnyBuffer control, ffi::AnyBuffer tangent, ffi::AnyBuffer noise,
                        ffi::Result<ffi::AnyBuffer> costs, ffi::Result<ffi::AnyBuffer> dcosts, Config c) {
  ffi::Error error = check(plant, control, noise, *costs, c);
  if (!error.success()) return error;
  const int64_t vehicles = vehicles_of(plant, 1);
  auto dims = tangent.dimensions();
  const int64_t k = dims.size() >= 2 ? dims[dims.size() - 2] : 0, pc = dims.size() >= 1 ? dims[dims.size() - 1] : 0;
  if (vehicles_of(tangent, 2) != vehicles || vehicles_of(*dcosts, 2) != vehicles ||
      pc != control.dimensions()[control.dimensions().size() - 1])
    return ffi::Error::InvalidArgument("remus_sixdof_tangents: the tangents do not match the controls");
  bool done;
  if (plant.element_type() == ffi::DataType::F32) {
    done = primal_costs<float>(c, plant, control, noise, *costs) &&
           difference_tangents<float>(c, plant.typed_data<float>(), control.typed_data<float>(),
                                      tangent.typed_data<float>(), noise.typed_data<float>(), vehicles, k, pc,
                                      dcosts->typed_data<float>());
  } else {
    done = primal_costs<double>(c, plant, control, noise, *costs) &&
           difference_tangents<double>(c, plant.typed_data<double>(), control.typed_data<double>(),
                                       tangent.typed_data<double>(), noise.typed_data<double>(), vehicles, k, pc,
                                       dcosts->typed_data<double>());
  }
  if (!done) return ffi::Error::InvalidArgument("remus_sixdof: this controller shape has no compiled kernel");
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(RemusSixDof, fly,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Ret<ffi::AnyBuffer>()
                                  .Attrs<Config>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(RemusSixDofTangents, fly_tangents,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Ret<ffi::AnyBuffer>()
                                  .Ret<ffi::AnyBuffer>()
                                  .Attrs<Config>());
