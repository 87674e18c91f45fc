// CRC-32 (IEEE 802.3 polynomial, as zlib's crc32) for file sections and records.
#pragma once

#include <cstddef>
#include <cstdint>

namespace rigloc {

// Continues a running CRC: Crc32(Crc32(0, a), b) == Crc32(0, a+b).
uint32_t Crc32(uint32_t crc, const void* data, size_t size);

// Whether a stored checksum matches the computed one. Fuzz builds (tests/fuzz, the conventional
// FUZZING_BUILD_MODE_UNSAFE_FOR_PRODUCTION) accept any, so that the fuzzer gets past the
// checksums to the parsers behind them.
inline bool ChecksumMatches(uint32_t computed, uint32_t stored) {
#ifdef FUZZING_BUILD_MODE_UNSAFE_FOR_PRODUCTION
  (void)computed;
  (void)stored;
  return true;
#else
  return computed == stored;
#endif
}

}  // namespace rigloc
