// Each rule of the prioritized search on a constructed case, and the rig mode end to end.
#include <functional>

#include <gtest/gtest.h>

#include <random>

#include "core/eval/evaluation.h"
#include "core/io/colmap_database.h"
#include "core/io/colmap_model.h"
#include "core/localizer/localizer.h"
#include "core/map/map_builder.h"
#include "core/map/map_index.h"
#include "core/matching/active_search.h"
#include "core/pose/iterative_ransac.h"
#include "tests/test_support.h"
#include "tests/test_world.h"

namespace rigloc {
namespace {

using Descriptor = std::array<uint8_t, 128>;

// A pattern descriptor: `value` on dims [begin, begin + 32), 0 elsewhere.
Descriptor Pattern(int begin, uint8_t value = 200) {
  Descriptor d{};
  for (int k = begin; k < begin + 32; ++k) d[k] = value;
  return d;
}

Descriptor Perturbed(const Descriptor& d, double sigma, std::mt19937_64& rng) {
  std::normal_distribution<double> noise(0, sigma);
  Descriptor out;
  for (int k = 0; k < 128; ++k) out[k] = static_cast<uint8_t>(std::clamp(d[k] + noise(rng), 0.0, 255.0));
  return out;
}

Camera TestCamera() {
  Camera camera;
  camera.width = 640;
  camera.height = 480;
  camera.params = {400, 400, 320, 240};
  return camera;
}

// Builds a map through the real path (COLMAP model + database -> BuildMap) from designed points,
// each seen with its descriptor in two images, plus 400 random filler points.
Map MapFromPoints(const std::vector<Descriptor>& designed, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<int> filler_value(0, 90);
  std::vector<Descriptor> descriptors = designed;
  for (int i = 0; i < 400; ++i) {
    Descriptor d;
    for (auto& v : d) v = static_cast<uint8_t>(filler_value(rng));
    descriptors.push_back(d);
  }
  ColmapModel model;
  model.cameras[1] = TestCamera();
  std::vector<FeatureSet> features(2);
  for (uint32_t image_id : {1u, 2u}) {
    ColmapImage image;
    image.image_id = image_id;
    image.camera_id = 1;
    image.name = "image" + std::to_string(image_id) + ".png";
    for (size_t p = 0; p < descriptors.size(); ++p) {
      image.points2D.push_back({{10.0 + p % 600, 10.0 + p / 600}, static_cast<int64_t>(p + 1)});
      features[image_id - 1].keypoints.push_back(10.0f + p % 600);
      features[image_id - 1].keypoints.push_back(10.0f + p / 600);
      features[image_id - 1].descriptors.insert(features[image_id - 1].descriptors.end(),
                                                descriptors[p].begin(), descriptors[p].end());
    }
    model.images[image_id] = image;
  }
  for (size_t p = 0; p < descriptors.size(); ++p) {
    ColmapPoint3D point;
    point.xyz = {static_cast<double>(p % 20), static_cast<double>(p / 20), 10.0};
    point.track = {{1, static_cast<uint32_t>(p)}, {2, static_cast<uint32_t>(p)}};
    model.points3D[p + 1] = point;
  }
  const std::string dir = test::MakeTempDir("designed");
  WriteColmapModelText(model, dir + "/sparse");
  {
    ColmapDatabase db = ColmapDatabase::Create(dir + "/database.db");
    const uint32_t camera_id = db.WriteCamera(TestCamera());
    for (uint32_t i = 0; i < 2; ++i)
      db.WriteFeatures(db.WriteImage(model.images[i + 1].name, camera_id), features[i]);
  }
  MapBuilderOptions options;
  options.num_words = 16;
  options.num_threads = 1;
  return BuildMap(dir + "/sparse", dir + "/database.db", options);
}

struct OneCameraQuery {
  RigCalibration rig;
  RigFrame frame;
};

OneCameraQuery QueryOf(const std::vector<Descriptor>& features) {
  OneCameraQuery query;
  RigCamera camera;
  camera.name = "cam";
  camera.camera = TestCamera();
  query.rig.cameras.push_back(camera);
  query.frame.cameras.resize(1);
  for (size_t i = 0; i < features.size(); ++i) {
    query.frame.cameras[0].keypoints.push_back(100.0f + 10 * i);
    query.frame.cameras[0].keypoints.push_back(200.0f);
    query.frame.cameras[0].descriptors.insert(query.frame.cameras[0].descriptors.end(),
                                              features[i].begin(), features[i].end());
  }
  return query;
}

TEST(ActiveSearchRulesTest, RatioTestRejectsAmbiguousMatch) {
  std::mt19937_64 rng(test::TestSeed());
  const Descriptor a = Pattern(0);
  const OneCameraQuery query = QueryOf({Perturbed(a, 3, rng)});
  // Two map points with the same appearance (repeated structure): ambiguous, no match.
  {
    const Map map = MapFromPoints({a, a}, 1);
    const MapIndex index = BuildMapIndex(map, 10, 1);
    const PreparedFrame prepared = PrepareFrame(map, query.rig, query.frame);
    MatchingStats stats;
    EXPECT_TRUE(MatchExhaustive(map, prepared, MatchingOptions(), &stats).empty());
    EXPECT_EQ(stats.rejected_by_ratio, 1u);
    ActiveSearchMatcher matcher(map, index, prepared, {0}, MatchingOptions(), ActiveSearchOptions());
    std::vector<Match2D3D> matches;
    matcher.NextBatch(10, &matches);
    EXPECT_TRUE(matches.empty());
    EXPECT_EQ(matcher.stats().rejected_by_ratio, 1u);
  }
  // The second point looks different: the match to the first is distinctive and kept.
  {
    const Map map = MapFromPoints({a, Pattern(64)}, 1);
    const MapIndex index = BuildMapIndex(map, 10, 1);
    const PreparedFrame prepared = PrepareFrame(map, query.rig, query.frame);
    ActiveSearchMatcher matcher(map, index, prepared, {0}, MatchingOptions(), ActiveSearchOptions());
    std::vector<Match2D3D> matches;
    matcher.NextBatch(10, &matches);
    ASSERT_EQ(matches.size(), 1u);
    EXPECT_EQ(map.point_ids[matches[0].point], 1u);
  }
}

TEST(ActiveSearchRulesTest, BackMatchRejectsFeatureThatIsNotThePointsBest) {
  std::mt19937_64 rng(test::TestSeed());
  const Descriptor p = Pattern(0);
  const Map map = MapFromPoints({p, Pattern(64)}, 2);
  const MapIndex index = BuildMapIndex(map, 10, 1);
  // Feature 0 is a noisy view of P (its forward match passes the ratio test), feature 1 is a
  // much better one: matched back, P prefers feature 1, so feature 0's match is dropped.
  const OneCameraQuery query = QueryOf({Perturbed(p, 10, rng), p});
  const PreparedFrame prepared = PrepareFrame(map, query.rig, query.frame);
  ASSERT_EQ(prepared.cameras[0].words[0], prepared.cameras[0].words[1]);
  ActiveSearchOptions options;
  options.back_matching = false;
  ActiveSearchMatcher matcher(map, index, prepared, {0}, MatchingOptions(), options);
  std::vector<Match2D3D> matches;
  while (matcher.NextBatch(10, &matches)) {
  }
  ASSERT_EQ(matches.size(), 1u);
  EXPECT_EQ(matches[0].feature, 1u);
  EXPECT_EQ(map.point_ids[matches[0].point], 1u);
  EXPECT_EQ(matcher.stats().rejected_by_back_match, 1u);
  // Without the bi-directional check the first feature would have taken the point.
  options.bidirectional = false;
  ActiveSearchMatcher one_way(map, index, prepared, {0}, MatchingOptions(), options);
  std::vector<Match2D3D> one_way_matches;
  while (one_way.NextBatch(10, &one_way_matches)) {
  }
  ASSERT_FALSE(one_way_matches.empty());
  EXPECT_EQ(one_way_matches[0].feature, 0u);
}

TEST(ActiveSearchRulesTest, CameraFactorInterleavesCameras) {
  EXPECT_DOUBLE_EQ(CameraFactor(0), 1.0);
  EXPECT_NEAR(CameraFactor(5), 2.0, 1e-12);  // log(6)/log(6) + 1
  // Camera 0's features are cheaper (10 vs 14). Plain ascending cost would take only camera 0;
  // with c_I camera 1 gets its turn once camera 0 has two matches, and turns keep alternating.
  const std::vector<double> costs = {10, 14};
  for (bool balance : {false, true}) {
    std::vector<size_t> matches = {0, 0};
    std::vector<int> order;
    for (int k = 0; k < 12; ++k) {
      const int camera = SelectNextCamera(costs, matches, balance);
      order.push_back(camera);
      ++matches[camera];
    }
    if (!balance) {
      EXPECT_EQ(matches[1], 0u);
    } else {
      EXPECT_EQ(order[0], 0);
      EXPECT_EQ(order[1], 0);
      EXPECT_EQ(order[2], 1);
      EXPECT_GE(matches[1], 3u);  // balance where 10 c(m0) ~ 14 c(m1): 9 vs 3 after 12
      EXPECT_GE(matches[0], matches[1]);
    }
  }
  EXPECT_EQ(SelectNextCamera({std::numeric_limits<double>::infinity()}, {0}, true), -1);
}

TEST(ActiveSearchRulesTest, AcceptanceNeedsMoreThanHalfOfTheCameras) {
  const AcceptanceRule rule;
  EXPECT_NE(rule.Check(40, 100, 2, 4), "");  // exactly half: rejected
  EXPECT_NE(rule.Check(40, 100, 2, 4).find("cameras"), std::string::npos);
  EXPECT_EQ(rule.Check(40, 100, 3, 4), "");
  EXPECT_EQ(rule.Check(40, 100, 1, 1), "");  // a single camera is more than half of one
  EXPECT_NE(rule.Check(14, 20, 4, 4), "");   // < 15 inliers
  EXPECT_NE(rule.Check(19, 100, 4, 4), "");  // < 20 % inliers
  EXPECT_EQ(rule.Check(20, 100, 3, 4), "");
}

// n correspondences of a single camera at rig_from_world (points 4-12 m ahead); those with
// outlier(i) get a random ray.
std::vector<RigCorrespondence> OneCameraCorrespondences(std::mt19937_64& rng,
                                                        const Rigid3d& rig_from_world, int n,
                                                        const std::function<bool(int)>& outlier) {
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<RigCorrespondence> correspondences;
  for (int i = 0; i < n; ++i) {
    RigCorrespondence corr;
    const Eigen::Vector3d in_cam(4 * u(rng), 3 * u(rng), 8 + 4 * u(rng));
    corr.point_in_world = rig_from_world.Inverse() * in_cam;
    corr.ray_in_cam = outlier(i) ? Eigen::Vector3d(u(rng), u(rng), 1).normalized() : in_cam.normalized();
    correspondences.push_back(corr);
  }
  return correspondences;
}

// n correspondences over the rig's cameras in turn (correspondence i in camera i % cameras):
// a point drawn by `point_in_cam` in its camera's frame, observed along `observe(i, point)`.
std::vector<RigCorrespondence> RigCorrespondences(
    const std::vector<Rigid3d>& cams_from_rig, const Rigid3d& rig_from_world, int n,
    const std::function<Eigen::Vector3d()>& point_in_cam,
    const std::function<Eigen::Vector3d(int, const Eigen::Vector3d&)>& observe) {
  std::vector<RigCorrespondence> correspondences;
  for (int i = 0; i < n; ++i) {
    RigCorrespondence corr;
    corr.camera = static_cast<uint32_t>(i % cams_from_rig.size());
    const Eigen::Vector3d in_cam = point_in_cam();
    corr.point_in_world = rig_from_world.Inverse() * (cams_from_rig[corr.camera].Inverse() * in_cam);
    corr.ray_in_cam = observe(i, in_cam);
    correspondences.push_back(corr);
  }
  return correspondences;
}

const Rigid3d kOneCameraPose(Eigen::Quaterniond(Eigen::AngleAxisd(0.2, Eigen::Vector3d::UnitY())),
                             Eigen::Vector3d(0.5, -1, 2));

// With one camera, early acceptance waits for Active Search's 100 matches; Finish() still
// decides on fewer.
TEST(IterativeRansacTest, SingleCameraAcceptsEarlyOnlyAfterOneHundredMatches) {
  std::mt19937_64 rng(test::TestSeed());
  const std::vector<Rigid3d> cams_from_rig = {Rigid3d()};
  const std::vector<RigCorrespondence> correspondences =
      OneCameraCorrespondences(rng, kOneCameraPose, 120, [](int) { return false; });
  IterativeRansac::Covisibility no_covisibility;
  IterativeRansacOptions options;
  RansacOptions ransac_options;
  ransac_options.max_angular_error = 0.01;
  IterativeRansac ransac(cams_from_rig, AcceptanceRule(), ransac_options, options, no_covisibility);
  size_t added = 0;
  for (; added < 90; added += 10) {
    ransac.Add({correspondences.begin() + added, correspondences.begin() + added + 10});
    EXPECT_FALSE(ransac.Step()) << added + 10 << " correspondences";
  }
  ransac.Add({correspondences.begin() + added, correspondences.begin() + added + 10});
  EXPECT_TRUE(ransac.Step());  // 100
  // ... and then the best of min_iterations_single_camera (20) samples, not the first.
  EXPECT_GE(ransac.iterations(), 20);
  // Below min_inliers (15) correspondences nothing could be accepted: no sampling at all.
  IterativeRansac early(cams_from_rig, AcceptanceRule(), ransac_options, options, no_covisibility);
  early.Add({correspondences.begin(), correspondences.begin() + 14});
  EXPECT_FALSE(early.Step());
  EXPECT_EQ(early.iterations(), 0);
  early.Add({correspondences.begin() + 14, correspondences.begin() + 15});
  early.Step();
  EXPECT_GT(early.iterations(), 0);
  IterativeRansac few(cams_from_rig, AcceptanceRule(), ransac_options, options, no_covisibility);
  few.Add({correspondences.begin(), correspondences.begin() + 30});
  EXPECT_FALSE(few.Step());
  EXPECT_TRUE(few.Finish());
}

// A pose filter (a pose prior's bounds): the iterative RANSAC never keeps, optimizes into or
// accepts a refused pose; the allowed one of two consistent groups is accepted instead.
TEST(IterativeRansacTest, NeverAcceptsAPoseItsFilterRefuses) {
  std::mt19937_64 rng(test::TestSeed());
  const std::vector<Rigid3d> cams_from_rig = {Rigid3d()};
  std::vector<RigCorrespondence> correspondences =
      OneCameraCorrespondences(rng, kOneCameraPose, 150, [](int) { return false; });
  const Rigid3d moved(Eigen::Quaterniond(Eigen::AngleAxisd(0.8, Eigen::Vector3d::UnitY())), {6, 0, 1});
  for (size_t i = 90; i < correspondences.size(); ++i)
    correspondences[i].point_in_world = moved * correspondences[i].point_in_world;
  const Rigid3d other = kOneCameraPose * moved.Inverse();
  const auto centre_distance = [](const Rigid3d& a, const Rigid3d& b) {
    return (a.Inverse().translation - b.Inverse().translation).norm();
  };
  IterativeRansacOptions options;
  RansacOptions ransac_options;
  ransac_options.max_angular_error = 0.01;
  for (const bool filtered : {false, true}) {
    if (filtered)
      ransac_options.pose_allowed = [&](const Rigid3d& rig_from_world) {
        return centre_distance(rig_from_world, kOneCameraPose) > 2;
      };
    IterativeRansac ransac(cams_from_rig, AcceptanceRule(), ransac_options, options, {});
    for (size_t added = 0; added < correspondences.size(); added += 10) {
      ransac.Add({correspondences.begin() + added, correspondences.begin() + added + 10});
      if (ransac.Step()) break;
    }
    ASSERT_TRUE(ransac.accepted() || ransac.Finish()) << filtered;
    for (const Hypothesis& kept : ransac.hypotheses())
      EXPECT_TRUE(!filtered || centre_distance(kept.rig_from_world, kOneCameraPose) > 2);
    EXPECT_LT(centre_distance(ransac.best().rig_from_world, filtered ? other : kOneCameraPose), 0.05) << filtered;
  }
}

TEST(IterativeRansacTest, KeepsTheBestFiveHypothesesAndAcceptsEarly) {
  std::mt19937_64 rng(test::TestSeed());
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<Rigid3d> cams_from_rig;
  for (int c = 0; c < 4; ++c)
    cams_from_rig.push_back(
        Rigid3d(Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2 * c, Eigen::Vector3d::UnitY())),
                {0.3 * c, 0, 0}));
  const Rigid3d rig_from_world(Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ())),
                               {1, 2, 3});
  const std::vector<RigCorrespondence> correspondences = RigCorrespondences(
      cams_from_rig, rig_from_world, 120,
      [&] { return Eigen::Vector3d(4 * u(rng), 3 * u(rng), 8 + 4 * u(rng)); },
      [&](int i, const Eigen::Vector3d& in_cam) -> Eigen::Vector3d {
        return i % 3 ? in_cam.normalized()  // a third of the rays are random
                     : Eigen::Vector3d(u(rng), u(rng), 1).normalized();
      });
  IterativeRansac::Covisibility no_covisibility;
  IterativeRansacOptions options;
  RansacOptions ransac_options;
  ransac_options.max_angular_error = 0.01;
  ransac_options.seed = 5;
  // An unreachable rule: it never stops, so the hypothesis set can be inspected.
  AcceptanceRule never;
  never.min_inlier_ratio = 0.99;
  IterativeRansac ransac(cams_from_rig, never, ransac_options, options, no_covisibility);
  for (size_t begin = 0; begin < correspondences.size(); begin += 10) {
    ransac.Add({correspondences.begin() + begin, correspondences.begin() + begin + 10});
    EXPECT_FALSE(ransac.Step());
    EXPECT_LE(ransac.hypotheses().size(), 5u);
    for (size_t k = 1; k < ransac.hypotheses().size(); ++k)
      EXPECT_GE(ransac.hypotheses()[k - 1].num_inliers, ransac.hypotheses()[k].num_inliers);
  }
  EXPECT_EQ(ransac.hypotheses().size(), 5u);
  EXPECT_EQ(ransac.best().num_inliers, 80u);  // re-scored on everything: all true inliers
  EXPECT_NE(ransac.rejection().find("inlier ratio"), std::string::npos) << ransac.rejection();

  // Correspondences in only two of the four cameras cannot pass the camera rule: no sampling.
  std::vector<RigCorrespondence> two_cameras;
  for (const auto& corr : correspondences)
    if (corr.camera < 2) two_cameras.push_back(corr);
  IterativeRansac half(cams_from_rig, AcceptanceRule(), ransac_options, options, no_covisibility);
  half.Add(two_cameras);
  EXPECT_FALSE(half.Step());
  EXPECT_EQ(half.iterations(), 0);
  half.Add({correspondences[2], correspondences[6], correspondences[10]});  // 3 in camera 2
  half.Step();
  EXPECT_GT(half.iterations(), 0);

  // With the paper's rule it accepts as soon as enough correspondences have arrived.
  IterativeRansac early(cams_from_rig, AcceptanceRule(), ransac_options, options, no_covisibility);
  size_t used = 0;
  for (size_t begin = 0; begin < correspondences.size() && !early.accepted(); begin += 10) {
    early.Add({correspondences.begin() + begin, correspondences.begin() + begin + 10});
    early.Step();
    used = begin + 10;
  }
  EXPECT_TRUE(early.accepted());
  EXPECT_LT(used, correspondences.size());
  EXPECT_LT(RotationAngle(early.best().rig_from_world.rotation, rig_from_world.rotation), 0.01);
}

