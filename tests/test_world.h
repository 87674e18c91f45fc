// The small synthetic test world (a 300 m loop, two conditions) with its map, built once per build
// and shared by the test processes (<build>/test_cache, emptied by the rigloc_test_cache target in
// tests/CMakeLists.txt when a library the data is made with changes).
#pragma once

#include <functional>
#include <string>

#include "core/map/map.h"
#include "core/sim/world.h"

namespace rigloc::test {

// Options of the small test world: a 300 m loop, sparse mapping, two conditions.
SimOptions SmallWorldOptions();

struct SmallWorld {
  std::string folder;  // holds map/, queries/, map.rlm
  std::string map_path;
  SimWorld world;
  Map map;
};
// Simulated, written and mapped once; under CTest (RIGLOC_BIN_DIR set) once per build for all
// test processes, which read it from <build>/test_cache.
const SmallWorld& GetSmallWorld();

// A folder `build` fills once (called with the empty folder), shared like the small world:
// under CTest in <build>/test_cache/NAME (or RIGLOC_TEST_CACHE's), built under a lock by the
// first process that asks and marked complete last; otherwise a temporary folder. Read it, or
// copy it before changing it.
std::string CachedFolder(const std::string& name, const std::function<void(const std::string&)>& build);

}  // namespace rigloc::test
