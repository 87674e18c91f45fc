#include "core/map/tiles.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <map>
#include <set>
#include <sstream>

#include "core/io/binary_io.h"
#include "core/map/map.h"
#include "core/util/error.h"

namespace rigloc {
namespace {

void CheckSizes(double tile_size, double margin, const std::string& what) {
  RIGLOC_CHECK_INPUT(std::isfinite(tile_size) && tile_size >= 10 && tile_size <= 100000, what,
                     ": tile size ", tile_size, " m is outside 10..100000");
  RIGLOC_CHECK_INPUT(std::isfinite(margin) && margin >= 0 && margin <= tile_size, what, ": tile margin ",
                     margin, " m is outside 0..tile size (", tile_size, ")");
}

}  // namespace

std::string TileId::Name() const { return "x" + std::to_string(x) + "_y" + std::to_string(y); }

namespace {
int FloorDiv(int a, int b) { return a / b - ((a % b != 0) && ((a < 0) != (b < 0))); }
}  // namespace

std::string Region::Name() const { return "r" + std::to_string(x) + "_" + std::to_string(y); }

bool Region::Holds(const TileId& id) const {
  return !enabled() || (FloorDiv(id.x, tiles) == x && FloorDiv(id.y, tiles) == y);
}

Region Region::At(const Eigen::Vector2d& xy, double tile_size, int tiles) {
  const double side = tile_size * tiles;
  return {tiles, static_cast<int>(std::floor(xy.x() / side)), static_cast<int>(std::floor(xy.y() / side))};
}

Region RegionFor(const TileIndex& all, const Region& current, const Eigen::Vector2d& xy, double hysteresis) {
  if (!current.enabled()) return current;
  auto distance = [&](const TileId& id) {
    const Eigen::Vector2d low = all.SquareMin(id);
    return (low - xy).cwiseMax(xy - (low + Eigen::Vector2d::Constant(all.tile_size))).cwiseMax(0.0).norm();
  };
  double own = std::numeric_limits<double>::infinity(), other = own;
  TileId nearest;
  for (const TileEntry& tile : all.tiles) {
    const double d = distance(tile.id);
    if (current.Holds(tile.id)) {
      own = std::min(own, d);
    } else if (d < other) {
      other = d;
      nearest = tile.id;
    }
  }
  if (!(other + hysteresis < own)) return current;
  Region next = current;
  next.x = FloorDiv(nearest.x, current.tiles);
  next.y = FloorDiv(nearest.y, current.tiles);
  return next;
}

Region Region::Parse(const std::string& name, int tiles, const std::string& what) {
  RIGLOC_CHECK_INPUT(tiles >= 1 && tiles <= 1000, what, ": ", tiles, " tiles per region side is outside 1..1000");
  Region region;
  region.tiles = tiles;
  int consumed = 0;
  RIGLOC_CHECK_INPUT(std::sscanf(name.c_str(), "r%d_%d%n", &region.x, &region.y, &consumed) == 2 &&
                         consumed == static_cast<int>(name.size()) && region.Name() == name,
                     what, ": '", name, "' is not a region name rX_Y (e.g. r0_0, r-1_2)");
  return region;
}

TileId TileIndex::TileAt(const Eigen::Vector2d& xy) const {
  return {static_cast<int>(std::floor(xy.x() / tile_size)), static_cast<int>(std::floor(xy.y() / tile_size))};
}

std::vector<size_t> TileIndex::TilesNear(const Eigen::Vector2d& centre, double radius) const {
  std::vector<std::pair<double, size_t>> near;
  for (size_t i = 0; i < tiles.size(); ++i) {
    const Eigen::Vector2d low = SquareMin(tiles[i].id), high = low + Eigen::Vector2d::Constant(tile_size);
    const double distance = (centre - centre.cwiseMax(low).cwiseMin(high)).norm();
    if (distance <= radius) near.push_back({distance, i});
  }
  std::stable_sort(near.begin(), near.end());
  std::vector<size_t> out;
  for (const auto& entry : near) out.push_back(entry.second);
  return out;
}

void TileIndex::Check(const std::string& what) const {
  CheckSizes(tile_size, margin, what);
  for (size_t i = 1; i < tiles.size(); ++i)
    RIGLOC_CHECK_INPUT(tiles[i - 1].id < tiles[i].id, what, ": tile ", tiles[i].id.Name(),
                       tiles[i - 1].id == tiles[i].id ? " is listed twice" : " is out of order");
}

void WriteTileIndex(const std::string& path, const TileIndex& index) {
  index.Check(path);
  std::ostringstream out;
  out << "# rigloc tile index (docs/FORMATS.md, \"Tile directory\")\n";
  out << "rigloc-tiles 1\n";
  char line[512];
  std::snprintf(line, sizeof(line), "tile_size %.17g\nmargin %.17g\n", index.tile_size, index.margin);
  out << line;
  out << "geo_origin " << (index.geodetic_origin ? FormatGeodeticOrigin(*index.geodetic_origin) : "none") << "\n";
  for (const TileEntry& tile : index.tiles) {
    std::snprintf(line, sizeof(line), "tile %d %d %s %llu %llu %08x\n", tile.id.x, tile.id.y, tile.file.c_str(),
                  static_cast<unsigned long long>(tile.num_points), static_cast<unsigned long long>(tile.bytes),
                  tile.crc32);
    out << line;
  }
  WriteFileAtomically(path, out.str());
}

TileIndex ReadTileIndex(const std::string& path) {
  std::ifstream file(path);
  RIGLOC_CHECK_INPUT(file.good(), path, ": cannot open the tile index");
  TileIndex index;
  std::string text;
  int line_number = 0;
  bool have_version = false, have_size = false, have_margin = false, have_origin = false;
  while (std::getline(file, text)) {
    ++line_number;
    const std::string where = path + ":" + std::to_string(line_number);
    const size_t start = text.find_first_not_of(" \t\r");
    if (start == std::string::npos || text[start] == '#') continue;
    std::istringstream fields(text);
    std::string key;
    fields >> key;
    RIGLOC_CHECK_INPUT(have_version || key == "rigloc-tiles", where,
                       ": not a rigloc tile index (the first record must be 'rigloc-tiles 1')");
    std::string rest;
    if (key == "rigloc-tiles") {
      int version = 0;
      RIGLOC_CHECK_INPUT(fields >> version && version == 1 && !(fields >> rest), where,
                         ": tile index version must be 1");
      have_version = true;
    } else if (key == "tile_size") {
      RIGLOC_CHECK_INPUT(fields >> index.tile_size && !(fields >> rest), where, ": tile_size is not one number");
      have_size = true;
    } else if (key == "margin") {
      RIGLOC_CHECK_INPUT(fields >> index.margin && !(fields >> rest), where, ": margin is not one number");
      have_margin = true;
    } else if (key == "geo_origin") {
      std::string value;
      std::getline(fields, value);
      const size_t first = value.find_first_not_of(" \t");
      value = first == std::string::npos ? "" : value.substr(first);
      while (!value.empty() && (value.back() == '\r' || value.back() == ' ')) value.pop_back();
      if (value != "none") {
        Map carrier;  // the map metadata's parser names what is wrong with the value
        carrier.metadata["geo.origin"] = value;
        try {
          index.geodetic_origin = MapGeodeticOrigin(carrier);
        } catch (const InputError& error) {
          ThrowInputError(where, ": geo_origin '", value, "' is not 'LAT LON ALT' or 'none' (", error.what(), ")");
        }
      }
      have_origin = true;
    } else if (key == "tile") {
      TileEntry tile;
      std::string crc;
      unsigned long long points = 0, bytes = 0;
      RIGLOC_CHECK_INPUT(fields >> tile.id.x >> tile.id.y >> tile.file >> points >> bytes >> crc && !(fields >> rest),
                         where, ": a tile record is 'tile X Y FILE POINTS BYTES CRC32'");
      RIGLOC_CHECK_INPUT(tile.file.find('/') == std::string::npos && tile.file != "." && tile.file != "..",
                         where, ": tile file '", tile.file, "' must be a name in the index's directory");
      char* end = nullptr;
      const unsigned long value = std::strtoul(crc.c_str(), &end, 16);
      RIGLOC_CHECK_INPUT(crc.size() == 8 && end == crc.c_str() + 8, where, ": CRC-32 '", crc,
                         "' is not 8 hex digits");
      tile.crc32 = static_cast<uint32_t>(value);
      tile.num_points = points;
      tile.bytes = bytes;
      index.tiles.push_back(tile);
    } else {
      ThrowInputError(where, ": unknown record '", key, "'");
    }
  }
  RIGLOC_CHECK_INPUT(have_version, path, ": empty, not a rigloc tile index");
  RIGLOC_CHECK_INPUT(have_size && have_margin && have_origin, path,
                     ": the index needs tile_size, margin and geo_origin records");
  RIGLOC_CHECK_INPUT(!index.tiles.empty(), path, ": the index lists no tiles");
  index.Check(path);
  return index;
}

std::vector<std::pair<TileId, ColmapModel>> CutIntoTiles(const ColmapModel& model, double tile_size,
                                                        double margin, size_t min_points, size_t* uncovered) {
  CheckSizes(tile_size, margin, "cutting the model into tiles");
  TileIndex grid;
  grid.tile_size = tile_size;
  // Which squares hold enough points, then each point into every tile whose grown square holds it.
  std::map<TileId, size_t> counts;
  for (const auto& [id, point] : model.points3D) ++counts[grid.TileAt(point.xyz.head<2>())];
  std::set<TileId> occupied;
  for (const auto& [id, count] : counts)
    if (count >= min_points) occupied.insert(id);
  RIGLOC_CHECK_INPUT(!occupied.empty(), "cutting the model into tiles of ", tile_size, " m: no square holds ",
                     min_points, " points (the model has ", model.points3D.size(), "; use larger tiles)");
  std::map<TileId, ColmapModel> tiles;
  if (uncovered) *uncovered = 0;
  for (const auto& [point_id, point] : model.points3D) {
    bool covered = false;
    const Eigen::Vector2d xy = point.xyz.head<2>();
    const TileId low = grid.TileAt(xy - Eigen::Vector2d::Constant(margin));
    const TileId high = grid.TileAt(xy + Eigen::Vector2d::Constant(margin));
    for (int x = low.x; x <= high.x; ++x)
      for (int y = low.y; y <= high.y; ++y) {
        const TileId id{x, y};
        if (!occupied.count(id)) continue;
        const Eigen::Vector2d square = grid.SquareMin(id);
        const Eigen::Vector2d nearest = xy.cwiseMax(square).cwiseMin(square + Eigen::Vector2d::Constant(tile_size));
        if ((xy - nearest).cwiseAbs().maxCoeff() > margin) continue;  // outside the grown square
        tiles[id].points3D.emplace(point_id, point);
        covered = true;
      }
    if (!covered && uncovered) ++*uncovered;
  }
  std::vector<std::pair<TileId, ColmapModel>> out;
  for (auto& [id, tile] : tiles) {
    tile.cameras = model.cameras;
    for (const auto& [point_id, point] : tile.points3D)
      for (const auto& element : point.track) {
        if (tile.images.count(element.image_id)) continue;
        const auto image = model.images.find(element.image_id);
        RIGLOC_CHECK_INPUT(image != model.images.end(), "point ", point_id, " is seen by image ",
                           element.image_id, ", which the model does not have");
        ColmapImage copy;
        copy.image_id = image->second.image_id;
        copy.camera_id = image->second.camera_id;
        copy.name = image->second.name;
        copy.cam_from_world = image->second.cam_from_world;
        tile.images.emplace(element.image_id, std::move(copy));
      }
    out.emplace_back(id, std::move(tile));
  }
  return out;
}

}  // namespace rigloc