TEST(IterativeRansacTest, SamplesCovisiblePartnersOfTheFirstCorrespondence) {
  // 20 true correspondences seen together in the map, 80 wrong ones each seen alone. A sample
  // whose first is a true one takes its partners among the true ones, so a batch of 15
  // iterations accepts with probability 1 - 0.8^15 = 96 %; uniform samples are all-true with
  // probability 0.7 % per iteration, 10 % per batch. Over 20 seeds:
  std::mt19937_64 rng(test::TestSeed());
  const std::vector<Rigid3d> cams_from_rig = {Rigid3d()};
  auto good = [](int i) { return i % 5 == 0; };
  const std::vector<RigCorrespondence> correspondences =
      OneCameraCorrespondences(rng, kOneCameraPose, 100, [&](int i) { return !good(i); });
  std::vector<int> group;
  for (int i = 0; i < 100; ++i) group.push_back(good(i) ? -1 : i);
  size_t calls = 0, self_calls = 0;
  auto covisible = [&](size_t a, size_t b) {
    ++calls;
    self_calls += a == b;
    return group[a] == group[b];
  };
  int guided = 0, uniform = 0;
  for (uint64_t seed = 1; seed <= 20; ++seed) {
    IterativeRansacOptions options;
    RansacOptions ransac_options;
    ransac_options.max_angular_error = 0.01;
    options.iterations_per_batch = 15;
    options.min_iterations_single_camera = 0;  // accept at the first passing sample
    ransac_options.seed = seed;
    IterativeRansac with(cams_from_rig, AcceptanceRule(), ransac_options, options, covisible);
    with.Add(correspondences);
    if (with.Step()) {
      ++guided;
      EXPECT_EQ(with.best().num_inliers, 20u);
    }
    IterativeRansac without(cams_from_rig, AcceptanceRule(), ransac_options, options, IterativeRansac::Covisibility());
    without.Add(correspondences);
    uniform += without.Step();
  }
  EXPECT_GE(guided, 16);
  EXPECT_LE(uniform, 8);
  EXPECT_GT(calls, 0u);
  EXPECT_EQ(self_calls, 0u);
}

