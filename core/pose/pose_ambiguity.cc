#include "core/pose/pose_ambiguity.h"

#include <algorithm>
#include <cstdio>
#include <limits>
#include <random>

namespace rigloc {

bool AmbiguityOptions::IsValid(std::string* error) const {
  if (samples < 0 || max_inliers < 4) {
    *error = "samples = " + std::to_string(samples) + ", max_inliers = " +
             std::to_string(max_inliers) + ". Violated constraint: samples >= 0, max_inliers >= 4";
    return false;
  }
  if (!(min_rotation >= 0) || !(min_relative_offset >= 0)) {
    *error = "min_rotation = " + std::to_string(min_rotation) + ", min_relative_offset = " +
             std::to_string(min_relative_offset) + ". Violated constraint: both >= 0";
    return false;
  }
  if (!(min_explained_share >= 0 && min_explained_share <= 1)) {
    *error = "min_explained_share = " + std::to_string(min_explained_share) +
             ". Violated constraint: 0 <= share <= 1";
    return false;
  }
  if (!(max_cost_increase >= 0)) {
    *error = "max_cost_increase = " + std::to_string(max_cost_increase) +
             ". Violated constraint: >= 0";
    return false;
  }
  return true;
}

std::string PoseAmbiguity::Describe() const {
  if (!have_alternative) return "no distinct pose explains most of the " + std::to_string(inliers) + " inliers";
  char text[240];
  std::snprintf(text, sizeof(text),
                "a pose %.2f m and %.1f deg away fits the %zu inliers as well (cost %+.1f mean "
                "squared errors; it explains %zu of them)",
                offset_m, rotation_rad * 180 / M_PI, inliers, cost_increase, explained);
  return text;
}

namespace {

PoseAmbiguity ProbeInliers(const std::vector<Rigid3d>& cams_from_rig,
                           const std::vector<RigCorrespondence>& inliers, const Rigid3d& estimate,
                           double max_angular_error, const AmbiguityOptions& options);

}  // namespace

PoseAmbiguity ProbePoseAmbiguity(const std::vector<Rigid3d>& cams_from_rig,
                                 const std::vector<RigCorrespondence>& correspondences,
                                 const std::vector<char>& inlier_mask, const Rigid3d& rig_from_world,
                                 double max_angular_error, bool refine_estimate,
                                 const AmbiguityOptions& options) {
  std::vector<RigCorrespondence> inliers;
  for (size_t i = 0; i < correspondences.size() && i < inlier_mask.size(); ++i)
    if (inlier_mask[i] && correspondences[i].camera < cams_from_rig.size()) inliers.push_back(correspondences[i]);
  const size_t num_inliers = inliers.size();
  // Every k-th of many (a guided refinement's thousands): the question is answered as well by a
  // few hundred, and the costs are compared in units of the same inliers' mean error.
  if (options.max_inliers > 0 && inliers.size() > options.max_inliers) {
    std::vector<RigCorrespondence> kept;
    for (size_t k = 0; k < options.max_inliers; ++k) kept.push_back(inliers[k * inliers.size() / options.max_inliers]);
    inliers.swap(kept);
  }
  PoseAmbiguity result;
  if (inliers.size() >= 4 && options.enabled()) {
    result = ProbeInliers(cams_from_rig, inliers, rig_from_world, max_angular_error, options);
    // A hypothesis is refined only when it looks ambiguous as it is (rarely): refining lowers
    // its cost, so one that is not ambiguous unrefined is not once refined either.
    if (result.ambiguous && refine_estimate)
      result = ProbeInliers(cams_from_rig, inliers,
                            RefineRigPose(cams_from_rig, inliers, std::vector<char>(inliers.size(), 1),
                                          rig_from_world, max_angular_error),
                            max_angular_error, options);
  }
  result.inliers = num_inliers;
  return result;
}

namespace {

PoseAmbiguity ProbeInliers(const std::vector<Rigid3d>& cams_from_rig,
                           const std::vector<RigCorrespondence>& inliers, const Rigid3d& estimate,
                           double max_angular_error, const AmbiguityOptions& options) {
  PoseAmbiguity result;
  // The scale of "distinct": the inliers' median distance from the rig.
  const Rigid3d world_from_rig = estimate.Inverse();
  std::vector<double> distances;
  distances.reserve(inliers.size());
  for (const auto& inlier : inliers)
    distances.push_back((inlier.point_in_world - world_from_rig.translation).norm());
  std::nth_element(distances.begin(), distances.begin() + distances.size() / 2, distances.end());
  const double min_offset = options.min_relative_offset * distances[distances.size() / 2];
  const auto distinct_from = [&](const Rigid3d& a, const Rigid3d& b) {
    return (a.Inverse().translation - b.Inverse().translation).norm() > min_offset ||
           RotationAngle(a.rotation, b.rotation) > options.min_rotation;
  };
  const auto distinct = [&](const Rigid3d& candidate) { return distinct_from(candidate, estimate); };

  // MSAC's cost, stopping once it exceeds `bound` (the caller only wants costs below it).
  const double tau2 = max_angular_error * max_angular_error;
  const auto cost = [&](const Rigid3d& pose, double bound) {
    double sum = 0;
    for (const auto& inlier : inliers) {
      const double e = AngularError(cams_from_rig[inlier.camera], pose, inlier);
      sum += std::min(e * e, tau2);
      if (sum > bound) break;
    }
    return sum;
  };
  const double infinity = std::numeric_limits<double>::infinity();
  result.cost = cost(estimate, infinity);
  const double mean_squared = std::max(result.cost, 1e-300) / inliers.size();

  // A quick test first (Matas and Chum's T(d,d) in spirit): a pose that misses more than half
  // of a few inliers drawn at random cannot fit them all as well; most sampled poses stop there.
  std::mt19937_64 rng(options.seed);
  std::vector<size_t> order(inliers.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::shuffle(order.begin(), order.end(), rng);
  const size_t num_quick = std::min<size_t>(16, order.size());
  const auto passes_quick_test = [&](const Rigid3d& pose) {
    size_t missed = 0;
    for (size_t k = 0; k < num_quick; ++k) {
      const RigCorrespondence& inlier = inliers[order[k]];
      missed += !(AngularError(cams_from_rig[inlier.camera], pose, inlier) < max_angular_error);
      if (2 * missed > num_quick) return false;
    }
    return true;
  };

  // Samples of three inliers of one camera (the ambiguity of a patch is a camera's; its central
  // P3P costs 1 us against generalized P3P's 22), the camera drawn by its share of the inliers.
  std::vector<std::vector<size_t>> by_camera(cams_from_rig.size());
  for (size_t i = 0; i < inliers.size(); ++i) by_camera[inliers[i].camera].push_back(i);
  std::vector<size_t> eligible;  // inliers of cameras with at least three
  for (const auto& members : by_camera)
    if (members.size() >= 3) eligible.insert(eligible.end(), members.begin(), members.end());
  if (eligible.empty()) return result;
  std::uniform_int_distribution<size_t> pick_first(0, eligible.size() - 1);
  // The best few candidates that are distinct from each other too: with noisy samples of a
  // weakly constrained pose the cheapest raw candidate is often one just outside the estimate's
  // neighbourhood, while the other minimum (the mirror pose) only shows once refined.
  struct Candidate {
    Rigid3d pose;
    double cost;
  };
  std::vector<Candidate> kept;  // cheapest first, at most kCandidates
  constexpr size_t kCandidates = 3;
  const auto keep = [&](const Rigid3d& pose, double pose_cost) {
    for (auto it = kept.begin(); it != kept.end(); ++it) {
      if (distinct_from(pose, it->pose)) continue;
      // Near a kept one: it replaces that one if cheaper.
      if (pose_cost < it->cost) {
        kept.erase(it);
        break;
      }
      return;
    }
    kept.push_back({pose, pose_cost});
    std::sort(kept.begin(), kept.end(), [](const Candidate& x, const Candidate& y) { return x.cost < y.cost; });
    if (kept.size() > kCandidates) kept.pop_back();
  };
  for (int s = 0; s < options.samples; ++s) {
    const size_t a = eligible[pick_first(rng)];
    const std::vector<size_t>& members = by_camera[inliers[a].camera];
    std::uniform_int_distribution<size_t> pick(0, members.size() - 1);
    size_t b, c;
    do b = members[pick(rng)];
    while (b == a);
    do c = members[pick(rng)];
    while (c == a || c == b);
    const RigCorrespondence* sample[3] = {&inliers[a], &inliers[b], &inliers[c]};
    for (const Rigid3d& candidate : SolveMinimal(cams_from_rig, sample, true)) {
      if (!distinct(candidate) || !passes_quick_test(candidate)) continue;
      const double bound = kept.size() < kCandidates ? infinity : kept.back().cost;
      const double candidate_cost = cost(candidate, bound);
      if (candidate_cost < bound) keep(candidate, candidate_cost);
    }
  }
  if (kept.empty()) return result;
  // A minimal sample's pose is coarse: each kept one refined on what it explains (when that is
  // at least half the inliers) may fit better, and it must stay distinct to count.
  Rigid3d best = kept.front().pose;
  double best_cost = kept.front().cost;
  std::vector<char> mask;
  for (const Candidate& candidate : kept) {
    if (2 * CountInliers(cams_from_rig, inliers, candidate.pose, max_angular_error, &mask) < inliers.size())
      continue;
    const Rigid3d refined = RefineRigPose(cams_from_rig, inliers, mask, candidate.pose, max_angular_error);
    const double refined_cost = cost(refined, best_cost);
    if (refined_cost < best_cost && distinct(refined)) {
      best = refined;
      best_cost = refined_cost;
    }
  }
  result.have_alternative = true;
  result.rig_from_world = best;
  result.alternative_cost = best_cost;
  result.explained = CountInliers(cams_from_rig, inliers, best, max_angular_error, nullptr);
  result.inliers = inliers.size();
  result.offset_m = (best.Inverse().translation - world_from_rig.translation).norm();
  result.rotation_rad = RotationAngle(best.rotation, estimate.rotation);
  result.cost_increase = (best_cost - result.cost) / mean_squared;
  result.ambiguous = result.cost_increase <= options.max_cost_increase &&
                     result.explained >= options.min_explained_share * inliers.size();
  return result;
}

}  // namespace

}  // namespace rigloc
