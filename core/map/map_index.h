// Indices derived from a Map once at load time, for prioritized matching:
//  - the (word, point) entries of each point (point -> entries);
//  - for each point its `num_neighbors` nearest points in 3D among those seen together with it in
//    a mapping image (Active Search's co-visible neighbours, Sattler et al. PAMI 2017, sec. 4).
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "core/map/map.h"

namespace rigloc {

struct MapIndex {
  std::vector<uint32_t> point_entry_offsets;  // CSR over points
  std::vector<uint32_t> point_entries;        // entry indices into map.entry_points / codes
  std::vector<uint32_t> entry_words;          // word of each entry
  std::vector<uint32_t> neighbor_offsets;     // CSR over points
  std::vector<uint32_t> neighbors;            // nearest co-visible points, nearest first
  int num_neighbors = 0;
  bool neighbors_from_map = false;  // the map's stored lists (Map::stored_neighbors) were used

  size_t MemoryBytes() const;
};

// How the co-visible neighbours are found; both give the same lists.
//  kEnumerate: every point of every image that saw the point (tens of thousands per point on a
//    dense map); kGrid (default): the points in the 27 grid cells around the point (then 125),
//    nearest first, checked for co-visibility; exact when `num_neighbors` co-visible points lie
//    within the cell size (twice it; anything outside those cells is farther), otherwise that
//    point is enumerated.
enum class NeighborSearch { kGrid, kEnumerate };

// When the map stores lists for num_neighbors (Map::stored_num_neighbors), they are used (in
// nearest-first order again) instead of a search: the same index.
MapIndex BuildMapIndex(const Map& map, int num_neighbors, int num_threads,
                       NeighborSearch search = NeighborSearch::kGrid);

// The index's neighbour lists into the map (Map::stored_neighbors), for WriteMapFile.
void StoreNeighbors(const MapIndex& index, Map* map);

// BuildMapIndex, then the map's stored lists released (the index holds them): what a program
// that loads a map to localize does, so that the lists are held once.
std::shared_ptr<const MapIndex> BuildIndexReleasingStoredNeighbors(Map* map, int num_neighbors,
                                                                   int num_threads);

// Whether two points were seen together in a mapping image (sorted image lists).
bool Covisible(const Map& map, uint32_t point_a, uint32_t point_b);

}  // namespace rigloc
