// The synthetic world's car-rig options (docs/SIMULATION.md): six cameras, a mapped segment,
// triangulated map points, unsynchronized exposures; and their bad values.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include "core/sim/world.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {

SimOptions CarRig() {
  SimOptions options;
  options.rig_layout = "car6";
  options.map_points = "triangulate";
  options.map_segment_length = 10;
  options.map_frame_spacing = 10;
  options.query_frame_spacing = 2;
  options.loop_length = 300;
  options.conditions = {"sunny"};
  return options;
}

TEST(SimTest, CarRigWithATwoFrameTriangulatedMap) {
  const SimWorld world = SimulateWorld(CarRig());
  ASSERT_EQ(world.rig.cameras.size(), 6u);
  EXPECT_EQ(world.model.images.size(), 12u);  // two rig frames
  ASSERT_GT(world.model.points3D.size(), 100u);
  // Triangulated from keypoints: close to the truth, but not the truth plus isotropic noise.
  // Each map point is the world point its track observed.
  std::vector<double> errors;
  for (const auto& [id, point] : world.model.points3D) {
    double best = 1e9;
    for (const SimPoint& p : world.points) best = std::min(best, (p.position - point.xyz).norm());
    errors.push_back(best);
    if (errors.size() >= 200) break;
  }
  std::sort(errors.begin(), errors.end());
  EXPECT_LT(errors[errors.size() / 2], 0.1);
  // The queries drive along the mapped 10 m only.
  const auto& truth = world.queries[0].ground_truth;
  ASSERT_GE(truth.size(), 5u);
  EXPECT_LT((truth.back().world_from_rig.translation - truth.front().world_from_rig.translation).norm(), 11.0);
}

TEST(SimTest, BadCarRigOptionsAreNamed) {
  SimOptions options = CarRig();
  options.map_points = "guess";
  test::ExpectInputError([&] { options.Check(); }, {"map_points = guess"});
  options = CarRig();
  options.map_segment_length = -1;
  test::ExpectInputError([&] { options.Check(); }, {"map_segment_length"});
  options = CarRig();
  options.camera_trigger_offset_s = 0.5;
  test::ExpectInputError([&] { options.Check(); }, {"camera_trigger_offset_s"});
  options = CarRig();
  options.rig_layout = "car7";
  test::ExpectInputError([&] { options.Check(); }, {"rig_layout = car7", "car6"});
}

// Per-dimension mean of every descriptor of a traversal.
std::vector<double> MeanDescriptor(const QueryTraversal& traversal) {
  std::vector<double> mean(kDescriptorDim, 0);
  size_t n = 0;
  for (const RigFrame& frame : traversal.frames)
    for (const FeatureSet& camera : frame.cameras) {
      for (size_t i = 0; i < camera.size(); ++i)
        for (int k = 0; k < kDescriptorDim; ++k) mean[k] += camera.descriptors[i * kDescriptorDim + k];
      n += camera.size();
    }
  for (double& m : mean) m /= std::max<size_t>(n, 1);
  return mean;
}

// Spread over the dimensions of log(a_k / b_k): how unevenly the components changed (a mere
// change of the clutter's share moves every component's mean alike).
double LogRatioSpread(const std::vector<double>& a, const std::vector<double>& b) {
  std::vector<double> logs;
  for (size_t k = 0; k < a.size(); ++k)
    if (a[k] > 0 && b[k] > 0) logs.push_back(std::log(a[k] / b[k]));
  double mean = 0, squares = 0;
  for (double x : logs) mean += x / logs.size();
  for (double x : logs) squares += (x - mean) * (x - mean) / logs.size();
  return std::sqrt(squares);
}

// The hard condition (issue 20): fewer features, an appearance change that moves every
// descriptor the same way, and the other conditions' queries untouched by its presence.
TEST(SimTest, NightIsHarderAndLeavesTheOtherConditionsAlone) {
  SimOptions options;
  options.loop_length = 300;
  options.conditions = {"sunny", "overcast"};
  const SimWorld day = SimulateWorld(options);
  options.conditions = {"sunny", "overcast", "night"};
  const SimWorld night = SimulateWorld(options);
  ASSERT_EQ(night.queries.size(), 3u);
  EXPECT_EQ(night.queries[2].condition.name, "night");
  // Appending a condition changes nothing before it.
  for (size_t q = 0; q < 2; ++q) {
    const auto& a = day.queries[q].traversal.frames;
    const auto& b = night.queries[q].traversal.frames;
    ASSERT_EQ(a.size(), b.size());
    for (size_t f = 0; f < a.size(); ++f)
      for (size_t c = 0; c < a[f].cameras.size(); ++c) {
        EXPECT_EQ(a[f].cameras[c].keypoints, b[f].cameras[c].keypoints);
        EXPECT_EQ(a[f].cameras[c].descriptors, b[f].cameras[c].descriptors);
      }
  }
  // The appearance change scales each descriptor component by its own gain; the day
  // conditions' different noise and clutter do not.
  const auto sunny = MeanDescriptor(night.queries[0].traversal);
  const auto overcast = MeanDescriptor(night.queries[1].traversal);
  const auto dark = MeanDescriptor(night.queries[2].traversal);
  // Measured: 0.092 against 0.045 (the gains' sigma is 0.09); without the gains night's
  // spread is the day conditions'.
  EXPECT_GT(LogRatioSpread(dark, sunny), 1.5 * LogRatioSpread(overcast, sunny));
  // Same frames and ground truth as the day conditions (the delay is in the features only).
  EXPECT_EQ(night.queries[2].ground_truth.size(), night.queries[0].ground_truth.size());
  test::ExpectInputError([] { ConditionByName("dawn"); }, {"condition 'dawn'", "night", "dusk"});
}

}  // namespace
}  // namespace rigloc
