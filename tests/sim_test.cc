// The synthetic world's car-rig options (docs/SIMULATION.md): six cameras, a mapped segment,
// triangulated map points, unsynchronized exposures; and their bad values.
#include <gtest/gtest.h>

#include <algorithm>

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

}  // namespace
}  // namespace rigloc
