// The map a server serves, and its replacement without downtime (docs/API.md, "Map reload").
//
// A ServedMap is immutable once built: the map, its localizer (with the co-visibility index),
// its description (MapInfo with id and generation) and its frame. The MapStore holds the current
// one; every call takes a reference at its start (Current) and keeps it to its end, so a reload
// (Swap) lets calls in flight finish on the old map, which is freed by whoever drops the last
// reference. Ownership: the store's pointer is guarded by its mutex; the maps are shared
// read-only.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "core/geometry/geodetic.h"
#include "core/localizer/localizer.h"
#include "core/localizer/tiled_localizer.h"
#include "core/map/map.h"
#include "rigloc/v1/rigloc.pb.h"

namespace rigloc {

// Identifies the bytes of a file: a changed file has another size or modification time.
struct FileStamp {
  uint64_t size = 0;
  int64_t mtime_ns = 0;
  bool operator==(const FileStamp& other) const {
    return size == other.size && mtime_ns == other.mtime_ns;
  }
};
// Throws InputError naming `path` when it cannot be read.
FileStamp StampOfFile(const std::string& path);
// A map file's stamp, or a tile directory's (that of its tiles.txt).
FileStamp StampOfMap(const std::string& path);

// A localization on a served map: for a tiled map, the tiles matched against and the one whose
// pose was kept.
struct ServedResult {
  LocalizationResult result;
  std::vector<std::string> tiles_searched;  // tile names, in the order tried; empty: one map
  std::string tile;                          // the kept pose's tile; empty: none, or one map
  int tile_index = -1;                       // its index (a session's hint for the next frame)
  bool tiles_by_prior = false;               // false: every tile was a candidate
};

// The result as a response (proto/service_convert.h), with the tiles searched.
void ToProto(const ServedResult& served, double timestamp, bool return_inliers, v1::LocalizeResponse* out);

class ServedMap {
 public:
  // Reads a map file, or a tile directory (docs/FORMATS.md, "Tile directory"; its id and stamp
  // are those of its tiles.txt, which names every tile's size and checksum), and builds its
  // localizer(s). Throws InputError naming the file and what is wrong with it.
  // With a `region` (a tile directory only), the tiles it holds; a tile directory's tiles are
  // read as `loading` says (TileLoading: before Load returns, or after).
  static std::shared_ptr<const ServedMap> Load(const std::string& path,
                                               const LocalizerOptions& options,
                                               uint64_t generation, const Region& region = {},
                                               TileLoading loading = TileLoading::kAtStart);
  // A map already in memory (tests, benches); `id` names it.
  // `index`: the map's index built beforehand (Load: from the neighbour lists the file stores,
  // which the map then drops); null: built here.
  ServedMap(std::shared_ptr<const Map> map, const LocalizerOptions& options, std::string path,
            std::string id, FileStamp stamp, uint64_t generation,
            std::shared_ptr<const MapIndex> index = nullptr);

  // A tiled map (TiledLocalizer): the tiles' points, images, words and entries summed.
  ServedMap(std::unique_ptr<TiledLocalizer> tiles, std::string path, std::string id, FileStamp stamp,
            uint64_t generation);

  bool tiled() const { return tiles_ != nullptr; }
  // The region served (not enabled: the whole map), and the tile size its square is made of.
  Region region() const { return tiled() ? tiles_->region() : Region(); }
  double tile_size() const { return tiled() ? tiles_->index().tile_size : 0; }
  double tile_margin() const { return tiled() ? tiles_->index().margin : 0; }
  // The region a vehicle at `xy` belongs in (RegionFor over the directory's tiles, with half the
  // tiles' margin as hysteresis); region() when not served by region.
  Region RegionFor(const Eigen::Vector2d& xy) const {
    return tiled() ? rigloc::RegionFor(tiles_->city(), tiles_->region(), xy, 0.5 * tiles_->index().margin) : Region();
  }
  const LocalizerOptions& options() const { return tiled() ? tiles_->options() : localizer_->options(); }
  // Whether the co-visible neighbours came from the file (every tile's, for a tiled map).
  bool neighbors_from_file() const;
  // Localizer::Localize, or TiledLocalizer::Localize with `tile_hint` for a frame without prior.
  // Thread-safe.
  ServedResult Localize(const RigCalibration& rig, const RigFrame& frame, LocalizationMode mode,
                        const PosePrior* prior, const std::function<bool()>* cancelled,
                        std::optional<double> ratio_2d3d, int tile_hint = -1) const;
  const std::optional<Geodetic>& geodetic_origin() const { return geodetic_origin_; }
  // What a reload compares: the geodetic origin ("none" for a map in a local frame).
  const std::string& frame() const { return frame_; }
  const std::string& id() const { return id_; }
  const std::string& path() const { return path_; }
  const FileStamp& stamp() const { return stamp_; }
  uint64_t generation() const { return generation_; }
  // With map_path reduced to the file's name and source.* metadata to file names; for a tiled
  // map the counts over the tiles read so far (MapInfo.tiles_loaded). Thread-safe.
  v1::MapInfo info() const;
  // Localizes a synthetic two-camera frame of the vocabulary's words once (the result does not
  // matter), so that what a first request needs on the calling thread (its scratch buffers,
  // the word assignment's thread pool, the map's pages) is ready. Run once at construction and
  // by the server on each of its workers before it reports SERVING.
  void WarmUp() const;
  double warmup_ms() const { return warmup_ms_; }  // the construction's warm-up

 private:
  void DescribeAndWarmUp();
  std::shared_ptr<const Map> map_;        // one map; null when tiled
  std::unique_ptr<Localizer> localizer_;  // refers to *map_
  std::unique_ptr<TiledLocalizer> tiles_;  // a tiled map
  std::optional<Geodetic> geodetic_origin_;
  std::string frame_, id_, path_;
  FileStamp stamp_;
  uint64_t generation_ = 0;
  v1::MapInfo info_;
  double warmup_ms_ = 0;
};

class MapStore {
 public:
  explicit MapStore(std::shared_ptr<const ServedMap> initial);
  std::shared_ptr<const ServedMap> Current() const;
  // Serves `next` from now on; returns the previous map.
  std::shared_ptr<const ServedMap> Swap(std::shared_ptr<const ServedMap> next);

 private:
  mutable std::mutex mutex_;  // guards current_
  std::shared_ptr<const ServedMap> current_;
};

}  // namespace rigloc
