#include "core/util/crc32.h"

#include <zlib.h>

namespace rigloc {

// zlib's (Debian's libz, already linked through OpenCV and Ceres' dependencies); the same
// polynomial and conditioning as the hand-written table it replaced, so map files are unchanged.
uint32_t Crc32(uint32_t crc, const void* data, size_t size) {
  return static_cast<uint32_t>(crc32_z(crc, static_cast<const Bytef*>(data), size));
}

}  // namespace rigloc
