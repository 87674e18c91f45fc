#include "core/matching/active_search.h"
#include "core/types/features.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace rigloc {
namespace {

float SquaredDistance(const float* a, const float* b) {
  float sum = 0;
  for (int k = 0; k < kDescriptorDim; ++k) {
    const float d = a[k] - b[k];
    sum += d * d;
  }
  return sum;
}

}  // namespace

double CameraFactor(size_t matches_in_camera) {
  return std::log(static_cast<double>(matches_in_camera) + 1) / std::log(6.0) + 1;
}

int SelectNextCamera(const std::vector<double>& next_costs, const std::vector<size_t>& matches,
                     bool balance_cameras) {
  int best_camera = -1;
  double best_priority = std::numeric_limits<double>::infinity();
  for (size_t c = 0; c < next_costs.size(); ++c) {
    if (!std::isfinite(next_costs[c])) continue;
    const double priority = next_costs[c] * (balance_cameras ? CameraFactor(matches[c]) : 1.0);
    if (priority < best_priority) {
      best_priority = priority;
      best_camera = static_cast<int>(c);
    }
  }
  return best_camera;
}

bool ActiveSearchOptions::IsValid(std::string* error) const {
  if (!(ratio_3d2d > 0 && ratio_3d2d <= 1)) {
    *error = "ratio_3d2d = " + std::to_string(ratio_3d2d) + ". Violated constraint: 0 < r <= 1";
    return false;
  }
  if (!(neighbor_distance_factor > 0)) {
    *error = "neighbor_distance_factor = " + std::to_string(neighbor_distance_factor) +
             ". Violated constraint: > 0";
    return false;
  }
  return true;
}

ActiveSearchMatcher::ActiveSearchMatcher(const Map& map, const MapIndex& index,
                                         const PreparedFrame& frame, std::vector<uint32_t> cameras,
                                         const MatchingOptions& matching,
                                         const ActiveSearchOptions& options,
                                         const CandidateFilter* filter)
    : map_(map),
      index_(index),
      frame_(frame),
      ratio_2d3d_(matching.ratio_2d3d),
      options_(options),
      filter_(filter),
      cameras_(std::move(cameras)),
      states_(frame.cameras.size()),
      matches_in_camera_(frame.cameras.size(), 0),
      next_costs_(frame.cameras.size()),
      table_(static_cast<size_t>(map.pq.num_subspaces()) * ProductQuantizer::kNumCentroids),
      decoded_(kDescriptorDim) {
  const size_t num_words = static_cast<size_t>(map.vocabulary.num_words());
  for (uint32_t c : cameras_) {
    const PreparedCamera& camera = frame.cameras[c];
    CameraState& state = states_[c];
    state.feature_matched.assign(camera.size(), 0);
    state.point_matched.assign((map.num_points() + 63) / 64, 0);
    state.word_begin.assign(num_words + 1, 0);
    for (uint32_t i = 0; i < camera.size(); ++i) {
      const int word = camera.words[i];
      if (word < 0 || static_cast<size_t>(word) >= num_words || map.WordSize(word) == 0) continue;
      state.order.push_back(i);
      ++state.word_begin[word + 1];
    }
    for (size_t w = 0; w < num_words; ++w) state.word_begin[w + 1] += state.word_begin[w];
    state.word_features.resize(state.order.size());
    std::vector<uint32_t> fill(state.word_begin.begin(), state.word_begin.end() - 1);
    for (uint32_t i : state.order) state.word_features[fill[camera.words[i]]++] = i;
    // By ascending cost, stable (ties keep feature order): a counting sort over the costs, as
    // thousands of features with small integer costs are sorted per camera and frame (a
    // comparison sort was 3.6 % of a robotcar frame in `rig` mode).
    std::vector<uint32_t> cost_begin(1, 0);
    for (uint32_t i : state.order) {
      const size_t cost = map.WordSize(camera.words[i]);
      if (cost + 2 > cost_begin.size()) cost_begin.resize(cost + 2, 0);
      ++cost_begin[cost + 1];
    }
    for (size_t k = 1; k < cost_begin.size(); ++k) cost_begin[k] += cost_begin[k - 1];
    std::vector<uint32_t> sorted(state.order.size());
    for (uint32_t i : state.order) sorted[cost_begin[map.WordSize(camera.words[i])]++] = i;
    state.order = std::move(sorted);
  }
}

void ActiveSearchMatcher::StopCamera(uint32_t camera) { states_[camera].stopped = true; }

bool ActiveSearchMatcher::PointMatched(uint32_t camera, uint32_t point) const {
  return (states_[camera].point_matched[point / 64] >> (point % 64)) & 1;
}

void ActiveSearchMatcher::AddMatch(const Match2D3D& match, std::vector<Match2D3D>* out) {
  out->push_back(match);
  states_[match.camera].feature_matched[match.feature] = 1;
  states_[match.camera].point_matched[match.point / 64] |= uint64_t(1) << (match.point % 64);
  ++matches_in_camera_[match.camera];
  ++stats_.matches;
}

