#include "core/map/map_index.h"

#include <algorithm>
#include <optional>
#include <cmath>
#include <unordered_map>

#include "core/util/parallel.h"

namespace rigloc {

size_t MapIndex::MemoryBytes() const {
  return 4 * (point_entry_offsets.size() + point_entries.size() + entry_words.size() +
              neighbor_offsets.size() + neighbors.size());
}

bool Covisible(const Map& map, uint32_t point_a, uint32_t point_b) {
  const uint32_t* a = map.point_images.data() + map.point_image_offsets[point_a];
  const uint32_t* a_end = map.point_images.data() + map.point_image_offsets[point_a + 1];
  const uint32_t* b = map.point_images.data() + map.point_image_offsets[point_b];
  const uint32_t* b_end = map.point_images.data() + map.point_image_offsets[point_b + 1];
  while (a != a_end && b != b_end) {
    if (*a == *b) return true;
    if (*a < *b)
      ++a;
    else
      ++b;
  }
  return false;
}

namespace {

using Candidate = std::pair<float, uint32_t>;

float SquaredDistance(const Map& map, uint32_t p, uint32_t q) {
  return static_cast<float>((map.points_in_world[q] - map.points_in_world[p]).squaredNorm());
}

// point -> its (word, point) entries, and entry -> word.
void IndexEntries(const Map& map, MapIndex* index) {
  const size_t num_points = map.num_points();
  index->entry_words.resize(map.num_entries());
  for (size_t w = 0; w < map.num_words(); ++w)
    for (uint32_t e = map.word_offsets[w]; e < map.word_offsets[w + 1]; ++e)
      index->entry_words[e] = static_cast<uint32_t>(w);
  index->point_entry_offsets.assign(num_points + 1, 0);
  for (uint32_t point : map.entry_points) ++index->point_entry_offsets[point + 1];
  for (size_t p = 0; p < num_points; ++p)
    index->point_entry_offsets[p + 1] += index->point_entry_offsets[p];
  index->point_entries.resize(map.num_entries());
  std::vector<uint32_t> fill(index->point_entry_offsets.begin(), index->point_entry_offsets.end() - 1);
  for (size_t e = 0; e < map.num_entries(); ++e)
    index->point_entries[fill[map.entry_points[e]]++] = static_cast<uint32_t>(e);
}

// The co-visibility inverted: image -> the points it saw. Enumerate() lists all co-visible points
// of a point, nearest `keep` first (the reference definition of the neighbours).
class CovisibleEnumerator {
 public:
  explicit CovisibleEnumerator(const Map& map) : map_(map), offsets_(map.images.size() + 1, 0) {
    for (uint32_t image : map.point_images) ++offsets_[image + 1];
    for (size_t i = 0; i < map.images.size(); ++i) offsets_[i + 1] += offsets_[i];
    points_.resize(map.point_images.size());
    std::vector<uint32_t> cursor(offsets_.begin(), offsets_.end() - 1);
    for (size_t p = 0; p < map.num_points(); ++p)
      for (uint32_t k = map.point_image_offsets[p]; k < map.point_image_offsets[p + 1]; ++k)
        points_[cursor[map.point_images[k]]++] = static_cast<uint32_t>(p);
  }

  // `stamp`: num_points entries of scratch, reused across calls of one thread.
  void Enumerate(uint32_t p, size_t keep, std::vector<uint32_t>& stamp,
                 std::vector<Candidate>& candidates, std::vector<uint32_t>* out) const {
    candidates.clear();
    const uint32_t mark = p + 1;
    stamp[p] = mark;
    for (uint32_t k = map_.point_image_offsets[p]; k < map_.point_image_offsets[p + 1]; ++k) {
      const uint32_t image = map_.point_images[k];
      for (uint32_t j = offsets_[image]; j < offsets_[image + 1]; ++j) {
        const uint32_t q = points_[j];
        if (stamp[q] == mark) continue;
        stamp[q] = mark;
        candidates.emplace_back(SquaredDistance(map_, p, q), q);
      }
    }
    keep = std::min(candidates.size(), keep);
    if (keep < candidates.size())
      std::nth_element(candidates.begin(), candidates.begin() + keep, candidates.end());
    std::sort(candidates.begin(), candidates.begin() + keep);
    out->clear();
    for (size_t i = 0; i < keep; ++i) out->push_back(candidates[i].second);
  }

