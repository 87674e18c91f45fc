#include "core/matching/exhaustive_matcher.h"
#include "core/types/features.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <unordered_map>
#include <vector>

namespace rigloc {

bool MatchingOptions::IsValid(std::string* error) const {
  if (!(ratio_2d3d > 0 && ratio_2d3d <= 1)) {
    *error = "ratio_2d3d = " + std::to_string(ratio_2d3d) +
             ". Violated constraint: 0 < ratio_2d3d <= 1";
    return false;
  }
  if (!(single_entry_max_distance >= 0)) {
    *error = "single_entry_max_distance = " + std::to_string(single_entry_max_distance) +
             ". Violated constraint: >= 0";
    return false;
  }
  return true;
}

size_t FindTwoNearestInWord(const Map& map, const float* descriptor, int word, float* table,
                            TwoNearest* out, const CandidateFilter* filter, uint32_t camera,
                            uint32_t feature) {
  *out = TwoNearest();
  out->best = std::numeric_limits<float>::infinity();
  out->second = std::numeric_limits<float>::infinity();
  const size_t begin = map.word_offsets[word], end = map.word_offsets[word + 1];
  if (begin == end) return 0;
  // The entries that pass the filter; their distances come from a PQ table when there are many,
  // computed directly when there are few (a table costs as much as ~256 direct distances).
  constexpr size_t kDirectMax = 24;
  thread_local std::vector<uint32_t> passing;
  passing.clear();
  for (size_t e = begin; e < end; ++e)
    if (!filter || (*filter)(camera, feature, map.entry_points[e])) passing.push_back(static_cast<uint32_t>(e));
  if (passing.empty()) return 0;
  float residual[kDescriptorDim];
  const float* centroid = map.vocabulary.centroids().row(word).data();
  for (int k = 0; k < kDescriptorDim; ++k) residual[k] = descriptor[k] - centroid[k];
  const bool direct = passing.size() <= kDirectMax;
  if (!direct) map.pq.ComputeDistanceTable(residual, table);
  for (const uint32_t e : passing) {
    const float distance = direct ? map.pq.DirectDistance(residual, map.EntryCode(e))
                                  : map.pq.AsymmetricDistance(table, map.EntryCode(e));
    if (distance < out->best) {
      out->second = out->best;
      out->best = distance;
      out->best_entry = static_cast<int64_t>(e);
    } else if (distance < out->second) {
      out->second = distance;
    }
  }
  return passing.size();
}

std::vector<Match2D3D> MatchExhaustive(const Map& map, const PreparedFrame& frame,
                                       const MatchingOptions& options, MatchingStats* stats,
                                       const CandidateFilter* filter) {
  std::vector<float> table(static_cast<size_t>(map.pq.num_subspaces()) *
                           ProductQuantizer::kNumCentroids);
  const float ratio_squared = static_cast<float>(options.ratio_2d3d * options.ratio_2d3d);
  const float single_squared =
      static_cast<float>(options.single_entry_max_distance * options.single_entry_max_distance);
  std::vector<Match2D3D> matches;
  std::unordered_map<uint64_t, size_t> best_of_camera_point;
  for (size_t c = 0; c < frame.cameras.size(); ++c) {
    const PreparedCamera& camera = frame.cameras[c];
    for (size_t i = 0; i < camera.size(); ++i) {
      ++stats->features;
      TwoNearest nearest;
      stats->descriptor_comparisons += FindTwoNearestInWord(
          map, camera.descriptors.row(i).data(), camera.words[i], table.data(), &nearest, filter,
          static_cast<uint32_t>(c), static_cast<uint32_t>(i));
      if (nearest.best_entry < 0) continue;
      const bool single = !std::isfinite(nearest.second);
      const bool pass = single ? nearest.best < single_squared
                               : nearest.best < ratio_squared * nearest.second;
      if (!pass) {
        ++stats->rejected_by_ratio;
        continue;
      }
      Match2D3D match;
      match.camera = static_cast<uint32_t>(c);
      match.feature = static_cast<uint32_t>(i);
      match.point = map.entry_points[nearest.best_entry];
      match.distance = std::sqrt(nearest.best);
      const uint64_t key = (static_cast<uint64_t>(c) << 32) | match.point;
      const auto [it, inserted] = best_of_camera_point.emplace(key, matches.size());
      if (inserted)
        matches.push_back(match);
      else if (match.distance < matches[it->second].distance)
        matches[it->second] = match;
    }
  }
  stats->matches = matches.size();
  return matches;
}

}  // namespace rigloc
