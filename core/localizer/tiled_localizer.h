// Localization against a tiled map (issue 18; docs/FORMATS.md, "Tile directory"): every tile
// held with its own localizer; a frame is matched against the tiles its prior selects, or all of
// them without a prior.
#pragma once

#include <atomic>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "core/localizer/localizer.h"
#include "core/map/map.h"
#include "core/map/map_file.h"
#include "core/map/tiles.h"

namespace rigloc {

struct TiledResult {
  LocalizationResult result;  // the best tile's; stats.time_total_ms and comparisons summed
  std::vector<TileId> searched;  // in the order tried
  bool by_prior = false;         // false: all tiles were candidates
  int tile = -1;                 // index of the tile whose pose was kept (-1: none)
  double read_ms = 0;            // the part of the time spent waiting for tiles to be read
};

// The RANSAC budget of a first pass over several candidate tiles: 99 % to draw one all-inlier
// 3-point sample at a 20 % inlier ratio (the acceptance rule's), log(0.01) / log(1 - 0.2^3).
constexpr int kScoutIterations = 600;

// When a TiledLocalizer reads its tiles (issue 18, fast start):
//  - kAtStart: every tile, in the constructor (it throws for any bad tile);
//  - kInBackground: the constructor checks every tile cheaply (present, of the index's size, its
//    metadata: the tile's id and the city's frame) and returns; a thread of its own then reads,
//    checks (CRC-32) and indexes the tiles one by one; a frame needing a tile not yet read reads
//    it first (or waits for the thread reading it);
//  - kOnDemand: the same checks, then each tile read when a frame first needs it.
// A tile that fails its read later (changed since the start: its CRC-32, or broken) is logged,
// named by tile_errors() and not matched against.
enum class TileLoading { kAtStart, kInBackground, kOnDemand };
// "start", "background", "demand"; ParseTileLoading throws InputError naming `what` otherwise.
const char* TileLoadingName(TileLoading loading);
TileLoading ParseTileLoading(const std::string& name, const std::string& what);

class TiledLocalizer {
 public:
  // Reads dir/tiles.txt and checks every tile it lists, with `threads` for their indices. Throws
  // InputError naming the tile file when one is missing, truncated or changed (its size differs
  // from the index's; with kAtStart also its CRC-32), is not a map, is another tile (its
  // tile.id), or is in another frame (its geodetic origin differs from the index's: another
  // city). With a `region`, only the tiles it holds are served (index() lists those); a region
  // that holds none of the directory's tiles is an InputError. The tiles share their vocabulary
  // when their files hold the same one (VocabularyCache).
  TiledLocalizer(const std::string& dir, const LocalizerOptions& options, int threads, const Region& region = {},
                 TileLoading loading = TileLoading::kAtStart);
  ~TiledLocalizer();  // stops the background reader (after the tile it is reading)
  TiledLocalizer(const TiledLocalizer&) = delete;
  TiledLocalizer& operator=(const TiledLocalizer&) = delete;

  // Candidates: with a prior, the tiles whose square grown by the margin is within the prior's
  // position bound of its position, nearest first; without, every tile: nearest first to tile `hint` (an index into
  // index().tiles, e.g. the tile a session localized in last) when given, else in index order.
  // They are tried in order until a pose lies in the square of the tile that gave it (that
  // tile's points reach `margin` beyond it, so no other tile sees more); otherwise the pose with
  // the most inliers is kept. With several candidates, a first pass gives each the RANSAC budget
  // kScoutIterations and a second, only if the first found no pose, the full budget, most
  // first-pass inliers first. With a prior outside every tile: no pose, the reason says so.
  // A candidate not yet read is read first (its time is in stats.time_total_ms); one that
  // failed its read is skipped. `cancelled` and `ratio_2d3d` as Localizer::Localize takes them.
  // Thread-safe.
  TiledResult Localize(const RigCalibration& rig, const RigFrame& frame, LocalizationMode mode,
                       const PosePrior* prior = nullptr,
                       const std::function<bool()>* cancelled = nullptr,
                       std::optional<double> ratio_2d3d = std::nullopt, int hint = -1) const;
  const LocalizerOptions& options() const { return options_; }

  const TileIndex& index() const { return index_; }
  const Region& region() const { return region_; }
  TileLoading loading() const { return loading_; }
  // Every tile of the directory, also those of other regions (RegionFor's `all`).
  const TileIndex& city() const { return city_; }
  size_t num_tiles() const { return tiles_.size(); }
  // Tile i read, checked and indexed now if it was not (false: its read failed; see
  // tile_errors). Thread-safe.
  bool Load(size_t i) const;
  // Every tile read (waits for them); false if any failed. Thread-safe.
  bool LoadAll() const;
  // Tile i's map and localizer once it is read, else null. Thread-safe.
  const Map* loaded_map(size_t i) const;
  const Localizer* loaded_localizer(size_t i) const;
  const MapStats* loaded_stats(size_t i) const;  // ComputeMapStats of its map, as read
  size_t num_loaded() const;
  // The indices of the tiles read so far (one snapshot). Thread-safe.
  std::vector<size_t> loaded_tiles() const;
  // Bytes held per part (MapStats::bytes) summed over `tiles` (of those read), a vocabulary
  // shared by tiles counted once, and "index": their co-visibility indices
  // (MapIndex::MemoryBytes).
  std::map<std::string, uint64_t> HeldBytes(const std::vector<size_t>& tiles) const;
  // "tile x0_y1: <error>" for every tile whose read failed.
  std::vector<std::string> tile_errors() const;
  size_t num_points() const;  // summed over tiles from the index (points in margins counted per tile)
  // Warms the tiles read so far (Localizer::WarmUp).
  void WarmUp() const;

 private:
  struct Tile {
    std::mutex mutex;  // held while the tile is read
    std::atomic<bool> ready{false};  // map, localizer and scout set (release), then never changed
    std::atomic<bool> failed{false};  // `error` set (release), then never changed
    std::unique_ptr<Map> map;
    std::unique_ptr<Localizer> localizer;
    std::unique_ptr<Localizer> scout;  // the same with kScoutIterations (shares the index)
    MapStats stats;
    std::string error;  // why the read failed (set once, under `mutex`, before `failed`)
  };
  // Reads tile i (its mutex held); throws InputError for a bad file. False: abandoned (stop_),
  // the tile left unread.
  bool Read(size_t i, Tile* tile) const;
  // The cheap checks at start of tile i's file.
  void CheckAtStart(const TileEntry& entry) const;
  LocalizerOptions options_;
  Region region_;
  TileLoading loading_;
  int threads_;
  std::string dir_, index_path_, frame_;
  TileIndex city_;
  TileIndex index_;
  std::vector<std::unique_ptr<Tile>> tiles_;  // parallel to index_.tiles
  mutable VocabularyCache vocabularies_;
  std::atomic<bool> stop_{false};
  std::thread reader_;  // kInBackground; joined by the destructor
};

}  // namespace rigloc