TEST(IterativeRansacTest, LocalOptimizationCarriesAOneCameraPoseToTheOtherCamera) {
  // Two cameras looking left and right at a 4 x 3 m patch 10-14 m away each; co-visibility only
  // within a camera (as with facades on either side of a road: no mapping image saw both), so
  // every sample is three points of one camera. With 1 px of ray noise such a pose often fits
  // its own camera but is too coarse for the other one's matches, and the camera rule waits;
  // refined on its inliers it passes. Over 20 seeds, accepted at the first step:
  const std::vector<Rigid3d> cams_from_rig = {
      Rigid3d(Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitY())), {0, 0, 0.5}),
      Rigid3d(Eigen::Quaterniond(Eigen::AngleAxisd(-M_PI / 2, Eigen::Vector3d::UnitY())), {0, 0, 0.5})};
  const Rigid3d rig_from_world(Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ())),
                               {1, 2, 3});
  int with_lo = 0, without_lo = 0, improvements = 0;
  for (uint64_t seed = 1; seed <= 20; ++seed) {
    std::mt19937_64 rng(seed);
    std::uniform_real_distribution<double> u(-1, 1);
    std::normal_distribution<double> noise(0, 1.0 / 400);  // 1 px at f = 400
    const std::vector<RigCorrespondence> correspondences = RigCorrespondences(
        cams_from_rig, rig_from_world, 80,
        [&] { return Eigen::Vector3d(2 * u(rng), 1.5 * u(rng), 12 + 2 * u(rng)); },
        [&](int, const Eigen::Vector3d& in_cam) -> Eigen::Vector3d {
          return (in_cam.normalized() + Eigen::Vector3d(noise(rng), noise(rng), noise(rng)))
              .normalized();
        });
    auto same_camera = [&](size_t a, size_t b) {
      return correspondences[a].camera == correspondences[b].camera;
    };
    for (bool lo : {true, false}) {
      IterativeRansacOptions options;
      RansacOptions ransac_options;
      ransac_options.max_angular_error = 4.0 / 400;
      ransac_options.seed = seed;
      options.local_optimization = lo;
      IterativeRansac ransac(cams_from_rig, AcceptanceRule(), ransac_options, options, same_camera);
      ransac.Add(correspondences);
      const bool accepted = ransac.Step();
      (lo ? with_lo : without_lo) += accepted;
      if (lo) {
        improvements += ransac.local_improvements() > 0;
        if (accepted) {
          EXPECT_EQ(ransac.best().cameras_with_inliers, 2u);
        }
      } else {
        EXPECT_EQ(ransac.local_optimizations(), 0);
      }
    }
  }
  std::printf("accepted in one step: %d of 20 with local optimization, %d without\n", with_lo,
              without_lo);
  EXPECT_GE(with_lo, 17);
  EXPECT_LE(without_lo, 12);
  EXPECT_GE(with_lo - without_lo, 6);
  EXPECT_GE(improvements, 6);
}

