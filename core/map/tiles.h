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
