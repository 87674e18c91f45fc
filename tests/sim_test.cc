// The synthetic world's car-rig options (docs/SIMULATION.md): six cameras, a mapped segment,
// triangulated map points, unsynchronized exposures; the city (a street grid, its route and its
// buildings' occlusion); and their bad values.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include "core/sim/city.h"
#include "core/sim/road.h"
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

// A repeat traversal ("sunny-2") has its condition's parameters and draws of its own, and
// leaves the conditions before it alone; bad names and a condition listed twice are named.
TEST(SimTest, ARepeatTraversalDrawsAnewUnderTheSameCondition) {
  const ConditionOptions repeat = ConditionByName("night-2");
  EXPECT_EQ(repeat.name, "night-2");
  EXPECT_EQ(repeat.descriptor_noise, NightCondition().descriptor_noise);
  EXPECT_EQ(repeat.exposure_delay_sigma_s, NightCondition().exposure_delay_sigma_s);
  EXPECT_EQ(ConditionByName("sunny-99").name, "sunny-99");
  EXPECT_EQ(RepeatedCondition("night-3"), "night");
  EXPECT_EQ(RepeatedCondition("night"), "night");
  EXPECT_EQ(RepeatedCondition("night-1"), "night-1");
  EXPECT_EQ(RepeatedCondition("night-100"), "night-100");
  for (const char* bad : {"sunny-1", "sunny-0", "sunny-100", "sunny-", "-2", "dawn-2", "sunny-2-2", "sunny-x"})
    test::ExpectInputError([bad] { ConditionByName(bad); }, {std::string("condition '") + bad + "'", "NAME-K"});
  SimOptions options;
  options.loop_length = 300;
  options.conditions = {"sunny", "sunny"};
  test::ExpectInputError([&] { options.Check(); }, {"'sunny' is listed twice", "sunny-2"});
  options.conditions = {"sunny"};
  const SimWorld one = SimulateWorld(options);
  options.conditions = {"sunny", "sunny-2"};
  const SimWorld two = SimulateWorld(options);
  ASSERT_EQ(two.queries.size(), 2u);
  EXPECT_EQ(two.queries[1].condition.name, "sunny-2");
  const auto& first = one.queries[0].traversal.frames;
  ASSERT_EQ(first.size(), two.queries[0].traversal.frames.size());
  for (size_t f = 0; f < first.size(); ++f)
    EXPECT_EQ(first[f].cameras[0].keypoints, two.queries[0].traversal.frames[f].cameras[0].keypoints);
  // Drawn anew: another start on the loop, other GPS fixes.
  const auto& second = two.queries[1];
  ASSERT_FALSE(second.ground_truth.empty());
  EXPECT_GT((second.ground_truth[0].world_from_rig.translation -
             one.queries[0].ground_truth[0].world_from_rig.translation).norm(), 1.0);
  EXPECT_NE(second.traversal.gps[0].position_in_world, one.queries[0].traversal.gps[0].position_in_world);
}

// The route drives every street (each stretch's quarter points lie on it), closes without a
// U-turn, and its length is the streets plus the serpentines' connecting legs.
TEST(CityTest, TheRouteDrivesEveryStreet) {
  const CityGrid city(4, 2, 100, 11);
  EXPECT_DOUBLE_EQ(city.street_length(), 100 * (3 * 4 + 5 * 2));
  const auto streets = city.Streets();
  EXPECT_EQ(streets.size(), 3u * 4 + 5u * 2);
  const auto corners = city.Route();
  const RoadLoop road = RoadLoop::Through(corners, 9);
  // Each serpentine joins its streets with one block per row (column) turned into; every corner
  // is a right angle whose arc of radius 9 m cuts (2 - pi / 2) r.
  EXPECT_EQ(corners.size(), 14u);
  EXPECT_NEAR(road.length(), city.street_length() + 100 * (2 + 4) - 14 * (2 - M_PI / 2) * 9, 0.5);
  std::vector<Eigen::Vector2d> samples;
  for (double s = 0; s < road.length(); s += 0.5) samples.push_back(road.Position(s));
  for (const auto& street : streets)
    for (double f : {0.25, 0.5, 0.75}) {
      const Eigen::Vector2d point = street.from + f * (street.to - street.from);
      double nearest = 1e9;
      for (const auto& sample : samples) nearest = std::min(nearest, (sample - point).norm());
      EXPECT_LT(nearest, 0.5) << "street " << street.from.transpose() << " -> " << street.to.transpose();
    }
  // Turns are rounded: the heading never jumps by more than a few degrees per metre.
  for (double s = 0; s < road.length(); s += 1) {
    const double turn = std::remainder(road.Heading(s + 1) - road.Heading(s), 2 * M_PI);
    EXPECT_LT(std::abs(turn), 0.2) << "at " << s << " m";
  }
}

