// The query-folder readers (core/io/query_format.h, core/io/tum.h) on arbitrary files: the first
// byte chooses the reader (rig.txt, frames.bin for 1-4 cameras, gps.txt, vio.txt, a TUM file) and
// is not part of the file.
#include "core/io/query_format.h"
#include "core/io/tum.h"
#include "core/io/binary_io.h"
#include "core/util/error.h"
#include "tests/fuzz/fuzz_support.h"

namespace {

enum Reader : uint8_t { kRig, kFrames, kGps, kVio, kTum, kNumReaders };
const char* const kNames[kNumReaders] = {"rig.txt", "frames.bin", "gps.txt", "vio.txt", "groundtruth.txt"};

}  // namespace

std::vector<std::string> RiglocFuzzSeeds() {
  const auto& tiny = rigloc::fuzz::GetTinyWorld();
  const std::string folder = tiny.folder + "/queries/" + tiny.world.queries.front().condition.name;
  std::vector<std::string> seeds;
  for (uint8_t reader = 0; reader < kNumReaders; ++reader) {
    std::string file = rigloc::ReadFileBytes(folder + "/" + kNames[reader]);
    if (reader == kFrames) {
      // Two frames are enough to start from.
      const rigloc::QueryTraversal traversal = rigloc::ReadQueryTraversal(folder);
      const std::vector<rigloc::RigFrame> two(traversal.frames.begin(), traversal.frames.begin() + 2);
      const std::string path = rigloc::fuzz::ScratchFile("seed-frames.bin", "");
      rigloc::WriteRigFrames(path, traversal.rig.cameras.size(), two);
      file = rigloc::ReadFileBytes(path);
    } else if (file.size() > 4096) {
      file.resize(file.rfind('\n', 4096) + 1);  // whole lines
    }
    // frames.bin: the first byte also says how many cameras the reader expects.
    const size_t cameras = tiny.world.rig.cameras.size();
    const uint8_t first = reader == kFrames ? reader + kNumReaders * (cameras - 1) : reader;
    seeds.push_back(std::string(1, static_cast<char>(first)) + file);
  }
  return seeds;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const uint8_t reader = data[0] % kNumReaders;
  const std::string path = rigloc::fuzz::ScratchFile(
      kNames[reader], std::string(reinterpret_cast<const char*>(data) + 1, size - 1));
  try {
    switch (reader) {
      case kRig: {
        const rigloc::RigCalibration rig = rigloc::ReadRigCalibration(path);
        rig.Check(path);
        break;
      }
      case kFrames:
        rigloc::ReadRigFrames(path, 1 + (data[0] / kNumReaders) % 4);
        break;
      case kGps:
        rigloc::ReadGpsPriors(path);
        break;
      case kVio:
        rigloc::ReadVioMotions(path);
        break;
      default:
        rigloc::ReadTumFile(path);
    }
  } catch (const rigloc::InputError&) {
  }
  return 0;
}
