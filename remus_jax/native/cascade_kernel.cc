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

#include "kernel_common.h"

namespace {

// The control vector's three blocks, in order: the pitch controller, the depth controller with its
// windup gains, and the IMC model. A tangent direction that is zero on a whole block (the pitch
// controller's, for a change of the depth loop's knob alone) skips that block's forcing.
enum Block { kPitch, kDepth, kModel, kBlocks };

// The most delayed-command taps a call may have (remus_jax.native.MAX_TAPS). The tap count is read at
// run time: one compiled loop serves every delay, and a whole-step delay (one tap) skips the taps' loops.
constexpr int kMaxTaps = 5;

// history[1 .. shifts - 1] = history[0 .. shifts - 2], for a run-time `shifts` of at most H: a loop of
// fixed length, which the compiler unrolls, where a run-time one became a call to memmove every step
// (and, the vector registers being the caller's to save, spilled them all).
template <int H, typename V>
inline void shift_history(V* history, int shifts) {
  for (int i = H - 1; i > 0; --i)
    if (i < shifts) history[i] = history[i - 1];
}

// One register of W vehicles through the whole run, with K tangent directions and `taps` taps.
template <typename T, int NP, int ND, int NM, int K>
void run_group(const Config& c, const T* plant, const T* control, const T* tangent, const T* noise, int64_t first,
               int64_t count, T* costs_out, T* dcosts_out) {
  using V = typename Lanes<T>::V;
  using I = typename Lanes<T>::I;
  constexpr int W = sizeof(V) / sizeof(T);
  using Lay = Layout<NP, ND, NM>;
  const int taps = int(c.taps), PV = 13 + 3 * taps;
  constexpr int PC = Lay::size, H = kMaxTaps - 1;
  constexpr int KK = K > 0 ? K : 1, NP1 = NP > 0 ? NP : 1, ND1 = ND > 0 ? ND : 1, NM1 = NM > 0 ? NM : 1;
  V P[13 + 3 * kMaxTaps], C[PC], dC[KK][PC];
  load_lanes(P, plant, PV, PV, first, count);
  // The plant's rows by name: Phi (3x3), the first tap's Gamma, the later taps', Gamma_d, U.
  V Phi[9], G0[3], Gd[3], Gtap[H > 0 ? H : 1][3];
  for (int i = 0; i < 9; ++i) Phi[i] = P[i];
  for (int i = 0; i < 3; ++i) G0[i] = P[9 + i], Gd[i] = P[9 + 3 * taps + i];
  for (int tap = 1; tap < taps; ++tap)
    for (int i = 0; i < 3; ++i) Gtap[tap - 1][i] = P[9 + 3 * tap + i];
  const int shifts = taps - 1;  // the applied fins the taps after the first still need
  load_lanes(C, control, PC, PC, first, count);
  for (int j = 0; j < K; ++j) load_lanes(dC[j], tangent + j * PC, PC, K * PC, first, count);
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

  V x[3] = {}, pc[NP1] = {}, dc[ND1] = {}, m[NM1] = {}, hist[H] = {}, acc[kCosts], saturated = {};
  V tx[KK][3] = {}, tpc[KK][NP1] = {}, tdc[KK][ND1] = {}, tm[KK][NM1] = {}, thist[KK][H] = {};
  V tacc[KK][kCosts] = {};
  fold_init(acc, c.settle);
  const V zero = V{};
  const FoldConstants<T> fold(c);
  const T dt = fold.dt, inverse_band = fold.inverse_band;
  const V fin_limit = zero + T(c.fin_limit), rate_bound = zero + T(c.rate_bound);
  const V pitch_limit = zero + T(c.pitch_limit), bound = zero + T(kStateBound);
  const T coupling = T(c.coupling);
  const bool delayed = n > 0, rate_limited = c.rate_bound < INFINITY;
  const bool fin_limited = c.fin_limit < INFINITY, pitch_limited = c.pitch_limit < INFINITY;
  const V U = P[12 + 3 * taps];
  // The pitch command limit as a bound on theta_d: times |w| for a weighted pitch loop (Cascade.pitch_weight).
  const V weight_sign = sign_weight(C[Lay::pW]);
  const V demand_limit = pitch_limited ? pitch_limit * abs_value<V, I>(C[Lay::pW]) : pitch_limit;

  int64_t position = 0;  // k mod n, counted rather than divided
  for (int64_t k = 0; k < c.steps; ++k, position = position + 1 < n ? position + 1 : 0) {
    const Signals<T> sig = signals_at(c, noise, k);
    const T z_d = sig.z_d, d = sig.d, d1 = sig.d1, t = sig.t;
    const bool in_tail = sig.in_tail;
    V* slot = ring.data() + position * (1 + K);

    const V q = x[0], z = x[1], theta = x[2];
    const V z_meas = z + d1 + sig.n_z;
    const V depth_rate = -U * (theta + coupling * d);
    const V e_seen = z_d - z_meas;
    const V q_meas = q + sig.n_q;
    const V pitch_output = theta + d + sig.n_theta;
    const CascadeStep<V, NP, ND> cs =
        cascade_step<NP, ND, NM>(C, pc, dc, m, e_seen, depth_rate, pitch_output, q_meas, demand_limit, saturated);
    const V theta_d_raw = cs.theta_d_raw, limited = cs.limited, e_theta = cs.e_theta, seen = cs.seen;
    const V command = cs.command;
    // The delay line and the actuator.
    const V raw = delayed ? slot[0] : command;
    const V last = hist[0];
    const Actuator<V> actuator = limit_fin(raw, last, fin_limit, rate_bound, rate_limited);
    const V change = actuator.change, applied = actuator.applied;
    V mnext[NM1];
    model_step<NP, ND, NM>(C, m, applied - raw, mnext);
    // The plant.
    V xraw[3], xnext[3];
    for (int i = 0; i < 3; ++i) {
      V s = row_dot<3>(Phi, 3 * i, x) + G0[i] * applied + Gd[i] * d;
      for (int tap = 1; tap < taps; ++tap) s = s + Gtap[tap - 1][i] * hist[tap - 1];
      xraw[i] = s;
      xnext[i] = clip_value(s, -bound, bound);
    }
    const FoldTerms<V> terms = fold_terms<V, I>(fold, z_d - (z + d1), command, applied, last, e_theta, theta, q);
    const V e_z = terms.e_z, fin = terms.fin, magnitude = terms.magnitude, excess = terms.excess;
    const V at_limit = terms.at_limit, fin_rate = terms.fin_rate, abs_theta = terms.abs_theta, abs_q = terms.abs_q;
    const V pitch_peak = terms.pitch_peak;

    // Tangents, one direction at a time: the same recursion, differentiated (the plant's tangents are
    // zero). The step's derivative weights and the fold's gradients are computed once, here, for all.
    if constexpr (K > 0) {
      const V one = zero + 1;
      const V w_limited = pitch_limited ? clip_weight<V, I>(theta_d_raw, demand_limit) : one;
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
        V t_limited = w_limited * t_theta_d;
        // On the bound, the bound's own tangent: pitch_limit sign(w) times the weight's.
        if (pitch_limited && on[kPitch])
          t_limited = t_limited + (one - w_limited) * sign_weight(theta_d_raw) * pitch_limit * weight_sign * dc_t[Lay::pW];
        for (int i = 0; i < ND; ++i) tdnext[i] = tdnext[i] + C[Lay::dW + i] * (t_limited - t_theta_d);
        if (on[kDepth])
          for (int i = 0; i < ND; ++i) tdnext[i] = tdnext[i] + dc_t[Lay::dW + i] * (limited - theta_d_raw);
        // A held state keeps its tangent too (the hold's weight is a constant to the gradient).
        for (int i = 0; i < ND; ++i) tdnext[i] = tdnext[i] + C[Lay::dH + i] * saturated * (tdc[jt][i] - tdnext[i]);
        V t_e_theta = t_limited - C[Lay::pW] * ttheta;
        if (on[kPitch]) t_e_theta = t_e_theta - dc_t[Lay::pW] * pitch_output;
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
        for (int i = 0; i < NP; ++i) tpnext[i] = tpnext[i] + C[Lay::pH + i] * saturated * (tpc[jt][i] - tpnext[i]);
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
          V s = row_dot<3>(Phi, 3 * i, tx[jt]) + G0[i] * t_applied;
          for (int tap = 1; tap < taps; ++tap) s = s + Gtap[tap - 1][i] * thist[jt][tap - 1];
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
        shift_history<H>(thist[jt], shifts);
        thist[jt][0] = t_applied;
      }
    }

    // Advance the primal.
    fold_accumulate(acc, terms, applied, t, dt, in_tail, terms.e_z);
    slot[0] = command;
    for (int i = 0; i < 3; ++i) x[i] = xnext[i];
    for (int i = 0; i < NP; ++i) pc[i] = cs.pnext[i];
    for (int i = 0; i < ND; ++i) dc[i] = cs.dnext[i];
    for (int i = 0; i < NM; ++i) m[i] = mnext[i];
    shift_history<H>(hist, shifts);
    hist[0] = applied;
    saturated = hold_weight<T, V, I>(applied, raw);
  }
  store_costs(acc, costs_out, first, count);
  for (int64_t l = 0; l < count; ++l)
    for (int j = 0; j < K; ++j)
      for (int i = 0; i < kCosts; ++i) dcosts_out[((first + l) * K + j) * kCosts + i] = tacc[j][i][l];
}

