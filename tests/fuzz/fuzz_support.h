// Shared parts of rigloc's fuzz targets (tests/fuzz/README.md): a tiny simulated world with its
// map, built once per process, to draw seed inputs from and to localize fuzzed requests against;
// and scratch files for the readers that take a path.
//
// Every target defines LLVMFuzzerTestOneInput (libFuzzer's entry) and RiglocFuzzSeeds (valid
// inputs to start from). A target accepts InputError, the clear error every bad input must give;
// anything else (a crash, a sanitizer report, another exception) is a bug.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "core/map/map.h"
#include "core/sim/world.h"

namespace rigloc::fuzz {

struct TinyWorld {
  SimWorld world;
  Map map;
  std::string folder;  // the written world (map/sparse, map/database.db, queries/<condition>)
};
// A 100 m loop, sparse points, 64 words; simulated, written and mapped on first use.
const TinyWorld& GetTinyWorld();

// Writes `bytes` to a per-process scratch file named `name` and returns its path.
std::string ScratchFile(const std::string& name, const std::string& bytes);
// A per-process scratch folder, emptied.
std::string ScratchFolder(const std::string& name);

}  // namespace rigloc::fuzz

// Valid inputs of the target, for the seed corpus and the replay test.
std::vector<std::string> RiglocFuzzSeeds();
extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size);
