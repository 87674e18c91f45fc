#include <gtest/gtest.h>

#include <chrono>

#include <random>
#include <unordered_map>

#include "core/eval/evaluation.h"
#include "core/geometry/geodetic.h"
#include "core/localizer/localizer.h"
#include "core/prior/pose_prior.h"
#include "tests/test_support.h"
#include "tests/test_world.h"

namespace rigloc {
namespace {

constexpr double kDeg = M_PI / 180;

TEST(PriorConeTest, AnalyticCases) {
  const Eigen::Vector3d apex(1, 2, 3), ray = Eigen::Vector3d::UnitX();
  auto in = [&](const Eigen::Vector3d& point, double alpha, double d) {
    return InPriorCone(apex, ray, apex + point, alpha, d);
  };
  EXPECT_TRUE(in({10, 0, 0}, 0.01, 0));              // on the ray
  EXPECT_FALSE(in({10, 1, 0}, 3 * kDeg, 0));          // 5.7 deg off, cone of 3 deg
  EXPECT_TRUE(in({10, 1, 0}, 6 * kDeg, 0));           // cone of 6 deg
  EXPECT_TRUE(in({10, 1, 0}, 3 * kDeg, 0.6));         // the sphere of 0.6 m reaches the cone
  EXPECT_FALSE(in({10, 1, 0}, 3 * kDeg, 0.3));
  EXPECT_FALSE(in({-10, 0, 0}, 10 * kDeg, 5));        // behind the camera
  EXPECT_TRUE(in({-10, 0, 0}, 10 * kDeg, 10.5));      // ... unless within d of the apex
  EXPECT_TRUE(in({0, 0, 0}, 0, 0));                   // the apex itself
  EXPECT_TRUE(in({0.5, 3, 0}, 1 * kDeg, 50));         // inside the uncertainty sphere
  // Heading uncertainty theta widens alpha to alpha + 2 theta (PriorFilter applies it).
  EXPECT_FALSE(in({10, 3, 0}, 1 * kDeg, 0));
  EXPECT_TRUE(in({10, 3, 0}, 1 * kDeg + 2 * 10 * kDeg, 0));
}

TEST(PriorFilterTest, FastTestAgreesWithTheAnalyticCone) {
  const auto& small = test::GetSmallWorld();
  const auto& query = small.world.queries[0];
  const PointGrid2D grid(small.map.points_in_world, 25);
  std::mt19937_64 rng(test::TestSeed());
  std::normal_distribution<double> n(0, 1);
  for (double theta : {0.0, 5 * kDeg, 50 * kDeg}) {
    PosePrior prior;
    prior.position_in_world = query.ground_truth[0].world_from_rig.translation;
    prior.heading = YawOf(query.ground_truth[0].world_from_rig.rotation);
    prior.heading_uncertainty = theta;
    prior.position_uncertainty = 5;
    const PriorFilter base(small.map, grid, query.traversal.rig, prior, PriorFilterOptions());
    PriorFilter fast = base;
    std::vector<std::vector<Eigen::Vector3d>> rays(query.traversal.rig.cameras.size());
    for (auto& camera_rays : rays)
      for (int i = 0; i < 200; ++i) camera_rays.push_back(Eigen::Vector3d(n(rng), n(rng), 2).normalized());
    for (uint32_t c = 0; c < rays.size(); ++c) fast.SetRays(c, rays[c]);
    size_t allowed = 0;
    for (uint32_t c = 0; c < rays.size(); ++c)
      for (uint32_t i = 0; i < rays[c].size(); ++i)
        for (uint32_t p = 0; p < small.map.num_points(); p += 37) {
          const bool expected = base.Allows(c, rays[c][i], p);
          ASSERT_EQ(fast.AllowsFeature(c, i, p), expected) << "camera " << c << " point " << p;
          allowed += expected;
        }
    EXPECT_GT(allowed, 0u);
  }
}

// A rig whose frame is not level (here pitched by 90 degrees: its x axis points up) keeps its true
// matches under a prior with the whole orientation (a session's prediction); a level prior at
// the same heading points the cones elsewhere.
TEST(PriorFilterTest, WholeOrientationPriorFitsARigThatIsNotLevel) {
  const auto& small = test::GetSmallWorld();
  const auto& query = small.world.queries[0];
  const PointGrid2D grid(small.map.points_in_world, 25);
  const Eigen::Quaterniond rig_from_pitched(Eigen::AngleAxisd(-M_PI / 2, Eigen::Vector3d::UnitY()));
  const Rigid3d world_from_rig = query.ground_truth[0].world_from_rig * Rigid3d(rig_from_pitched, Eigen::Vector3d::Zero());
  RigCalibration rig = query.traversal.rig;
  for (RigCamera& camera : rig.cameras)
    camera.cam_from_rig = camera.cam_from_rig * Rigid3d(rig_from_pitched, Eigen::Vector3d::Zero());
  PosePrior prior;
  prior.position_in_world = world_from_rig.translation;
  prior.heading = YawOf(world_from_rig.rotation);
  prior.heading_uncertainty = 2 * kDeg;
  prior.position_uncertainty = 2;
  const PriorFilter level(small.map, grid, rig, prior, PriorFilterOptions());
  prior.rotation = world_from_rig.rotation;
  const PriorFilter whole(small.map, grid, rig, prior, PriorFilterOptions());
  // The true rays of the points in front of camera 0, within 60 m.
  const Rigid3d cam_from_world = rig.cameras[0].cam_from_rig * world_from_rig.Inverse();
  size_t seen = 0, kept_whole = 0, kept_level = 0;
  for (uint32_t p = 0; p < small.map.num_points(); ++p) {
    const Eigen::Vector3d in_cam = cam_from_world * small.map.points_in_world[p];
    if (in_cam.z() < 1 || in_cam.norm() > 60) continue;
    ++seen;
    kept_whole += whole.Allows(0, in_cam.normalized(), p);
    kept_level += level.Allows(0, in_cam.normalized(), p);
  }
  ASSERT_GT(seen, 50u);
  EXPECT_EQ(kept_whole, seen);
  EXPECT_LT(kept_level, seen / 10);
  prior.rotation = Eigen::Quaterniond(2, 0, 0, 0);
  test::ExpectInputError([&] { prior.Check("prior"); }, {"prior.rotation is not a unit quaternion"});
}

TEST(GeodeticTest, EnuRoundTripAndScale) {
  const Geodetic origin{1.2995 * kDeg, 103.7872 * kDeg, 15};
  for (const Eigen::Vector3d& enu : {Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(1000, -250, 3),
                                    Eigen::Vector3d(-5000, 7000, -10)}) {
    const Geodetic g = EnuToGeodetic(enu, origin);
    EXPECT_LT((GeodeticToEnu(g, origin) - enu).norm(), 1e-6);
  }
  // One arc-second of latitude is ~30.7 m near the equator; east is +x, north is +y.
  const Geodetic north{origin.latitude + M_PI / 180 / 3600, origin.longitude, origin.altitude};
  const Eigen::Vector3d enu = GeodeticToEnu(north, origin);
  EXPECT_NEAR(enu.y(), 30.7, 0.2);
  EXPECT_NEAR(enu.x(), 0, 1e-6);
}

TEST(PriorTest, CheckNamesBadValues) {
  PosePrior prior;
  prior.position_uncertainty = -1;
  EXPECT_THROW(prior.Check("prior"), InputError);
  prior = PosePrior();
  prior.position_in_world.x() = std::nan("");
  EXPECT_THROW(prior.Check("prior"), InputError);
  prior = PosePrior();
  prior.heading_uncertainty = 4;
  EXPECT_THROW(prior.Check("prior"), InputError);
  // Finite but absurd (a float cast to a grid cell beyond long was undefined behaviour).
  prior = PosePrior();
  prior.position_in_world.y() = 1e300;
  test::ExpectInputError([&] { prior.Check("prior"); }, {"prior.position_in_world", "10,000 km"});
}

// A pose agrees with a prior within its position bound (horizontally) and within twice its
// heading uncertainty of its orientation (level at the heading, or the whole rotation).
TEST(PriorTest, PoseWithinPriorBoundsPositionAndRotation) {
  PosePrior prior;
  prior.position_in_world = {10, 20, 0};
  prior.heading = 0.5;
  prior.position_uncertainty = 5;
  prior.heading_uncertainty = 10 * M_PI / 180;
  const auto pose = [&](double yaw, const Eigen::Vector3d& offset) {
    return Rigid3d(YawRotation(prior.heading + yaw), prior.position_in_world + offset);
  };
  std::string why;
  EXPECT_TRUE(PoseWithinPrior(prior, pose(0, {4, 0, 30}), &why)) << why;  // height is not bounded
  EXPECT_FALSE(PoseWithinPrior(prior, pose(0, {4, 3.1, 0}), &why));
  EXPECT_NE(why.find("m from the prior"), std::string::npos) << why;
  EXPECT_TRUE(PoseWithinPrior(prior, pose(19 * M_PI / 180, {0, 0, 0})));
  EXPECT_FALSE(PoseWithinPrior(prior, pose(-21 * M_PI / 180, {0, 0, 0}), &why));
  EXPECT_NE(why.find("rotated 21"), std::string::npos) << why;
  // The whole orientation: a rig tilted 30 deg agrees with a prior tilted so, not with a level one.
  Rigid3d tilted = pose(0, {0, 0, 0});
  tilted.rotation = tilted.rotation * Eigen::Quaterniond(Eigen::AngleAxisd(30 * M_PI / 180, Eigen::Vector3d::UnitX()));
  EXPECT_FALSE(PoseWithinPrior(prior, tilted));
  prior.rotation = tilted.rotation;
  EXPECT_TRUE(PoseWithinPrior(prior, tilted));
  EXPECT_FALSE(PoseWithinPrior(prior, pose(0, {0, 0, 0})));
  // RejectOutsidePrior rejects with the reason.
  LocalizationResult result;
  result.status = LocalizationStatus::kLocalized;
  result.rig_from_world = pose(0, {0, 0, 0}).Inverse();
  RejectOutsidePrior(prior, &result);
  EXPECT_EQ(result.status, LocalizationStatus::kRejected);
  EXPECT_NE(result.reason.find("rotated 30"), std::string::npos) << result.reason;
}

TEST(PointGridTest, FindsExactlyThePointsInRange) {
  std::mt19937_64 rng(test::TestSeed());
  std::uniform_real_distribution<double> u(-500, 500);
  std::vector<Eigen::Vector3d> points(5000);
  for (auto& p : points) p = {u(rng), u(rng), 0.1 * u(rng)};
  const PointGrid2D grid(points, 25);
  const Eigen::Vector3d center(30, -40, 0);
  std::vector<uint32_t> found;
  grid.Query(center, 120, &found);
  std::sort(found.begin(), found.end());
  std::vector<uint32_t> expected;
  for (uint32_t i = 0; i < points.size(); ++i)
    if ((points[i] - center).head<2>().norm() <= 120) expected.push_back(i);
  EXPECT_EQ(found, expected);
}

// A query's work is bounded by the occupied cells, not by its range: a radius of 1e7 m (a
// predicted prior after an implausible VIO motion) or a centre far outside the map returns at
// once with the right points (it spun for hours before).
TEST(PointGridTest, HugeOrFarQueriesAreBoundedAndExact) {
  std::mt19937_64 rng(test::TestSeed());
  std::uniform_real_distribution<double> u(-500, 500);
  std::vector<Eigen::Vector3d> points(2000);
  for (auto& p : points) p = {u(rng), u(rng), 0};
  const PointGrid2D grid(points, 25);
  const auto start = std::chrono::steady_clock::now();
  std::vector<uint32_t> found;
  grid.Query(Eigen::Vector3d(1e6, -1e6, 0), 1e7, &found);
  EXPECT_EQ(found.size(), points.size());
  found.clear();
  grid.Query(Eigen::Vector3d(9e6, 9e6, 0), 1e3, &found);
  EXPECT_TRUE(found.empty());
  found.clear();
  grid.Query(Eigen::Vector3d(-1e7, 0, 0), 1e7 + 100, &found);
  std::vector<uint32_t> expected;
  for (uint32_t i = 0; i < points.size(); ++i)
    if ((points[i] - Eigen::Vector3d(-1e7, 0, 0)).head<2>().norm() <= 1e7 + 100) expected.push_back(i);
  std::sort(found.begin(), found.end());
  EXPECT_EQ(found, expected);
  // Generous: an unbounded loop over 8e11 cells would take hours.
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 5.0);
  const std::vector<Eigen::Vector3d> none;
  const PointGrid2D empty(none, 25);
  found.clear();
  empty.Query(Eigen::Vector3d::Zero(), 1e7, &found);
  EXPECT_TRUE(found.empty());
}

PosePrior NoisyPrior(const Rigid3d& world_from_rig, double offset, double heading_error) {
  PosePrior prior;
  prior.position_in_world = world_from_rig.translation + Eigen::Vector3d(offset * 0.6, offset * 0.8, 0);
  prior.heading = YawOf(world_from_rig.rotation) + heading_error;
  return prior;
}

TEST(PriorTest, FilteringKeepsTheTrueMatchesOnNoisyPriors) {
  const auto& small = test::GetSmallWorld();
  const auto& query = small.world.queries[0];
  const Localizer localizer(small.map, LocalizerOptions());
  const PointGrid2D grid(small.map.points_in_world, 25);
  size_t checked = 0;
  for (size_t f = 0; f < query.traversal.frames.size(); f += 3) {
    const auto& frame = query.traversal.frames[f];
    const LocalizationResult free = localizer.Localize(query.traversal.rig, frame);
    if (!free.success()) continue;
    // GPS-like error: 10 m and 5 deg, within the default bounds (50 m, 10 deg).
    const PosePrior prior = NoisyPrior(query.ground_truth[f].world_from_rig, 10, 5 * kDeg);
    PriorFilterOptions options;
    options.alpha = std::atan(4.0 / 320);
    const PriorFilter filter(small.map, grid, query.traversal.rig, prior, options);
    const auto& rig = query.traversal.rig;
    std::unordered_map<uint64_t, uint32_t> point_index;
    for (uint32_t p = 0; p < small.map.num_points(); ++p) point_index[small.map.point_ids[p]] = p;
    for (const auto& inlier : free.inliers) {
      const auto& features = frame.cameras[inlier.camera];
      const Eigen::Vector3d ray = rig.cameras[inlier.camera].camera.CamFromImg(
          {features.keypoints[2 * inlier.keypoint], features.keypoints[2 * inlier.keypoint + 1]});
      EXPECT_TRUE(filter.Allows(inlier.camera, ray, point_index.at(inlier.point_id)))
          << "frame " << f << " inlier of point " << inlier.point_id << " filtered out";
      ++checked;
    }
    const LocalizationResult with_prior =
        localizer.Localize(query.traversal.rig, frame, LocalizationMode::kRig, &prior);
    EXPECT_TRUE(with_prior.success()) << "frame " << f << ": " << with_prior.reason;
  }
  EXPECT_GT(checked, 100u);
}

// A tight prior (as the fusion predicts one: 2 m, 2 deg of error within bounds of 5 m, 3 deg)
// keeps the true matches through the matchers' fast test, and rig mode still localizes.
TEST(PriorTest, TightPriorKeepsTheTrueMatches) {
  const auto& small = test::GetSmallWorld();
  const auto& query = small.world.queries[0];
  const Localizer localizer(small.map, LocalizerOptions());
  const PointGrid2D grid(small.map.points_in_world, 25);
  std::unordered_map<uint64_t, uint32_t> point_index;
  for (uint32_t p = 0; p < small.map.num_points(); ++p) point_index[small.map.point_ids[p]] = p;
  size_t checked = 0, kept = 0, localized_free = 0, localized_tight = 0;
  for (size_t f = 0; f < query.traversal.frames.size(); f += 2) {
    const auto& frame = query.traversal.frames[f];
    const auto& rig = query.traversal.rig;
    const LocalizationResult free = localizer.Localize(rig, frame);
    if (!free.success()) continue;
    ++localized_free;
    PosePrior prior = NoisyPrior(query.ground_truth[f].world_from_rig, 2, 2 * kDeg);
    prior.position_uncertainty = 5;
    prior.heading_uncertainty = 3 * kDeg;
    PriorFilterOptions options;
    options.alpha = std::atan(4.0 / 320);
    PriorFilter filter(small.map, grid, rig, prior, options);
    for (uint32_t c = 0; c < rig.cameras.size(); ++c) {
      std::vector<Eigen::Vector3d> rays;
      const auto& features = frame.cameras[c];
      for (size_t i = 0; i < features.size(); ++i)
        rays.push_back(rig.cameras[c].camera.CamFromImg(
            {features.keypoints[2 * i], features.keypoints[2 * i + 1]}));
      filter.SetRays(c, rays);
    }
    for (const auto& inlier : free.inliers) {
      ++checked;
      kept += filter.AllowsFeature(inlier.camera, inlier.keypoint, point_index.at(inlier.point_id));
    }
    localized_tight += localizer.Localize(rig, frame, LocalizationMode::kRig, &prior).success();
  }
  EXPECT_GT(checked, 100u);
  EXPECT_EQ(kept, checked);
  EXPECT_GE(localized_tight, localized_free);
}

TEST(PriorTest, WrongPriorNeverGivesAConfidentWrongPose) {
  const auto& small = test::GetSmallWorld();
  const auto& query = small.world.queries[0];
  const Localizer localizer(small.map, LocalizerOptions());
  const size_t n = query.traversal.frames.size();
  for (size_t f = 0; f < n; f += 2) {
    // The prior of a frame half a loop away, with tight bounds (20 m, 5 deg).
    PosePrior prior = NoisyPrior(query.ground_truth[(f + n / 2) % n].world_from_rig, 0, 0);
    prior.position_uncertainty = 20;
    prior.heading_uncertainty = 5 * kDeg;
    ASSERT_GT((prior.position_in_world - query.ground_truth[f].world_from_rig.translation).norm(), 40);
    const LocalizationResult result =
        localizer.Localize(query.traversal.rig, query.traversal.frames[f], LocalizationMode::kRig, &prior);
    if (result.success()) {
      const double error =
          (result.world_from_rig().translation - query.ground_truth[f].world_from_rig.translation).norm();
      EXPECT_LT(error, 1.0) << "frame " << f << " localized confidently wrong: " << result.reason;
    }
  }
}

// With a GPS prior, overcast frames localize at least as often (more where frames fail without
// it: the demo world's 68 % -> 100 %, docs/BENCHMARKS.md) with fewer descriptor comparisons.
TEST(PriorTest, OvercastWithPriorLocalizesAtLeastAsManyFramesWithFewerComparisons) {
  const auto& small = test::GetSmallWorld();
  const auto& query = small.world.queries[1];
  const Localizer localizer(small.map, LocalizerOptions());
  std::vector<StampedPose> without, with;
  size_t comparisons_without = 0, comparisons_with = 0;
  for (size_t f = 0; f < query.traversal.frames.size(); ++f) {
    const auto& frame = query.traversal.frames[f];
    const PosePrior prior = PriorFromGps(query.traversal.gps[f]);
    for (auto mode : {LocalizationMode::kExhaustive}) {
      const LocalizationResult a = localizer.Localize(query.traversal.rig, frame, mode);
      const LocalizationResult b = localizer.Localize(query.traversal.rig, frame, mode, &prior);
      if (a.success()) without.push_back({frame.timestamp, a.world_from_rig()});
      if (b.success()) with.push_back({frame.timestamp, b.world_from_rig()});
      comparisons_without += a.stats.descriptor_comparisons;
      comparisons_with += b.stats.descriptor_comparisons;
    }
  }
  const auto a = Evaluate("overcast", query.ground_truth, without, {});
  const auto b = Evaluate("overcast+prior", query.ground_truth, with, {});
  std::printf("%s", FormatEvaluationTable({a, b}).c_str());
  std::printf("descriptor comparisons: %zu without prior, %zu with\n", comparisons_without,
              comparisons_with);
  EXPECT_GE(b.class_percentages[4], a.class_percentages[4]);
  EXPECT_GE(b.class_percentages[4], 95.0);
  EXPECT_LT(comparisons_with, comparisons_without);
}

}  // namespace
}  // namespace rigloc
