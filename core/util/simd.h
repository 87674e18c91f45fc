// Dot products of one 128-D float vector with many, the inner loop of word assignment.
// An AVX2+FMA kernel is selected at run time when the CPU has it (function-level target
// attributes in a translation unit without Eigen, so the rest of the build keeps the baseline
// x86-64 flags that Debian's OpenGV and Ceres need); otherwise a portable loop.
#pragma once

#include <cstddef>
#include <cstdint>

namespace rigloc {

// out[i] = dot(query, rows + 128 * i) for i < n. `rows` is row-major, 128 floats per row.
void DotProducts128(const float* query, const float* rows, size_t n, float* out);

// out[i] = dot(query, rows + 128 * i) in exact integer arithmetic (int16 inputs, int32 sums):
// half the bytes of the float kernel per row, for word assignment with integer descriptors.
void DotProducts128I16(const int16_t* query, const int16_t* rows, size_t n, int32_t* out);

// Whether the AVX2 kernel is in use (for benchmarks and logs).
bool HasAvx2Kernel();

}  // namespace rigloc