template <typename T, int NP, int ND, int NM, int K>
void run_all(const Config& c, const T* plant, const T* control, const T* tangent, const T* noise, int64_t vehicles,
             T* costs, T* dcosts) {
  constexpr int W = sizeof(typename Lanes<T>::V) / sizeof(T);
  for_each_group(vehicles, W, c.threads, [&](int64_t first, int64_t count) {
    run_group<T, NP, ND, NM, K>(c, plant, control, tangent, noise, first, count, costs, dcosts);
  });
}

template <typename T, int NP, int ND, int NM>
bool dispatch_k(int64_t taps, int64_t k, const Config& c, const T* plant, const T* control, const T* tangent,
                const T* noise, int64_t vehicles, T* costs, T* dcosts) {
  if (taps < 1 || taps > kMaxTaps) return false;
  switch (k) {
    case 0: run_all<T, NP, ND, NM, 0>(c, plant, control, tangent, noise, vehicles, costs, dcosts); return true;
    case 1: run_all<T, NP, ND, NM, 1>(c, plant, control, tangent, noise, vehicles, costs, dcosts); return true;
    case 2: run_all<T, NP, ND, NM, 2>(c, plant, control, tangent, noise, vehicles, costs, dcosts); return true;
    case 3: run_all<T, NP, ND, NM, 3>(c, plant, control, tangent, noise, vehicles, costs, dcosts); return true;
    default: return false;
  }
}

