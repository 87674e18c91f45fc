#include "core/map/map_index.h"

#include <algorithm>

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

MapIndex BuildMapIndex(const Map& map, int num_neighbors, int num_threads) {
  MapIndex index;
  index.num_neighbors = num_neighbors;
  const size_t num_points = map.num_points();
  // point -> entries
  index.entry_words.resize(map.num_entries());
  for (size_t w = 0; w < map.num_words(); ++w)
    for (uint32_t e = map.word_offsets[w]; e < map.word_offsets[w + 1]; ++e)
      index.entry_words[e] = static_cast<uint32_t>(w);
  index.point_entry_offsets.assign(num_points + 1, 0);
  for (uint32_t point : map.entry_points) ++index.point_entry_offsets[point + 1];
  for (size_t p = 0; p < num_points; ++p)
    index.point_entry_offsets[p + 1] += index.point_entry_offsets[p];
  index.point_entries.resize(map.num_entries());
  std::vector<uint32_t> fill(index.point_entry_offsets.begin(), index.point_entry_offsets.end() - 1);
  for (size_t e = 0; e < map.num_entries(); ++e)
    index.point_entries[fill[map.entry_points[e]]++] = static_cast<uint32_t>(e);

  // image -> points
  std::vector<uint32_t> image_offsets(map.images.size() + 1, 0);
  for (uint32_t image : map.point_images) ++image_offsets[image + 1];
  for (size_t i = 0; i < map.images.size(); ++i) image_offsets[i + 1] += image_offsets[i];
  std::vector<uint32_t> image_points(map.point_images.size());
  {
    std::vector<uint32_t> cursor(image_offsets.begin(), image_offsets.end() - 1);
    for (size_t p = 0; p < num_points; ++p)
      for (uint32_t k = map.point_image_offsets[p]; k < map.point_image_offsets[p + 1]; ++k)
        image_points[cursor[map.point_images[k]]++] = static_cast<uint32_t>(p);
  }

  // Nearest co-visible neighbours per point.
  std::vector<std::vector<uint32_t>> neighbors(num_points);
  if (num_neighbors > 0) {
    ParallelFor(num_points, num_threads, [&](size_t begin, size_t end) {
      std::vector<uint32_t> stamp(num_points, 0);
      std::vector<std::pair<float, uint32_t>> candidates;
      for (size_t p = begin; p < end; ++p) {
        candidates.clear();
        const uint32_t mark = static_cast<uint32_t>(p + 1);
        stamp[p] = mark;
        for (uint32_t k = map.point_image_offsets[p]; k < map.point_image_offsets[p + 1]; ++k) {
          const uint32_t image = map.point_images[k];
          for (uint32_t j = image_offsets[image]; j < image_offsets[image + 1]; ++j) {
            const uint32_t q = image_points[j];
            if (stamp[q] == mark) continue;
            stamp[q] = mark;
            candidates.emplace_back(
                static_cast<float>((map.points_in_world[q] - map.points_in_world[p]).squaredNorm()), q);
          }
        }
        // The `keep` nearest by (distance, id), in that order: selection, then a sort of those.
        const size_t keep = std::min<size_t>(candidates.size(), num_neighbors);
        if (keep < candidates.size())
          std::nth_element(candidates.begin(), candidates.begin() + keep, candidates.end());
        std::sort(candidates.begin(), candidates.begin() + keep);
        neighbors[p].reserve(keep);
        for (size_t i = 0; i < keep; ++i) neighbors[p].push_back(candidates[i].second);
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

}  // namespace rigloc
