// The small synthetic test world (a 300 m loop, two conditions) with its map, built once per build
// and shared by the test processes (<build>/test_cache, emptied by the rigloc_test_cache target in
// tests/CMakeLists.txt when a library the data is made with changes).
#pragma once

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

}  // namespace rigloc::test
