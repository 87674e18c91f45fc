#include <gtest/gtest.h>

#include <functional>
#include <random>

#include "core/eval/evaluation.h"
#include "core/eval/rig_perturbation.h"
#include "core/localizer/localizer.h"
#include "core/matching/prepared_frame.h"
#include "core/pose/pose_uncertainty.h"
#include "core/util/error.h"
#include "tests/test_support.h"
#include "tests/test_world.h"

namespace rigloc {
namespace {

EvaluationSummary LocalizeAll(const test::SmallWorld& small, size_t condition,
                              const LocalizerOptions& options) {
  const Localizer localizer(small.map, options);
  const auto& query = small.world.queries[condition];
  std::vector<StampedPose> estimates;
  for (const auto& frame : query.traversal.frames) {
    const LocalizationResult result = localizer.Localize(query.traversal.rig, frame);
    if (result.success()) {
      estimates.push_back({frame.timestamp, result.world_from_rig()});
      // Every reported inlier is consistent with the accepted pose.
      for (const auto& inlier : result.inliers) {
        EXPECT_LT(inlier.camera, query.traversal.rig.cameras.size());
        EXPECT_LT(inlier.angular_error, 0.05);
      }
      EXPECT_GE(result.stats.num_inliers, options.acceptance.min_inliers);
      EXPECT_GT(result.stats.cameras_with_inliers, query.traversal.rig.cameras.size() / 2);
    } else {
      EXPECT_FALSE(result.reason.empty());
    }
  }
  return Evaluate(query.condition.name, query.ground_truth, estimates, {});
}

TEST(LocalizerTest, SunnyLocalizesNearlyAllFramesAccurately) {
  const auto& small = test::GetSmallWorld();
  ASSERT_EQ(small.world.queries[0].condition.name, "sunny");
  const EvaluationSummary summary = LocalizeAll(small, 0, LocalizerOptions());
  std::printf("%s", FormatEvaluationTable({summary}).c_str());
  // Within 10 deg / 5 m (class index 2) and within 2 deg / 0.25 m (class 0).
  EXPECT_GE(summary.class_percentages[2], 95.0);
  EXPECT_GE(summary.class_percentages[0], 90.0);
  EXPECT_LT(summary.median_position_error_m, 0.1);
}

TEST(LocalizerTest, OvercastIsHarderButNeverConfidentlyWrong) {
  const auto& small = test::GetSmallWorld();
  ASSERT_EQ(small.world.queries[1].condition.name, "overcast");
  const EvaluationSummary summary = LocalizeAll(small, 1, LocalizerOptions());
  std::printf("%s", FormatEvaluationTable({summary}).c_str());
  // Accepted poses are accurate: the acceptance rule keeps wrong poses out.
  for (const auto& frame : summary.frames)
    if (frame.has_estimate) {
      EXPECT_LT(frame.position_error_m, 1.0);
    }
  const EvaluationSummary sunny = LocalizeAll(small, 0, LocalizerOptions());
  EXPECT_LE(summary.num_estimates, sunny.num_estimates);
}

// Keypoints noisier than the inlier threshold allows for (2.5 px against 4 px, cut at 1.6
// sigma): a pose refined and a covariance taken on the inliers within the threshold are fitted
// to a truncated sample and overconfident; within three measured sigmas (the default) the NEES
// comes back towards its 6 (issue 22).
TEST(LocalizerTest, NoisyKeypointsWidenTheRefinementsInliers) {
  const auto& small = test::GetSmallWorld();
  const auto& query = small.world.queries[0];
  std::mt19937_64 rng(test::TestSeed());
  std::normal_distribution<double> noise(0, 2.5);
  std::vector<RigFrame> frames = query.traversal.frames;
  for (RigFrame& frame : frames)
    for (FeatureSet& camera : frame.cameras)
      for (float& coordinate : camera.keypoints) coordinate += static_cast<float>(noise(rng));
  double nees[2] = {0, 0};
  size_t counted[2] = {0, 0}, widened = 0;
  for (int adapt = 0; adapt < 2; ++adapt) {
    LocalizerOptions options;
    options.adapt_refinement_threshold = adapt == 1;
    const Localizer localizer(small.map, options);
    for (size_t f = 0; f < frames.size(); ++f) {
      const LocalizationResult result = localizer.Localize(query.traversal.rig, frames[f]);
      if (!result.success() || !result.uncertainty.valid) continue;
      // The wider set is handed on (a session's window takes it): a superset of the inliers.
      if (adapt == 0) {
        EXPECT_TRUE(result.refinement_inliers.empty());
      }
      if (!result.refinement_inliers.empty()) {
        ++widened;
        EXPECT_GE(result.refinement_inliers.size(), result.inliers.size());
      }
      nees[adapt] += NormalizedSquaredError(
          result.uncertainty, PoseErrorInRig(result.world_from_rig(), query.ground_truth[f].world_from_rig));
      ++counted[adapt];
    }
  }
  ASSERT_GT(counted[0], 10u);
  ASSERT_GT(counted[1], 10u);
  const double fixed = nees[0] / counted[0], adapted = nees[1] / counted[1];
  std::printf("2.5 px keypoint noise, 4 px threshold: NEES mean %.2f with the threshold's inliers (%zu frames), "
              "%.2f within three measured sigmas (%zu)\n",
              fixed, counted[0], adapted, counted[1]);
  EXPECT_LT(adapted, 0.8 * fixed);
  EXPECT_LT(adapted, 9.0);
  EXPECT_GT(widened, counted[1] / 2);
  // Clean keypoints: the refinement keeps the threshold's inliers, nothing more is handed on.
  const Localizer clean(small.map, LocalizerOptions());
  size_t clean_widened = 0;
  for (const RigFrame& frame : query.traversal.frames)
    clean_widened += !clean.Localize(query.traversal.rig, frame).refinement_inliers.empty();
  EXPECT_LE(clean_widened, query.traversal.frames.size() / 5);
}

// Guided refinement re-matches every feature near its ray through the accepted pose: more
// inliers and no worse poses than the prioritized matching alone.
TEST(LocalizerTest, GuidedRefinementAddsInliersWithoutHurtingPoses) {
  const auto& small = test::GetSmallWorld();
  const auto& query = small.world.queries[0];
  LocalizerOptions guided_options;
  guided_options.guided_refinement = true;
  const Localizer plain(small.map, LocalizerOptions());
  const Localizer guided(small.map, guided_options);
  std::vector<StampedPose> plain_poses, guided_poses;
  size_t more_inliers = 0, both = 0;
  for (const auto& frame : query.traversal.frames) {
    const LocalizationResult a = plain.Localize(query.traversal.rig, frame);
    const LocalizationResult b = guided.Localize(query.traversal.rig, frame);
    if (a.success()) plain_poses.push_back({frame.timestamp, a.world_from_rig()});
    if (b.success()) guided_poses.push_back({frame.timestamp, b.world_from_rig()});
    EXPECT_EQ(a.success(), b.success()) << "frame t=" << frame.timestamp;
    if (a.success() && b.success()) {
      ++both;
      EXPECT_GT(b.stats.guided_matches, 0u);
      more_inliers += b.stats.num_inliers > a.stats.num_inliers;
      for (const auto& inlier : b.inliers) EXPECT_LT(inlier.angular_error, 0.05);
    }
  }
  ASSERT_GT(both, 10u);
  EXPECT_GE(more_inliers, both * 9 / 10);
  const auto plain_summary = Evaluate("plain", query.ground_truth, plain_poses, {});
  const auto guided_summary = Evaluate("guided", query.ground_truth, guided_poses, {});
  std::printf("median position error: %.4f m plain, %.4f m guided\n",
              plain_summary.median_position_error_m, guided_summary.median_position_error_m);
  EXPECT_LE(guided_summary.median_position_error_m, plain_summary.median_position_error_m * 1.1);
}

// A guided verification that nothing passes (every guided match must be an inlier): an early
// rig-mode pose is decided again exhaustively, and an exhaustive decision is never lost to
// the verification, it is returned as its plain pose and says so.
TEST(LocalizerTest, FailedGuidedVerificationKeepsTheExhaustivePlainPose) {
  const auto& small = test::GetSmallWorld();
  const auto& query = small.world.queries[0];
  LocalizerOptions strict;
  strict.guided_refinement = true;
  strict.guided_min_ratio = 1.0;
  strict.parallel = false;
  LocalizerOptions plain_options;
  plain_options.parallel = false;
  const Localizer guided(small.map, strict);
  const Localizer plain(small.map, plain_options);
  size_t unrefined = 0, frames = 0;
  for (size_t i = 0; i < query.traversal.frames.size(); i += 4) {
    const RigFrame& frame = query.traversal.frames[i];
    const LocalizationResult exhaustive_plain =
        plain.Localize(query.traversal.rig, frame, LocalizationMode::kExhaustive);
    if (!exhaustive_plain.success()) continue;
    ++frames;
    for (const LocalizationMode mode : {LocalizationMode::kExhaustive, LocalizationMode::kRig}) {
      const LocalizationResult result = guided.Localize(query.traversal.rig, frame, mode);
      ASSERT_TRUE(result.success()) << ModeName(mode) << " t=" << frame.timestamp << ": " << result.reason;
      if (result.stats.pose_refinement != LocalizationStats::PoseRefinement::kPlainVerificationFailed)
        continue;  // every guided match an inlier: it passed after all
      ++unrefined;
      EXPECT_NE(result.reason.find("the plain pose, not refined"), std::string::npos) << result.reason;
      EXPECT_GT(result.stats.guided_matches, 0u);
      if (mode == LocalizationMode::kRig) {
        EXPECT_NE(result.reason.find("exhaustive retry"), std::string::npos) << result.reason;
      }
      // The plain exhaustive decision, unrefined.
      EXPECT_LT((result.world_from_rig().translation - exhaustive_plain.world_from_rig().translation).norm(), 1e-6);
    }
  }
  ASSERT_GT(frames, 3u);
  EXPECT_GE(unrefined, frames);  // most of the 2 x frames results
}

TEST(LocalizerTest, AcceptanceNeedsMoreThanHalfOfTheCameras) {
  const auto& small = test::GetSmallWorld();
  const auto& query = small.world.queries[0];
  const Localizer localizer(small.map, LocalizerOptions());
  RigFrame frame = query.traversal.frames[0];
  ASSERT_TRUE(localizer.Localize(query.traversal.rig, frame).success());
  // Keep the features of two of the four cameras: exactly half, so the pose must be rejected.
  frame.cameras[2] = FeatureSet();
  frame.cameras[3] = FeatureSet();
  const LocalizationResult result = localizer.Localize(query.traversal.rig, frame);
  EXPECT_FALSE(result.success());
  if (result.status == LocalizationStatus::kRejected) {
    EXPECT_NE(result.reason.find("cameras"), std::string::npos) << result.reason;
  }
  // With the rule relaxed to "at least a third", the same frame is accepted.
  LocalizerOptions relaxed;
  relaxed.acceptance.min_camera_fraction = 0.3;
  EXPECT_TRUE(Localizer(small.map, relaxed).Localize(query.traversal.rig, frame).success());
}

TEST(LocalizerTest, ACancelledCallStopsBetweenStages) {
  const auto& small = test::GetSmallWorld();
  const Localizer localizer(small.map, LocalizerOptions());
  const auto& traversal = small.world.queries[0].traversal;
  const RigFrame& frame = traversal.frames[0];
  const std::function<bool()> at_once = [] { return true; };
  for (const LocalizationMode mode : {LocalizationMode::kRig, LocalizationMode::kExhaustive}) {
    const LocalizationResult result = localizer.Localize(traversal.rig, frame, mode, nullptr, &at_once);
    EXPECT_EQ(result.status, LocalizationStatus::kNoPose);
    EXPECT_NE(result.reason.find("cancelled after the word assignment"), std::string::npos) << result.reason;
    EXPECT_EQ(result.stats.num_matches, 0u);
  }
  // Cancelled on the second poll: the rig mode stops inside its matching loop.
  int polls = 0;
  const std::function<bool()> later = [&] { return ++polls >= 2; };
  const LocalizationResult later_result = localizer.Localize(traversal.rig, frame, LocalizationMode::kRig, nullptr, &later);
  EXPECT_EQ(later_result.status, LocalizationStatus::kNoPose);
  EXPECT_NE(later_result.reason.find("cancelled"), std::string::npos) << later_result.reason;
  // Never cancelled: as without the check.
  const std::function<bool()> never = [] { return false; };
  EXPECT_EQ(localizer.Localize(traversal.rig, frame, LocalizationMode::kRig, nullptr, &never).status,
            localizer.Localize(traversal.rig, frame, LocalizationMode::kRig).status);
}

TEST(LocalizerTest, EmptyFrameFailsWithAReason) {
  const auto& small = test::GetSmallWorld();
  const auto& rig = small.world.queries[0].traversal.rig;
  RigFrame frame;
  frame.cameras.resize(rig.cameras.size());
  const LocalizationResult result = Localizer(small.map, LocalizerOptions()).Localize(rig, frame);
  EXPECT_EQ(result.status, LocalizationStatus::kTooFewMatches);
  EXPECT_NE(result.reason.find("matches"), std::string::npos);
}

TEST(LocalizerTest, InvalidOptionsAreRejected) {
  const auto& small = test::GetSmallWorld();
  LocalizerOptions options;
  options.matching.ratio_2d3d = 1.5;
  EXPECT_THROW(Localizer(small.map, options), InputError);
  options = LocalizerOptions();
  options.max_reprojection_error_px = -1;
  EXPECT_THROW(Localizer(small.map, options), InputError);
  options = LocalizerOptions();
  options.acceptance.min_inliers = 2;
  EXPECT_THROW(Localizer(small.map, options), InputError);
  for (int threads : {0, -1, 65}) {
    options = LocalizerOptions();
    options.word_threads = threads;
    try {
      Localizer localizer(small.map, options);
      ADD_FAILURE() << "word_threads = " << threads << " accepted";
    } catch (const InputError& error) {
      EXPECT_NE(std::string(error.what()).find("word_threads"), std::string::npos) << error.what();
    }
  }
}

TEST(LocalizerTest, WordsDoNotDependOnTheNumberOfWordThreads) {
  const auto& small = test::GetSmallWorld();
  const auto& traversal = small.world.queries[0].traversal;
  // Frames merged into one with many features, so several threads get shares that cross cameras.
  RigFrame frame = traversal.frames[0];
  for (size_t c = 0; c < frame.cameras.size(); ++c)
    for (size_t f = 1; f < 4 && f < traversal.frames.size(); ++f) {
      const FeatureSet& more = traversal.frames[f].cameras[c];
      FeatureSet& camera = frame.cameras[c];
      camera.keypoints.insert(camera.keypoints.end(), more.keypoints.begin(), more.keypoints.end());
      camera.descriptors.insert(camera.descriptors.end(), more.descriptors.begin(), more.descriptors.end());
    }
  const PreparedFrame one = PrepareFrame(small.map, traversal.rig, frame, 1);
  ASSERT_GT(one.num_features(), 3 * 256u);
  for (int threads : {2, 3, 7}) {
    const PreparedFrame many = PrepareFrame(small.map, traversal.rig, frame, threads);
    for (size_t c = 0; c < one.cameras.size(); ++c)
      EXPECT_EQ(many.cameras[c].words, one.cameras[c].words) << threads << " threads, camera " << c;
  }
}

}  // namespace
}  // namespace rigloc

