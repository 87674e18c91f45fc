// Prioritized 2D-3D matching for rigs (Geppert et al. 2019, eq. 1, after Active Search, Sattler,
// Leibe, Kobbelt, PAMI 2017):
//  - every feature's cost is the size of its word's list (descriptor comparisons it will take);
//    within a camera features are taken by ascending cost; across cameras the next feature is the
//    one with the smallest cost * c_I, c_I = log(m_I + 1) / log(6) + 1 with m_I the matches found
//    so far in camera I, so matches spread over all cameras;
//  - 2D->3D: the two nearest (word, point) entries by PQ distance, ratio test (0.7); then the
//    point is matched back into the camera (3D->2D, the two nearest features of its word, ratio
//    test 0.6) and the match is dropped unless the generating feature is the point's best;
//  - back-matching: the new match's nearest co-visible map points (200) are matched 3D->2D into
//    the same camera (ratio 0.6, and at most twice the generating match's distance).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/map/map.h"
#include "core/map/map_index.h"
#include "core/matching/exhaustive_matcher.h"
#include "core/matching/prepared_frame.h"

namespace rigloc {

// Active Search's own; its 2D->3D ratio test is MatchingOptions' (exhaustive_matcher.h), the
// same for every mode.
struct ActiveSearchOptions {
  double ratio_3d2d = 0.6;
  bool bidirectional = true;   // check each 2D->3D match backwards
  bool back_matching = true;   // match co-visible neighbours 3D->2D
  double neighbor_distance_factor = 2.0;
  bool balance_cameras = true;  // c_I; false = plain ascending cost over all cameras

  bool IsValid(std::string* error) const;
};

// Camera factor of Geppert et al. 2019, eq. 1: c_I = log(m_I + 1) / log(6) + 1.
double CameraFactor(size_t matches_in_camera);

// The camera whose next feature has the smallest cost * c_I (cost +inf: nothing left); -1 if none.
int SelectNextCamera(const std::vector<double>& next_costs, const std::vector<size_t>& matches,
                     bool balance_cameras);

class ActiveSearchMatcher {
 public:
  // `cameras`: the cameras of the frame to match (all for the rig, one for the monocular mode).
  ActiveSearchMatcher(const Map& map, const MapIndex& index, const PreparedFrame& frame,
                      std::vector<uint32_t> cameras, const MatchingOptions& matching,
                      const ActiveSearchOptions& options, const CandidateFilter* filter = nullptr);

  // Appends up to `max_new` new matches (2D->3D and back-matched). Returns false once every
  // feature has been tried and nothing was added.
  bool NextBatch(size_t max_new, std::vector<Match2D3D>* out);
  // Stops taking features from a camera (Active Search's per-image stop).
  void StopCamera(uint32_t camera);
  size_t MatchesInCamera(uint32_t camera) const { return matches_in_camera_[camera]; }
  const MatchingStats& stats() const { return stats_; }

 private:
  struct CameraState {
    std::vector<uint32_t> order;  // features by ascending cost
    size_t next = 0;
    bool stopped = false;
    // The camera's features by word, for 3D->2D lookups: the features of word w are
    // word_features[word_begin[w] .. word_begin[w + 1]), ascending.
    std::vector<uint32_t> word_begin;
    std::vector<uint32_t> word_features;
    std::vector<char> feature_matched;
    // Points matched in this camera, one bit per map point (back-matching asks for each
    // co-visible neighbour, ~200 per match).
    std::vector<uint64_t> point_matched;
  };
  // Tries 2D->3D for one feature; appends the match and its back-matches.
  void TryFeature(uint32_t camera, uint32_t feature, std::vector<Match2D3D>* out);
  // Nearest and second-nearest unmatched feature of `camera` to a map point (over all the point's
  // entries); returns false if there is none.
  bool NearestFeatures(uint32_t camera, uint32_t point, int64_t* best_feature, float* best,
                       float* second);
  void BackMatchNeighbors(uint32_t camera, uint32_t point, float generating_distance,
                          std::vector<Match2D3D>* out);
  bool PointMatched(uint32_t camera, uint32_t point) const;
  void AddMatch(const Match2D3D& match, std::vector<Match2D3D>* out);

  const Map& map_;
  const MapIndex& index_;
  const PreparedFrame& frame_;
  double ratio_2d3d_;
  ActiveSearchOptions options_;
  const CandidateFilter* filter_;
  std::vector<uint32_t> cameras_;
  std::vector<CameraState> states_;  // indexed by camera
  std::vector<size_t> matches_in_camera_;
  MatchingStats stats_;
  std::vector<double> next_costs_;
  std::vector<float> table_;
  std::vector<float> decoded_;
};

}  // namespace rigloc