EvaluationSummary RunMode(LocalizationMode mode, size_t condition, bool parallel,
                          std::vector<LocalizationResult>* results = nullptr) {
  const auto& small = test::GetSmallWorld();
  LocalizerOptions options;
  options.mode = mode;
  options.parallel = parallel;
  const Localizer localizer(small.map, options);
  const auto& query = small.world.queries[condition];
  std::vector<StampedPose> estimates;
  for (const auto& frame : query.traversal.frames) {
    const LocalizationResult result = localizer.Localize(query.traversal.rig, frame);
    if (result.success()) estimates.push_back({frame.timestamp, result.world_from_rig()});
    if (results) results->push_back(result);
  }
  return Evaluate(ModeName(mode), query.ground_truth, estimates, {});
}

TEST(RigModeTest, LocalizesAtLeastAsManyFramesAsExhaustive) {
  for (size_t condition : {0u, 1u}) {
    const EvaluationSummary rig = RunMode(LocalizationMode::kRig, condition, true);
    const EvaluationSummary exhaustive = RunMode(LocalizationMode::kExhaustive, condition, true);
    std::printf("%s", FormatEvaluationTable({rig, exhaustive}).c_str());
    // Within 10 deg / 5 m.
    EXPECT_GE(rig.class_percentages[2], exhaustive.class_percentages[2]) << "condition " << condition;
  }
}