namespace rigloc {
namespace {

// The rig with camera `c` of its calibration made wrong.
// A wrong calibration never gives a confident wrong pose: every LOCALIZED result is within
// 0.25 m (3D) and 2 deg of the truth, and the cameras that disagree are named. With the right
// calibration, hardly any frame names a suspect.
TEST(CameraCheckTest, WrongCalibrationsAreNeverConfidentlyWrong) {
  const auto& small = test::GetSmallWorld();
  const auto& query = small.world.queries[0];
  ASSERT_EQ(query.ground_truth.size(), query.traversal.frames.size());
  const Localizer localizer(small.map, LocalizerOptions());
  std::printf("%-20s %8s %9s %10s %9s %11s\n", "calibration", "frames", "localized", "suspected",
              "named", "max err m");
  for (const RigPerturbation& perturbation : StandardRigPerturbations()) {
    const std::string how = perturbation.Name();
    const uint32_t wrong = 1;
    const RigCalibration rig = Perturb(query.traversal.rig, perturbation, wrong);
    size_t localized = 0, suspected = 0, named = 0;
    double max_error = 0;
    for (size_t i = 0; i < query.traversal.frames.size(); ++i) {
      const LocalizationResult result = localizer.Localize(rig, query.traversal.frames[i]);
      if (!result.calibration_suspects.empty()) ++suspected;
      for (uint32_t c : result.calibration_suspects) named += IsPerturbed(rig, perturbation, wrong, c);
      if (!result.success()) continue;
      ++localized;
      const Rigid3d truth = query.ground_truth[i].world_from_rig;
      const double error = (result.world_from_rig().translation - truth.translation).norm();
      const double angle = result.world_from_rig().rotation.angularDistance(truth.rotation) * 180 / M_PI;
      max_error = std::max(max_error, error);
      EXPECT_LT(error, 0.25) << how << ", frame " << i << ": " << result.reason;
      EXPECT_LT(angle, 2.0) << how << ", frame " << i << ": " << result.reason;
      if (how == "right") {
        EXPECT_EQ(result.camera_checks.size(), rig.cameras.size());
      }
    }
    std::printf("%-20s %8zu %9zu %10zu %9zu %11.3f\n", how.c_str(), query.traversal.frames.size(),
                localized, suspected, named, max_error);
    if (how == "right") {
      EXPECT_LE(suspected * 10, query.traversal.frames.size()) << "suspects on a right calibration";
      EXPECT_GE(localized * 10, query.traversal.frames.size() * 9);
    } else if (perturbation.kind == RigPerturbation::Kind::kSwap ||
               (perturbation.kind == RigPerturbation::Kind::kShift && perturbation.amount >= 0.5) ||
               (perturbation.kind == RigPerturbation::Kind::kRotate &&
                perturbation.amount >= 5 * M_PI / 180 - 1e-9)) {
      // Small errors (0.1 m, 1 deg) may go unnamed as long as the pose stays within the bounds.
      EXPECT_TRUE(named > 0 || localized == 0) << how << ": the wrong camera was never named";
    }
  }
}

// The small world's overcast frames have few matches per camera, so the pose of the others is
// uncertain along weak directions and the count alone rejects right cameras (the frame at
// t = 25.5 in rig mode: its own pose 1.2 cm from the rig pose, the others' pose explaining 1 of
// its 28 matches). The joint test must keep every frame the unchecked localizer localizes; with
// min_joint_f = 0 (the count alone) the same frames lose at least one.
TEST(CameraCheckTest, RightCamerasWithUncertainOthersAreTrusted) {
  const auto& small = test::GetSmallWorld();
  const auto& query = small.world.queries[1];
  auto localized = [&](bool check, double min_joint_f, size_t* suspected) {
    LocalizerOptions options;
    options.parallel = false;
    options.camera_check.enabled = check;
    options.camera_check.min_joint_f = min_joint_f;
    const Localizer localizer(small.map, options);
    size_t count = 0;
    *suspected = 0;
    for (const auto& frame : query.traversal.frames) {
      const LocalizationResult result = localizer.Localize(query.traversal.rig, frame);
      count += result.success();
      *suspected += !result.calibration_suspects.empty();
    }
    return count;
  };
  size_t suspected_off = 0, suspected_joint = 0, suspected_count = 0;
  const size_t off = localized(false, 0, &suspected_off);
  const size_t joint = localized(true, CameraCheckOptions().min_joint_f, &suspected_joint);
  const size_t count_only = localized(true, 0, &suspected_count);
  std::printf("overcast, %zu frames: localized %zu unchecked, %zu with the joint test (%zu named a "
              "suspect), %zu with the count alone (%zu)\n",
              query.traversal.frames.size(), off, joint, suspected_joint, count_only,
              suspected_count);
  EXPECT_EQ(joint, off);
  EXPECT_EQ(suspected_joint, 0u);
  EXPECT_LT(count_only, off) << "the case no longer exercises the joint test";
}

// A camera with many matches beside a wrongly calibrated one with a handful (a Strecha rig
// of 2: 63 and 9 matches, the second camera shifted 0.1 m, LOCALIZED 0.33 m and 2.2 deg off,
// the rig pose having given up 10 of the first camera's inliers to take 5 of the second's):
// here a narrow camera 0 of 60 matches and 6 of a camera 1 shifted 0.1 m, the accepted pose
// their least-squares compromise. The others (camera 1's inliers) are too few for a pose of
// their own, yet the joint test can judge camera 0 against them: it disagrees. With the
// right calibration it agrees; with min_others_inliers at min_own_inliers (as before) camera
// 0 is not judged at all, and neither is camera 1 (too few matches).
TEST(CameraCheckTest, AFewMatchesOfAWrongCameraCannotPullTheRigPose) {
  std::mt19937_64 rng(test::TestSeed());
  std::normal_distribution<double> noise(0, 3e-4);
  std::uniform_real_distribution<double> across(-0.1, 0.1), depth(9, 11);
  // Camera 0 looks along the rig's z, camera 1 60 deg to its side, 0.5 m away.
  const Rigid3d cam0_from_rig;
  const Rigid3d cam1_from_rig(Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 3, Eigen::Vector3d::UnitY())),
                              Eigen::Vector3d(0.5, 0, 0));
  const Rigid3d rig_from_world(Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ())),
                               Eigen::Vector3d(1, -2, 3));
  std::vector<RigCorrespondence> correspondences;
  auto observe = [&](uint32_t camera, const Rigid3d& cam_from_rig, size_t count) {
    for (size_t i = 0; i < count; ++i) {
      const double z = depth(rng);
      const Eigen::Vector3d in_cam(across(rng) * z, across(rng) * z, z);
      RigCorrespondence c;
      c.camera = camera;
      c.point_in_world = (cam_from_rig * rig_from_world).Inverse() * in_cam;
      c.ray_in_cam = (in_cam.normalized() + Eigen::Vector3d(noise(rng), noise(rng), 0)).normalized();
      correspondences.push_back(c);
    }
  };
  observe(0, cam0_from_rig, 60);
  observe(1, cam1_from_rig, 6);
  const double threshold = 4e-3;  // the inlier angle
  const Rigid3d cam1_shifted(cam1_from_rig.rotation, cam1_from_rig.translation + Eigen::Vector3d(0.1, 0, 0));
  auto check_first = [&](const Rigid3d& cam1_used, const CameraCheckOptions& options) {
    const std::vector<Rigid3d> cams_from_rig = {cam0_from_rig, cam1_used};
    // The accepted pose: refined on every correspondence it explains (a RANSAC's compromise).
    const std::vector<char> all(correspondences.size(), 1);
    const Rigid3d accepted = RefineRigPose(cams_from_rig, correspondences, all, rig_from_world, 100 * threshold);
    std::vector<size_t> per_camera;
    CountInliersPerCamera(cams_from_rig, correspondences, accepted, threshold, &per_camera, nullptr);
    EXPECT_GE(per_camera[1], 3u);  // (the compromise: camera 1's matches are inliers)
    RansacOptions ransac;
    ransac.seed = 7;
    return CheckCameras(cams_from_rig, correspondences, accepted, threshold, options, ransac)[0];
  };
  const CameraCheck wrong = check_first(cam1_shifted, CameraCheckOptions());
  std::printf("second camera shifted 0.1 m: the first camera judged %d, %zu of its %zu inliers "
              "explained by the rig pose, joint F %.1f\n", wrong.judged, wrong.rig_inliers,
              wrong.own_inliers, wrong.joint_f);
  EXPECT_TRUE(wrong.judged);
  EXPECT_FALSE(wrong.consistent);
  EXPECT_GT(wrong.joint_f, CameraCheckOptions().min_joint_f);
  const CameraCheck right = check_first(cam1_from_rig, CameraCheckOptions());
  std::printf("right calibration: judged %d, joint F %.1f\n", right.judged, right.joint_f);
  EXPECT_TRUE(right.judged);
  EXPECT_TRUE(right.consistent);
  CameraCheckOptions before;
  before.min_others_inliers = before.min_own_inliers;
  EXPECT_FALSE(check_first(cam1_shifted, before).judged);
}

TEST(CameraCheckTest, InvalidOptionsAreRejected) {
  LocalizerOptions options;
  options.camera_check.min_explained = 1.5;
  std::string error;
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("camera_check.min_explained"), std::string::npos) << error;
  options = LocalizerOptions();
  options.camera_check.min_own_inliers = 2;
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("camera_check.min_own_inliers"), std::string::npos) << error;
  options = LocalizerOptions();
  options.camera_check.others_angle_factor = 0.5;
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("camera_check.others_angle_factor"), std::string::npos) << error;
  options = LocalizerOptions();
  options.camera_check.min_joint_f = -1;
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("camera_check.min_joint_f"), std::string::npos) << error;
  options = LocalizerOptions();
  options.camera_check.min_others_inliers = 2;
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("camera_check.min_others_inliers"), std::string::npos) << error;
  options = LocalizerOptions();
  options.ambiguity.max_cost_increase = -1;
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("ambiguity.max_cost_increase"), std::string::npos) << error;
  options = LocalizerOptions();
  options.iterative_ransac.ambiguity.min_explained_share = 2;
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("iterative_ransac.ambiguity.min_explained_share"), std::string::npos) << error;
}

}  // namespace
}  // namespace rigloc