bool ActiveSearchMatcher::NextBatch(size_t max_new, std::vector<Match2D3D>* out) {
  const size_t start = out->size();
  bool any_left = true;
  while (out->size() - start < max_new) {
    // The next feature across cameras: smallest cost * c_I (Geppert et al. 2019, eq. 1).
    std::fill(next_costs_.begin(), next_costs_.end(), std::numeric_limits<double>::infinity());
    for (uint32_t c : cameras_) {
      CameraState& state = states_[c];
      if (state.stopped) continue;
      while (state.next < state.order.size() && state.feature_matched[state.order[state.next]])
        ++state.next;
      if (state.next >= state.order.size()) continue;
      next_costs_[c] =
          static_cast<double>(map_.WordSize(frame_.cameras[c].words[state.order[state.next]]));
    }
    const int best_camera =
        SelectNextCamera(next_costs_, matches_in_camera_, options_.balance_cameras);
    if (best_camera < 0) {
      any_left = false;
      break;
    }
    CameraState& state = states_[best_camera];
    TryFeature(static_cast<uint32_t>(best_camera), state.order[state.next++], out);
  }
  return any_left || out->size() > start;
}

bool ActiveSearchMatcher::NearestFeatures(uint32_t camera, uint32_t point, int64_t* best_feature,
                                          float* best, float* second) {
  const CameraState& state = states_[camera];
  const PreparedCamera& prepared = frame_.cameras[camera];
  *best_feature = -1;
  *best = *second = std::numeric_limits<float>::infinity();
  for (uint32_t k = index_.point_entry_offsets[point]; k < index_.point_entry_offsets[point + 1];
       ++k) {
    const uint32_t entry = index_.point_entries[k];
    const int word = static_cast<int>(index_.entry_words[entry]);
    const uint32_t begin = state.word_begin[word], end = state.word_begin[word + 1];
    if (begin == end) continue;
    // Decode the point's mean descriptor for this word: centroid + PQ residual.
    map_.pq.Decode(map_.EntryCode(entry), decoded_.data());
    const float* centroid = map_.vocabulary.centroids().row(word).data();
    for (int d = 0; d < kDescriptorDim; ++d) decoded_[d] += centroid[d];
    for (uint32_t j = begin; j < end; ++j) {
      const uint32_t feature = state.word_features[j];
      if (filter_ && !(*filter_)(camera, feature, point)) continue;
      ++stats_.descriptor_comparisons;
      const float distance = SquaredDistance(decoded_.data(), prepared.descriptors.row(feature).data());
      if (distance < *best) {
        if (static_cast<int64_t>(feature) != *best_feature) *second = *best;
        *best = distance;
        *best_feature = feature;
      } else if (distance < *second && static_cast<int64_t>(feature) != *best_feature) {
        *second = distance;
      }
    }
  }
  return *best_feature >= 0;
}

void ActiveSearchMatcher::TryFeature(uint32_t camera, uint32_t feature,
                                     std::vector<Match2D3D>* out) {
  ++stats_.features;
  const PreparedCamera& prepared = frame_.cameras[camera];
  TwoNearest nearest;
  stats_.descriptor_comparisons += FindTwoNearestInWord(
      map_, prepared.descriptors.row(feature).data(), prepared.words[feature], table_.data(),
      &nearest, filter_, camera, feature);
  if (nearest.best_entry < 0) return;
  // A lone candidate has no second neighbour for the ratio test. Without a prior it is rejected;
  // with one, the prior removed its competitors, and the 3D->2D check below must vouch for it
  // (a tight prior, e.g. predicted by the fusion, leaves many words with one candidate).
  const bool lone = !std::isfinite(nearest.second);
  if (lone && !(filter_ && options_.bidirectional)) return;
  const float ratio2 = static_cast<float>(ratio_2d3d_ * ratio_2d3d_);
  if (!lone && !(nearest.best < ratio2 * nearest.second)) {
    ++stats_.rejected_by_ratio;
    return;
  }
  const uint32_t point = map_.entry_points[nearest.best_entry];
  if (PointMatched(camera, point)) return;
  if (options_.bidirectional) {
    // 3D->2D check: the generating feature must be the point's best feature, and distinctive.
    int64_t best_feature;
    float best, second;
    const float ratio_back = static_cast<float>(options_.ratio_3d2d * options_.ratio_3d2d);
    if (!NearestFeatures(camera, point, &best_feature, &best, &second) ||
        best_feature != static_cast<int64_t>(feature) ||
        (std::isfinite(second) && !(best < ratio_back * second))) {
      ++stats_.rejected_by_back_match;
      return;
    }
  }
  Match2D3D match;
  match.camera = camera;
  match.feature = feature;
  match.point = point;
  match.distance = std::sqrt(nearest.best);
  AddMatch(match, out);
  if (options_.back_matching) BackMatchNeighbors(camera, point, match.distance, out);
}

void ActiveSearchMatcher::BackMatchNeighbors(uint32_t camera, uint32_t point,
                                             float generating_distance,
                                             std::vector<Match2D3D>* out) {
  const float ratio_back = static_cast<float>(options_.ratio_3d2d * options_.ratio_3d2d);
  const float max_distance = static_cast<float>(options_.neighbor_distance_factor) *
                             generating_distance;
  const float max_squared = max_distance * max_distance;
  for (uint32_t k = index_.neighbor_offsets[point]; k < index_.neighbor_offsets[point + 1]; ++k) {
    const uint32_t neighbor = index_.neighbors[k];
    if (PointMatched(camera, neighbor)) continue;
    int64_t best_feature;
    float best, second;
    if (!NearestFeatures(camera, neighbor, &best_feature, &best, &second)) continue;
    if (states_[camera].feature_matched[best_feature]) continue;
    if (best > max_squared) continue;
    if (std::isfinite(second) && !(best < ratio_back * second)) continue;
    Match2D3D match;
    match.camera = camera;
    match.feature = static_cast<uint32_t>(best_feature);
    match.point = neighbor;
    match.distance = std::sqrt(best);
    ++stats_.back_matches;
    AddMatch(match, out);
  }
}

}  // namespace rigloc