 private:
  const Map& map_;
  std::vector<uint32_t> offsets_;  // image -> range in points_
  std::vector<uint32_t> points_;
};

// A hash grid of the points. Its cell is the 90th percentile, over a sample of points, of the
// distance to the num_neighbors-th co-visible neighbour, so that most points are decided within
// their cells; empty (cell 0) when no sampled point has that many.
class PointHashGrid {
 public:
  PointHashGrid(const Map& map, const CovisibleEnumerator& covisible, size_t num_neighbors) {
    const size_t num_points = map.num_points();
    std::vector<uint32_t> stamp(num_points, 0), list;
    std::vector<Candidate> candidates;
    std::vector<float> reach;
    const size_t step = std::max<size_t>(1, num_points / 256);
    for (size_t p = 0; p < num_points; p += step) {
      covisible.Enumerate(static_cast<uint32_t>(p), num_neighbors, stamp, candidates, &list);
      if (list.size() == num_neighbors)
        reach.push_back(std::sqrt(SquaredDistance(map, static_cast<uint32_t>(p), list.back())));
    }
    if (reach.empty()) return;
    std::nth_element(reach.begin(), reach.begin() + reach.size() * 9 / 10, reach.end());
    cell_ = std::max(reach[reach.size() * 9 / 10], 1e-3f);
    std::vector<std::pair<uint64_t, uint32_t>> keyed(num_points);
    for (size_t p = 0; p < num_points; ++p) keyed[p] = {Key(map.points_in_world[p], 0, 0, 0), static_cast<uint32_t>(p)};
    std::sort(keyed.begin(), keyed.end());
    by_cell_.resize(num_points);
    for (size_t i = 0; i < num_points; ++i) {
      by_cell_[i] = keyed[i].second;
      auto [it, inserted] = cells_.try_emplace(keyed[i].first, static_cast<uint32_t>(i), static_cast<uint32_t>(i));
      it->second.second = static_cast<uint32_t>(i + 1);
    }
  }

  float cell() const { return cell_; }

  // Calls f(q) for every point q in the cells within `ring` cells of x's.
  template <typename F>
  void ForEachNear(const Eigen::Vector3d& x, int ring, F&& f) const {
    for (int dx = -ring; dx <= ring; ++dx)
      for (int dy = -ring; dy <= ring; ++dy)
        for (int dz = -ring; dz <= ring; ++dz) {
          const auto it = cells_.find(Key(x, dx, dy, dz));
          if (it == cells_.end()) continue;
          for (uint32_t i = it->second.first; i < it->second.second; ++i) f(by_cell_[i]);
        }
  }

 private:
  uint64_t Key(const Eigen::Vector3d& x, int dx, int dy, int dz) const {
    const auto c = [&](double v, int d) {
      // Clamped before the cast (a float beyond int64 is undefined behaviour); keys wrap at 2^21
      // cells per axis anyway, and a map's points lie within 1e7 m (Map::CheckConsistency).
      const double index = std::clamp(std::floor(v / cell_), -1e15, 1e15);
      return static_cast<uint64_t>(static_cast<int64_t>(index) + d + (1 << 20)) & 0x1FFFFF;
    };
    return (c(x.x(), dx) << 42) | (c(x.y(), dy) << 21) | c(x.z(), dz);
  }