TEST(RigModeTest, SingleThreadedModeIsDeterministic) {
  std::vector<LocalizationResult> first, second;
  RunMode(LocalizationMode::kRig, 1, false, &first);
  RunMode(LocalizationMode::kRig, 1, false, &second);
  ASSERT_EQ(first.size(), second.size());
  for (size_t i = 0; i < first.size(); ++i) {
    EXPECT_EQ(first[i].status, second[i].status) << i;
    EXPECT_EQ(first[i].stats.num_matches, second[i].stats.num_matches) << i;
    EXPECT_EQ(first[i].stats.num_inliers, second[i].stats.num_inliers) << i;
    EXPECT_EQ(first[i].rig_from_world.translation, second[i].rig_from_world.translation) << i;
  }
}

TEST(RigModeTest, StopsEarlyOnEasyFrames) {
  std::vector<LocalizationResult> rig, exhaustive;
  RunMode(LocalizationMode::kRig, 0, false, &rig);
  RunMode(LocalizationMode::kExhaustive, 0, false, &exhaustive);
  size_t rig_features = 0, exhaustive_features = 0;
  for (const auto& r : rig) rig_features += r.stats.features_matched;
  for (const auto& r : exhaustive) exhaustive_features += r.stats.features_matched;
  EXPECT_LT(rig_features, exhaustive_features / 2)
      << "rig mode should stop matching once a pose is accepted";
  for (const auto& r : rig)
    if (r.success()) {
      EXPECT_NE(r.reason.find("accepted"), std::string::npos);
    }
}

