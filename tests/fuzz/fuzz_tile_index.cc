// The tile index reader (core/map/tiles.h, docs/FORMATS.md "Tile directory") on arbitrary
// files: a tiles.txt either reads into an index that passes its own check and whose tile
// selection answers, or is refused with InputError.
#include <cmath>

#include "core/map/tiles.h"
#include "core/util/error.h"
#include "tests/fuzz/fuzz_support.h"

std::vector<std::string> RiglocFuzzSeeds() {
  return {
      "rigloc-tiles 1\ntile_size 500\nmargin 60\ngeo_origin 1.299500000 103.787200000 15.000\n"
      "tile -1 0 tile_x-1_y0.rlm 12453 10324449 cb599eb1\ntile 0 0 tile_x0_y0.rlm 12789 10086469 50d3e14b\n",
      "# a comment\nrigloc-tiles 1\ntile_size 100\nmargin 0\ngeo_origin none\ntile 3 -7 a.rlm 1 2 00000000\n",
  };
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string path =
      rigloc::fuzz::ScratchFile("tiles.txt", std::string(reinterpret_cast<const char*>(data), size));
  try {
    const rigloc::TileIndex index = rigloc::ReadTileIndex(path);
    index.Check("fuzz");
    RIGLOC_ASSERT(!index.tiles.empty() && index.tile_size >= 10 && index.margin >= 0);
    for (const size_t i : index.TilesNear({0, 0}, 1000)) RIGLOC_ASSERT(i < index.tiles.size());
    // What was read writes and reads back the same.
    const std::string again = rigloc::fuzz::ScratchFile("tiles-again.txt", "");
    rigloc::WriteTileIndex(again, index);
    const rigloc::TileIndex back = rigloc::ReadTileIndex(again);
    RIGLOC_ASSERT(back.tiles.size() == index.tiles.size() && back.tile_size == index.tile_size);
  } catch (const rigloc::InputError&) {
  }
  return 0;
}