  float cell_ = 0;
  std::unordered_map<uint64_t, std::pair<uint32_t, uint32_t>> cells_;  // key -> range in by_cell_
  std::vector<uint32_t> by_cell_;
};

// The nearest `wanted` co-visible points of `point` among those within 1 and then 2 cells of the
// grid; false (out unfinished) when fewer than `wanted` are that near.
bool GridNeighbors(const Map& map, const PointHashGrid& grid, uint32_t point, size_t wanted,
                   std::vector<Candidate>& candidates, std::vector<uint32_t>* out) {
  const float cell_squared = grid.cell() * grid.cell();
  for (int ring = 1; ring <= 2 && grid.cell() > 0; ++ring) {
    // Cells within `ring` of the point's: every point within ring * cell is a candidate.
    candidates.clear();
    const float reach = ring * ring * cell_squared;
    grid.ForEachNear(map.points_in_world[point], ring, [&](uint32_t q) {
      const float d = SquaredDistance(map, point, q);
      if (q != point && d <= reach) candidates.emplace_back(d, q);
    });
    // Nearest first, co-visible ones kept; sorted in growing slices, as most points need only
    // the nearest few hundred candidates.
    out->clear();
    for (size_t done = 0; out->size() < wanted && done < candidates.size();) {
      const size_t next = std::min(candidates.size(), std::max(2 * wanted, 2 * done));
      if (next < candidates.size())
        std::nth_element(candidates.begin() + done, candidates.begin() + next, candidates.end());
      std::sort(candidates.begin() + done, candidates.begin() + next);
      for (; done < next && out->size() < wanted; ++done)
        if (Covisible(map, point, candidates[done].second)) out->push_back(candidates[done].second);
    }
    if (out->size() == wanted) return true;
  }
  return false;
}

}  // namespace

MapIndex BuildMapIndex(const Map& map, int num_neighbors, int num_threads, NeighborSearch search) {
  MapIndex index;
  index.num_neighbors = num_neighbors;
  IndexEntries(map, &index);
  const size_t num_points = map.num_points();
  std::vector<std::vector<uint32_t>> neighbors(num_points);
  if (num_neighbors > 0 && map.stored_num_neighbors == num_neighbors &&
      map.stored_neighbor_offsets.size() == num_points + 1) {
    // The stored lists, nearest first by (squared distance, id) as the search orders them.
    index.neighbors_from_map = true;
    if (!map.stored_neighbor_ranks.empty()) {
      // Each neighbour to its place: the index's CSR directly.
      index.neighbor_offsets = map.stored_neighbor_offsets;
      index.neighbors.resize(map.stored_neighbors.size());
      ParallelFor(num_points, num_threads, [&](size_t begin, size_t end) {
        for (size_t p = begin; p < end; ++p) {
          const uint32_t first = map.stored_neighbor_offsets[p], last = map.stored_neighbor_offsets[p + 1];
          for (uint32_t k = first; k < last; ++k)
            index.neighbors[first + map.stored_neighbor_ranks[k]] = map.stored_neighbors[k];
        }
      });
      return index;
    }
    ParallelFor(num_points, num_threads, [&](size_t begin, size_t end) {
      std::vector<Candidate> candidates;
      for (size_t p = begin; p < end; ++p) {
        candidates.clear();
        for (uint32_t k = map.stored_neighbor_offsets[p]; k < map.stored_neighbor_offsets[p + 1]; ++k)
          candidates.emplace_back(SquaredDistance(map, static_cast<uint32_t>(p), map.stored_neighbors[k]),
                                  map.stored_neighbors[k]);
        std::sort(candidates.begin(), candidates.end());
        neighbors[p].reserve(candidates.size());
        for (const Candidate& c : candidates) neighbors[p].push_back(c.second);
      }
    });
  } else if (num_neighbors > 0) {
    // Nearest co-visible neighbours per point, by (squared distance, id): from the grid where
    // the point's cells hold enough, else by enumerating all its co-visible points.
    const size_t wanted = static_cast<size_t>(num_neighbors);
    const CovisibleEnumerator covisible(map);
    const std::optional<PointHashGrid> grid =
        search == NeighborSearch::kGrid && num_points > 0
            ? std::make_optional<PointHashGrid>(map, covisible, wanted)
            : std::nullopt;
    ParallelFor(num_points, num_threads, [&](size_t begin, size_t end) {
      std::vector<uint32_t> stamp(num_points, 0);
      std::vector<Candidate> candidates;
      for (size_t p = begin; p < end; ++p) {
        const uint32_t point = static_cast<uint32_t>(p);
        if (grid && GridNeighbors(map, *grid, point, wanted, candidates, &neighbors[p])) continue;
        covisible.Enumerate(point, wanted, stamp, candidates, &neighbors[p]);
      }
    });
  }
  index.neighbor_offsets.assign(num_points + 1, 0);
  for (size_t p = 0; p < num_points; ++p)
    index.neighbor_offsets[p + 1] = index.neighbor_offsets[p] + static_cast<uint32_t>(neighbors[p].size());
  index.neighbors.reserve(index.neighbor_offsets.back());
  for (const auto& list : neighbors) index.neighbors.insert(index.neighbors.end(), list.begin(), list.end());
  return index;
}

std::shared_ptr<const MapIndex> BuildIndexReleasingStoredNeighbors(Map* map, int num_neighbors,
                                                                   int num_threads) {
  auto index = std::make_shared<const MapIndex>(BuildMapIndex(*map, num_neighbors, num_threads));
  map->stored_num_neighbors = 0;
  std::vector<uint32_t>().swap(map->stored_neighbor_offsets);
  std::vector<uint32_t>().swap(map->stored_neighbors);
  std::vector<uint8_t>().swap(map->stored_neighbor_ranks);
  return index;
}

void StoreNeighbors(const MapIndex& index, Map* map) {
  map->stored_num_neighbors = 0;
  map->stored_neighbor_offsets.clear();
  map->stored_neighbors.clear();
  map->stored_neighbor_ranks.clear();
  if (index.num_neighbors <= 0) return;
  map->stored_num_neighbors = index.num_neighbors;
  map->stored_neighbor_offsets = index.neighbor_offsets;
  map->stored_neighbors.resize(index.neighbors.size());
  const bool ranked = index.num_neighbors <= 256;
  if (ranked) map->stored_neighbor_ranks.resize(index.neighbors.size());
  std::vector<std::pair<uint32_t, uint32_t>> by_id;  // (id, place nearest first)
  for (size_t p = 0; p + 1 < index.neighbor_offsets.size(); ++p) {
    const uint32_t first = index.neighbor_offsets[p], last = index.neighbor_offsets[p + 1];
    by_id.clear();
    for (uint32_t k = first; k < last; ++k) by_id.emplace_back(index.neighbors[k], k - first);
    std::sort(by_id.begin(), by_id.end());
    for (uint32_t k = first; k < last; ++k) {
      map->stored_neighbors[k] = by_id[k - first].first;
      if (ranked) map->stored_neighbor_ranks[k] = static_cast<uint8_t>(by_id[k - first].second);
    }
  }
}

}  // namespace rigloc
