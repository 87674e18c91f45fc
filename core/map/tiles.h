// City-scale maps as tiles (issue 18; docs/FORMATS.md, "Tile directory"): a model cut into square
// tiles of one world frame, each a map file of the points within its square grown by a margin
// (so that a rig anywhere in the square sees only points of its tile), and a small text index
// naming them with their sizes and checksums.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "core/geometry/geodetic.h"
#include "core/io/colmap_model.h"

namespace rigloc {

// Tile (x, y) covers [x size, (x + 1) size) x [y size, (y + 1) size) of the world's xy plane.
struct TileId {
  int x = 0, y = 0;
  bool operator==(const TileId& other) const { return x == other.x && y == other.y; }
  bool operator<(const TileId& other) const { return x != other.x ? x < other.x : y < other.y; }
  std::string Name() const;  // "x<X>_y<Y>", e.g. "x-1_y0"
};

struct TileEntry {
  TileId id;
  std::string file;      // relative to the index's directory
  uint64_t num_points = 0;
  uint64_t bytes = 0;    // the file's size
  uint32_t crc32 = 0;    // of the whole file
};

struct TileIndex {
  double tile_size = 500;  // metres
  double margin = 60;      // metres the points of a tile reach beyond its square
  std::optional<Geodetic> geodetic_origin;  // the city's frame (ENU there); none: a local frame
  std::vector<TileEntry> tiles;             // sorted by id, no repeats

  Eigen::Vector2d SquareMin(const TileId& id) const { return tile_size * Eigen::Vector2d(id.x, id.y); }
  TileId TileAt(const Eigen::Vector2d& xy) const;
  // Indices into `tiles` of those whose square comes within `radius` of `centre` (a prior's
  // position and its bound), nearest first (the square holding the centre, if any, leads).
  std::vector<size_t> TilesNear(const Eigen::Vector2d& centre, double radius) const;
  // Throws InputError naming `what` for a size or margin out of range, repeated or unsorted ids.
  void Check(const std::string& what) const;
};

// A region (issue 19; docs/FORMATS.md, "Regions"): when one replica cannot hold the city, the
// tiles are grouped in square blocks of `tiles` x `tiles` and a replica serves one block. Region
// (X, Y) holds the tiles (x, y) with floor(x / tiles) = X and floor(y / tiles) = Y, i.e. the
// square [X s, (X + 1) s) x [Y s, (Y + 1) s) with s = tiles x tile size; its name is "rX_Y"
// (e.g. "r-1_0"). A client derives it from its position alone, given the tile size and `tiles`
// (MapInfo's tile_size_m and region_tiles).
struct Region {
  int tiles = 0;  // tiles per side; 0: no region (the whole city)
  int x = 0, y = 0;
  bool enabled() const { return tiles > 0; }
  std::string Name() const;
  bool Holds(const TileId& id) const;
  bool operator==(const Region& other) const { return tiles == other.tiles && x == other.x && y == other.y; }
  // The region whose square holds `xy`.
  static Region At(const Eigen::Vector2d& xy, double tile_size, int tiles);
  // "rX_Y" for blocks of `tiles`; throws InputError naming `what` for another name or a count
  // outside 1..1000.
  static Region Parse(const std::string& name, int tiles, const std::string& what);
};

// The region a vehicle at `xy` belongs in, given every tile of the city (`all`) and the region
// it is in now: the region of the tile whose square is nearest to `xy`, when that square is
// nearer, by more than `hysteresis` metres, than the nearest square of `current`'s tiles; else
// `current`. (Squares with too few points are no tiles: a vehicle there is served by the
// margins of its neighbours, whichever region they are in.)
Region RegionFor(const TileIndex& all, const Region& current, const Eigen::Vector2d& xy, double hysteresis);

constexpr const char* kTileIndexName = "tiles.txt";

// Text, one record per line (docs/FORMATS.md). Write: atomically. Read: throws InputError naming
// the file and line for anything malformed.
void WriteTileIndex(const std::string& path, const TileIndex& index);
TileIndex ReadTileIndex(const std::string& path);

// A square holding fewer points is no tile of its own (too few to train a vocabulary and a
// quantizer, and a rig there is served by its neighbours' margins).
constexpr size_t kMinTilePoints = 1000;

// The model cut into tiles of `tile_size` with `margin`: per square holding at least
// `min_points` points, the points within the square grown by the margin and the images that saw
// them (their 2D points dropped: a map build reads the tracks). `uncovered`, when given, counts
// the points in no tile. Throws InputError for a size or margin out of range, or when no square
// holds min_points.
std::vector<std::pair<TileId, ColmapModel>> CutIntoTiles(const ColmapModel& model, double tile_size,
                                                        double margin, size_t min_points = kMinTilePoints,
                                                        size_t* uncovered = nullptr);

}  // namespace rigloc