// The controller shapes of remus_jax.controllers: H2 with and without its IMC model, the dynamic
// controllers of order 4 and 2, the PD on the error and the first-order dynamic one (one state) and the
// PD on the measured rate (none). Keep in step with
// remus_jax.native.SHAPES.
template <typename T>
bool dispatch(int64_t np, int64_t nd, int64_t nm, int64_t taps, int64_t k, const Config& c, const T* plant,
              const T* control, const T* tangent, const T* noise, int64_t vehicles, T* costs, T* dcosts) {
  if (np == 2 && nd == 3 && nm == 2)
    return dispatch_k<T, 2, 3, 2>(taps, k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
  if (np == 2 && nd == 3 && nm == 0)
    return dispatch_k<T, 2, 3, 0>(taps, k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
  if (np == 4 && nd == 0 && nm == 0)
    return dispatch_k<T, 4, 0, 0>(taps, k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
  if (np == 2 && nd == 0 && nm == 0)
    return dispatch_k<T, 2, 0, 0>(taps, k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
  if (np == 1 && nd == 0 && nm == 0)
    return dispatch_k<T, 1, 0, 0>(taps, k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
  if (np == 0 && nd == 0 && nm == 0)
    return dispatch_k<T, 0, 0, 0>(taps, k, c, plant, control, tangent, noise, vehicles, costs, dcosts);
  return false;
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

// What the build assumed of the CPU, for remus_jax.native to check against the one it runs on: the SIMD
// register width in bytes and the instruction set it needs (a flag of /proc/cpuinfo).
extern "C" int remus_kernel_vector_bytes() { return kVectorBytes; }
extern "C" const char* remus_kernel_isa() {
#if defined(__AVX512F__)
  return "avx512f";
#elif defined(__AVX2__)
  return "avx2";
#elif defined(__AVX__)
  return "avx";
#else
  return "sse2";
#endif
}