TEST(BaselineModesTest, ActiveSearchGcAndMonoLocalizeSunny) {
  const EvaluationSummary gc = RunMode(LocalizationMode::kActiveSearchGC, 0, true);
  const EvaluationSummary mono = RunMode(LocalizationMode::kActiveSearchMono, 0, true);
  std::printf("%s", FormatEvaluationTable({gc, mono}).c_str());
  EXPECT_GE(gc.class_percentages[2], 90.0);
  EXPECT_GE(mono.class_percentages[2], 50.0);
}

TEST(ActiveSearchOptionsTest, BadValuesAreNamed) {
  ActiveSearchOptions options;
  std::string error;
  options.ratio_3d2d = 0;
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("ratio_3d2d"), std::string::npos);
  LocalizerOptions localizer;
  localizer.batch_size = 0;
  EXPECT_FALSE(localizer.IsValid(&error));
  EXPECT_NE(error.find("batch_size"), std::string::npos);
  localizer.batch_size = 8;
  localizer.iterative_ransac.lo_growth = 0.5;
  EXPECT_FALSE(localizer.IsValid(&error));
  EXPECT_NE(error.find("lo_growth"), std::string::npos);
  EXPECT_THROW(ModeFromName("fast"), InputError);
}

}  // namespace
}  // namespace rigloc