// A line through a block is hidden; one along a street, or to a facade point, is not.
TEST(CityTest, BuildingsOccludeOnlyWhatIsBehindThem) {
  const CityGrid city(2, 2, 100, 11);  // intersections at -100, 0, 100
  EXPECT_TRUE(city.Occluded({-50, -100}, {-50, 0}));   // across the south-west block
  EXPECT_FALSE(city.Occluded({-90, 0}, {90, 0}));      // along the middle street
  EXPECT_FALSE(city.Occluded({-50, 1.5}, {-40, 11}));  // a facade point of the street's north side
  EXPECT_TRUE(city.Occluded({-50, 1.5}, {-40, 30}));   // behind that facade
  EXPECT_TRUE(city.Occluded({-30, -1.5}, {5, 40}));    // diagonally across the block corner
  EXPECT_FALSE(city.Occluded({-5, -1.5}, {5, 40}));    // up the cross street
}

TEST(CityTest, BadCitiesAreNamed) {
  test::ExpectInputError([] { CityGrid(3, 2, 100, 11); }, {"3 x 2 blocks", "even"});
  test::ExpectInputError([] { CityGrid(0, 2, 100, 11); }, {"within 2..200"});
  test::ExpectInputError([] { CityGrid(2, 2, 20, 11); }, {"block size 20", "no room"});
  test::ExpectInputError([] { RoadLoop::Through({{0, 0}, {10, 0}, {0, 0}}, 5); }, {"repeats"});
  test::ExpectInputError([] { RoadLoop::Through({{0, 0}, {10, 0}, {5, 0}}, 5); }, {"U-turn"});
  SimOptions options;
  options.city_blocks_x = 2;
  options.city_blocks_y = 5;
  test::ExpectInputError([&] { options.Check(); }, {"2 x 5 blocks"});
  options.city_blocks_y = 2;
  options.map_segment_length = 10;
  test::ExpectInputError([&] { options.Check(); }, {"map_segment_length", "city"});
  options.map_segment_length = 0;
  options.query_length = -1;
  test::ExpectInputError([&] { options.Check(); }, {"query_length"});
}

// A small city: points line every street (none inside a block), mapping covers them, and the
// query traversals start anywhere on the route and drive query_length metres.
TEST(CityTest, ASmallCityWorld) {
  SimOptions options;
  options.city_blocks_x = 2;
  options.city_blocks_y = 2;
  options.city_block_size = 80;
  options.facade_density = 0.3;
  options.query_length = 200;
  options.conditions = {"sunny"};
  const SimWorld world = SimulateWorld(options);
  ASSERT_TRUE(world.city.has_value());
  ASSERT_GT(world.points.size(), 1000u);
  for (const SimPoint& point : world.points) {
    // Within a street's width of a grid line (x or y a multiple of 80, the grid's lines).
    const double dx = std::abs(std::remainder(point.position.x(), 80.0));
    const double dy = std::abs(std::remainder(point.position.y(), 80.0));
    ASSERT_LT(std::min(dx, dy), options.facade_offset + 1.5) << point.position.transpose();
    ASSERT_LT(std::max(std::abs(point.position.x()), std::abs(point.position.y())), 80 + 12.5);
  }
  EXPECT_GT(world.model.points3D.size(), world.points.size() * 8 / 10);
  ASSERT_EQ(world.queries.size(), 1u);
  const auto& truth = world.queries[0].ground_truth;
  ASSERT_GE(truth.size(), 19u);
  double driven = 0;
  for (size_t i = 1; i < truth.size(); ++i)
    driven += (truth[i].world_from_rig.translation - truth[i - 1].world_from_rig.translation).norm();
  EXPECT_NEAR(driven, 200, 25);
  // A camera's map points are never behind a building.
  for (const auto& [id, image] : world.model.images) {
    const Eigen::Vector3d centre = image.cam_from_world.Inverse().translation;
    for (const auto& point2D : image.points2D)
      if (point2D.point3D_id != kInvalidPoint3DId) {
        ASSERT_FALSE(world.city->Occluded(centre.head<2>(),
                                          world.model.points3D.at(point2D.point3D_id).xyz.head<2>()))
            << image.name;
      }
    if (id > 40) break;
  }
}

}  // namespace
}  // namespace rigloc
