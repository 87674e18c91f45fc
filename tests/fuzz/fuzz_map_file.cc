// The map file reader (core/map/map_file.h) on arbitrary bytes. A map that is accepted must be
// usable: its co-visibility index is built (the server's next step after loading), from its
// stored neighbour lists too.
#include "core/map/map_file.h"
#include "core/map/map_index.h"
#include "core/util/error.h"
#include "tests/fuzz/fuzz_support.h"

std::vector<std::string> RiglocFuzzSeeds() {
  return {rigloc::SerializeMap(rigloc::fuzz::GetTinyWorld().map)};
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  try {
    const rigloc::Map map =
        rigloc::DeserializeMap(std::string(reinterpret_cast<const char*>(data), size), "fuzz.rlm");
    rigloc::BuildMapIndex(map, 20, 1);
    // The stored neighbour lists (section NBRS), as a server loading the map uses them.
    if (map.stored_num_neighbors > 0) rigloc::BuildMapIndex(map, map.stored_num_neighbors, 1);
  } catch (const rigloc::InputError&) {
  }
  return 0;
}
