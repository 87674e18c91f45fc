// Localization against a tiled map (issue 18; docs/FORMATS.md, "Tile directory"): every tile
// held with its own localizer; a frame is matched against the tiles its prior selects, or all of
// them without a prior.
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/localizer/localizer.h"
#include "core/map/map.h"
#include "core/map/tiles.h"

namespace rigloc {

struct TiledResult {
  LocalizationResult result;  // the best tile's; stats.time_total_ms and comparisons summed
  std::vector<TileId> searched;  // in the order tried
  bool by_prior = false;         // false: all tiles were candidates
  int tile = -1;                 // index of the tile whose pose was kept (-1: none)
};

// The RANSAC budget of a first pass over several candidate tiles: 99 % to draw one all-inlier
// 3-point sample at a 20 % inlier ratio (the acceptance rule's), log(0.01) / log(1 - 0.2^3).
constexpr int kScoutIterations = 600;

class TiledLocalizer {
 public:
  // Reads dir/tiles.txt and every tile it lists, with `threads` for their indices. Throws
  // InputError naming the tile file when one is missing, truncated or changed (its size or
  // CRC-32 differs from the index's), is not a map, is another tile (its tile.id), or is in
  // another frame (its geodetic origin differs from the index's: another city). With a
  // `region`, only the tiles it holds are read and served (index() lists those); a region that
  // holds none of the directory's tiles is an InputError.
  TiledLocalizer(const std::string& dir, const LocalizerOptions& options, int threads, const Region& region = {});

  // Candidates: with a prior, the tiles whose square grown by the margin is within the prior's
  // position bound of its position, nearest first; without, every tile: nearest first to tile `hint` (an index into
  // index().tiles, e.g. the tile a session localized in last) when given, else in index order.
  // They are tried in order until a pose lies in the square of the tile that gave it (that
  // tile's points reach `margin` beyond it, so no other tile sees more); otherwise the pose with
  // the most inliers is kept. With several candidates, a first pass gives each the RANSAC budget
  // kScoutIterations and a second, only if the first found no pose, the full budget, most
  // first-pass inliers first. With a prior outside every tile: no pose, the reason says so.
  // `cancelled` and `ratio_2d3d` as Localizer::Localize takes them. Thread-safe.
  TiledResult Localize(const RigCalibration& rig, const RigFrame& frame, LocalizationMode mode,
                       const PosePrior* prior = nullptr,
                       const std::function<bool()>* cancelled = nullptr,
                       std::optional<double> ratio_2d3d = std::nullopt, int hint = -1) const;
  const LocalizerOptions& options() const { return options_; }

  const TileIndex& index() const { return index_; }
  const Region& region() const { return region_; }
  // Every tile of the directory, also those of other regions (RegionFor's `all`).
  const TileIndex& city() const { return city_; }
  size_t num_tiles() const { return tiles_.size(); }
  const Map& tile_map(size_t i) const { return *tiles_[i].map; }
  const Localizer& tile_localizer(size_t i) const { return *tiles_[i].localizer; }
  size_t num_points() const;  // summed over tiles (points in margins counted per tile)
  void WarmUp() const;

 private:
  struct Tile {
    std::unique_ptr<Map> map;
    std::unique_ptr<Localizer> localizer;
    std::unique_ptr<Localizer> scout;  // the same with kScoutIterations (shares the index)
  };
  LocalizerOptions options_;
  Region region_;
  TileIndex city_;
  TileIndex index_;
  std::vector<Tile> tiles_;  // parallel to index_.tiles
};

}  // namespace rigloc
