// The native float32 rate of one core: independent fused multiply-add chains on one SIMD
// register each, so the FMA units never wait on a result. benchmarks/roofline.py compiles it
// with the flags the native kernel is built with and runs one copy per core.
//
// Usage: fma_probe PASSES  ->  prints flop/s
#include <chrono>
#include <cstdio>
#include <cstdlib>

// The register width and count of the target, as remus_jax/kernel_common.h picks them: 32 zmm registers
// of 64 bytes with AVX-512, 16 ymm of 32 with AVX, 16 xmm of 16 otherwise. The chains fill most of
// them (two more hold the operands), enough to cover the FMA latency on both FMA ports.
#if defined(__AVX512F__)
constexpr int kVectorBytes = 64, kChains = 16;
#elif defined(__AVX__)
constexpr int kVectorBytes = 32, kChains = 12;
#else
constexpr int kVectorBytes = 16, kChains = 12;
#endif
typedef float V __attribute__((vector_size(kVectorBytes)));

int main(int argc, char** argv) {
  const long passes = argc > 1 ? std::atol(argv[1]) : 100000000;
  V acc[kChains];
  for (int i = 0; i < kChains; ++i) acc[i] = V{} + 1.0f + 0.001f * i;
  const V a = V{} + 0.999999f, b = V{} + 1e-7f;
  const auto start = std::chrono::steady_clock::now();
  for (long p = 0; p < passes; ++p)
    for (int i = 0; i < kChains; ++i) acc[i] = acc[i] * a + b;
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  float sum = 0.0f;
  for (int i = 0; i < kChains; ++i) sum += acc[i][0];
  const double flops = 2.0 * kChains * (sizeof(V) / sizeof(float)) * passes;
  std::printf("%.6g %g\n", flops / seconds, sum);
  return 0;
}
