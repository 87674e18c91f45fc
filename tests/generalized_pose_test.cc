#include <gtest/gtest.h>

#include <functional>
#include <limits>
#include <map>
#include <optional>
#include <random>

#include <Eigen/Eigenvalues>

#include "core/pose/calibrated_refinement.h"
#include "core/pose/exposure_timing.h"
#include "core/pose/generalized_absolute_pose.h"
#include "core/pose/pose_uncertainty.h"
#include "core/pose/ray_jacobian.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {

Eigen::Quaterniond RandomRotation(std::mt19937_64& rng) {
  std::normal_distribution<double> n(0, 1);
  return Eigen::Quaterniond(n(rng), n(rng), n(rng), n(rng)).normalized();
}

struct Problem {
  std::vector<Rigid3d> cams_from_rig;
  std::vector<RigCorrespondence> correspondences;
  std::vector<bool> is_outlier;
  Rigid3d rig_from_world;
};

// A random rig of `num_cameras` cameras looking outwards, a random pose, points in front of each
// camera with angular noise, and a fraction of outliers with random rays.
Problem MakeProblem(int num_cameras, int num_points, double outlier_ratio, double noise_rad,
                    std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-1, 1);
  std::uniform_real_distribution<double> depth(3, 40);
  std::normal_distribution<double> noise(0, noise_rad);
  Problem problem;
  for (int c = 0; c < num_cameras; ++c) {
    const Eigen::Quaterniond rig_from_cam_rotation =
        Eigen::Quaterniond(Eigen::AngleAxisd(2 * M_PI * c / num_cameras, Eigen::Vector3d::UnitZ())) *
        Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitY()));
    const Rigid3d rig_from_cam(rig_from_cam_rotation, Eigen::Vector3d(u(rng), u(rng), 0.2 * u(rng)));
    problem.cams_from_rig.push_back(rig_from_cam.Inverse());
  }
  problem.rig_from_world =
      Rigid3d(RandomRotation(rng), Eigen::Vector3d(20 * u(rng), 20 * u(rng), 5 * u(rng)));
  const Rigid3d world_from_rig = problem.rig_from_world.Inverse();
  std::uniform_real_distribution<double> unit(0, 1);
  for (int i = 0; i < num_points; ++i) {
    RigCorrespondence corr;
    corr.camera = static_cast<uint32_t>(i % num_cameras);
    const Eigen::Vector3d ray = Eigen::Vector3d(0.5 * u(rng), 0.5 * u(rng), 1).normalized();
    const Eigen::Vector3d point_in_cam = depth(rng) * ray;
    corr.point_in_world =
        world_from_rig * (problem.cams_from_rig[corr.camera].Inverse() * point_in_cam);
    const bool outlier = unit(rng) < outlier_ratio;
    Eigen::Vector3d observed = outlier ? Eigen::Vector3d(u(rng), u(rng), 1).normalized()
                                       : ray;
    observed = (observed + Eigen::Vector3d(noise(rng), noise(rng), noise(rng))).normalized();
    corr.ray_in_cam = observed;
    problem.correspondences.push_back(corr);
    problem.is_outlier.push_back(outlier);
  }
  return problem;
}

TEST(GeneralizedP3PTest, MinimalSampleContainsTruePose) {
  std::mt19937_64 rng(test::TestSeed());
  int found = 0;
  for (int trial = 0; trial < 50; ++trial) {
    const Problem problem = MakeProblem(3, 3, 0.0, 0.0, rng);
    const RigCorrespondence* sample[3] = {&problem.correspondences[0], &problem.correspondences[1],
                                          &problem.correspondences[2]};
    for (const Rigid3d& candidate : SolveGeneralizedP3P(problem.cams_from_rig, sample)) {
      if (RotationAngle(candidate.rotation, problem.rig_from_world.rotation) < 1e-6 &&
          (candidate.translation - problem.rig_from_world.translation).norm() < 1e-6) {
        ++found;
        break;
      }
    }
  }
  // OpenGV's gp3p loses the true root on a fraction of random samples (near-degenerate
  // configurations); RANSAC absorbs that, so the bar is "most samples".
  EXPECT_GE(found, 35);
}

// Three rays of one camera of a multi-camera rig: the central solver (chosen by SolveMinimal)
// finds the true pose. (OpenGV's gp3p on the same 50 samples found it 36 times: three rays
// from one centre are a degenerate input for the generalized solver.)
TEST(GeneralizedP3PTest, OneCameraSampleOfARigIsSolvedCentrally) {
  std::mt19937_64 rng(test::TestSeed());
  int found = 0;
  for (int trial = 0; trial < 50; ++trial) {
    const Problem problem = MakeProblem(3, 9, 0.0, 0.0, rng);
    // Correspondences 1, 4, 7 are all in camera 1 (i % 3).
    const RigCorrespondence* sample[3] = {&problem.correspondences[1], &problem.correspondences[4],
                                          &problem.correspondences[7]};
    ASSERT_EQ(sample[0]->camera, 1u);
    ASSERT_EQ(sample[2]->camera, 1u);
    for (const Rigid3d& candidate : SolveMinimal(problem.cams_from_rig, sample, true)) {
      if (RotationAngle(candidate.rotation, problem.rig_from_world.rotation) < 1e-6 &&
          (candidate.translation - problem.rig_from_world.translation).norm() < 1e-6) {
        ++found;
        break;
      }
    }
  }
  EXPECT_GE(found, 48);
}

struct RansacCase {
  int num_cameras;
  double outlier_ratio;
};

class RigRansacTest : public ::testing::TestWithParam<RansacCase> {};

TEST_P(RigRansacTest, RecoversPoseWithOutliersAndNoise) {
  std::mt19937_64 rng(test::TestSeed());
  const auto param = GetParam();
  for (int trial = 0; trial < 5; ++trial) {
    const double noise = 0.5 * M_PI / 180 / 60;  // 0.5 arc minute ~ 0.05 px at f = 400
    const Problem problem = MakeProblem(param.num_cameras, 200, param.outlier_ratio, noise, rng);
    RansacOptions options;
    options.max_angular_error = 0.005;
    options.seed = trial + 1;
    const RansacResult result =
        EstimateRigPoseRansac(problem.cams_from_rig, problem.correspondences, options);
    ASSERT_TRUE(result.success);
    const Rigid3d refined = RefineRigPose(problem.cams_from_rig, problem.correspondences,
                                          result.inlier_mask, result.rig_from_world,
                                          options.max_angular_error);
    EXPECT_LT(RotationAngle(refined.rotation, problem.rig_from_world.rotation), 1e-3);
    EXPECT_LT((refined.Inverse().translation - problem.rig_from_world.Inverse().translation).norm(),
              0.05);
    // Inliers found are (nearly) the true inliers.
    size_t wrong = 0;
    for (size_t i = 0; i < problem.is_outlier.size(); ++i)
      wrong += problem.is_outlier[i] == static_cast<bool>(result.inlier_mask[i]);
    EXPECT_LE(wrong, 4u);
  }
}

INSTANTIATE_TEST_SUITE_P(Rigs, RigRansacTest,
                         ::testing::Values(RansacCase{1, 0.0}, RansacCase{2, 0.3},
                                           RansacCase{3, 0.5}, RansacCase{4, 0.7},
                                           RansacCase{6, 0.5}),
                         [](const auto& info) {
                           return std::to_string(info.param.num_cameras) + "cams_" +
                                  std::to_string(static_cast<int>(info.param.outlier_ratio * 100)) +
                                  "pct_outliers";
                         });

// A starting pose (the camera check's: the pose the rig implies, refined): with noisy rays it
// has more inliers than minimal samples reach, so the adaptive stop comes sooner; a wrong one
// leaves the search exactly as it was.
TEST(RigRansacTest, AStartingPoseShortensTheSearchOnlyWhenItIsGood) {
  std::mt19937_64 rng(test::TestSeed());
  const Problem problem = MakeProblem(1, 200, 0.6, 0.0015, rng);
  RansacOptions options;
  options.max_angular_error = 0.005;
  const RansacResult plain = EstimateRigPoseRansac(problem.cams_from_rig, problem.correspondences, options);
  ASSERT_TRUE(plain.success);
  const RansacResult seeded = EstimateRigPoseRansac(problem.cams_from_rig, problem.correspondences,
                                                    options, &problem.rig_from_world);
  ASSERT_TRUE(seeded.success);
  EXPECT_GE(seeded.num_inliers, plain.num_inliers);
  EXPECT_LT(seeded.iterations, plain.iterations);
  // Measured: 82 samples for 95 inliers, 77 for the starting pose's 97.
  const Rigid3d wrong(problem.rig_from_world.rotation,
                      problem.rig_from_world.translation + Eigen::Vector3d(30, 0, 0));
  const RansacResult misled = EstimateRigPoseRansac(problem.cams_from_rig, problem.correspondences,
                                                    options, &wrong);
  EXPECT_EQ(misled.num_inliers, plain.num_inliers);
  EXPECT_EQ(misled.iterations, plain.iterations);
}

// Two poses each explain a group of the correspondences (as the first matches of a planar patch
// seen nearly affinely fit a true and a flipped pose): RANSAC takes the better-supported one,
// and with a filter that refuses it (a pose prior's bounds) the other, never a refused pose.
TEST(RigRansacTest, APoseFilterKeepsOnlyTheAllowedOfTwoConsistentPoses) {
  std::mt19937_64 rng(test::TestSeed());
  Problem problem = MakeProblem(2, 200, 0.0, 0.0005, rng);
  // The last 80 correspondences: their points moved by a world transform, so that they fit
  // rig_from_world * moved^-1, 8 m and 40 deg from the truth.
  const Rigid3d moved(Eigen::Quaterniond(Eigen::AngleAxisd(40 * M_PI / 180, Eigen::Vector3d::UnitZ())),
                      Eigen::Vector3d(8, 0, 0));
  for (size_t i = 120; i < problem.correspondences.size(); ++i)
    problem.correspondences[i].point_in_world = moved * problem.correspondences[i].point_in_world;
  const Rigid3d other = problem.rig_from_world * moved.Inverse();
  RansacOptions options;
  options.max_angular_error = 0.003;
  const auto near = [](const Rigid3d& a, const Rigid3d& b) {
    return (a.Inverse().translation - b.Inverse().translation).norm() < 0.1;
  };
  const RansacResult plain = EstimateRigPoseRansac(problem.cams_from_rig, problem.correspondences, options);
  ASSERT_TRUE(plain.success);
  EXPECT_TRUE(near(plain.rig_from_world, problem.rig_from_world));
  EXPECT_GE(plain.num_inliers, 110u);
  size_t refused = 0;
  options.pose_allowed = [&](const Rigid3d& rig_from_world) {
    const bool allowed = (rig_from_world.Inverse().translation - problem.rig_from_world.Inverse().translation).norm() > 2;
    refused += !allowed;
    return allowed;
  };
  const RansacResult filtered = EstimateRigPoseRansac(problem.cams_from_rig, problem.correspondences, options,
                                                      &problem.rig_from_world);  // a refused start too
  ASSERT_TRUE(filtered.success);
  EXPECT_TRUE(near(filtered.rig_from_world, other));
  EXPECT_GE(filtered.num_inliers, 70u);
  EXPECT_LE(filtered.num_inliers, 85u);
  EXPECT_GT(refused, 0u);
  // Nothing allowed: no pose.
  options.pose_allowed = [](const Rigid3d&) { return false; };
  EXPECT_FALSE(EstimateRigPoseRansac(problem.cams_from_rig, problem.correspondences, options).success);
}

TEST(RigRansacTest, FailsGracefullyOnTooFewCorrespondences) {
  std::mt19937_64 rng(test::TestSeed());
  const Problem problem = MakeProblem(2, 2, 0.0, 0.0, rng);
  const RansacResult result =
      EstimateRigPoseRansac(problem.cams_from_rig, problem.correspondences, RansacOptions());
  EXPECT_FALSE(result.success);
}

// The refinement converges from a pose 2 deg / 0.5 m off: to the truth without noise, and with
// a tenth of the masked-in correspondences wrong (the Cauchy loss holds them down) close to it;
// with fewer than 3 correspondences it returns the start unchanged.
TEST(RefineRigPoseTest, ConvergesFromAPerturbedPoseDespiteOutliers) {
  std::mt19937_64 rng(11);
  for (const double outliers : {0.0, 0.1}) {
    for (int trial = 0; trial < 10; ++trial) {
      const Problem problem = MakeProblem(3, 150, outliers, 0, rng);
      const Eigen::Vector3d axis = RandomRotation(rng) * Eigen::Vector3d::UnitX();
      const Rigid3d start(Eigen::Quaterniond(Eigen::AngleAxisd(2 * M_PI / 180, axis)) *
                              problem.rig_from_world.rotation,
                          problem.rig_from_world.translation + 0.5 * axis);
      const std::vector<char> all(problem.correspondences.size(), 1);
      const Rigid3d refined = RefineRigPose(problem.cams_from_rig, problem.correspondences, all, start, 0.005);
      const double rotation_error = RotationAngle(refined.rotation, problem.rig_from_world.rotation);
      const double position_error =
          (refined.Inverse().translation - problem.rig_from_world.Inverse().translation).norm();
      if (outliers == 0) {
        EXPECT_LT(rotation_error, 1e-7) << trial;
        EXPECT_LT(position_error, 1e-5) << trial;
      } else {
        EXPECT_LT(rotation_error, 2e-3) << trial;  // ~0.1 deg
        EXPECT_LT(position_error, 0.1) << trial;
      }
    }
  }
  const Problem problem = MakeProblem(2, 10, 0, 0, rng);
  std::vector<char> two(problem.correspondences.size(), 0);
  two[0] = two[1] = 1;
  const Rigid3d start(Eigen::Quaterniond::Identity(), Eigen::Vector3d(1, 2, 3));
  const Rigid3d same = RefineRigPose(problem.cams_from_rig, problem.correspondences, two, start, 0.005);
  EXPECT_EQ(same.translation, start.translation);
}

// A rig whose calibration is slightly wrong: the rays were observed by the true rig, the
// refinement is given camera 1 turned by 0.3 deg and moved 2 cm. The rigid refinement moves the
// rig pose toward a compromise; with the calibration uncertainty stated (2 cm, 0.2 deg) the
// rig pose stays closer to the truth, over 20 random problems, and with the right calibration
// it stays within a few millimetres of the rigid refinement's.
TEST(CalibratedRefinementTest, ASlightlyWrongCameraPullsTheRigPoseLess) {
  std::mt19937_64 rng(5);
  const CalibrationUncertainty uncertainty{0.02, 0.2 * M_PI / 180};
  double rigid_sum = 0, calibrated_sum = 0;
  for (int trial = 0; trial < 20; ++trial) {
    const Problem problem = MakeProblem(6, 300, 0, 5e-4, rng);
    const std::vector<char> all(problem.correspondences.size(), 1);
    std::vector<Rigid3d> wrong = problem.cams_from_rig;
    const Eigen::Quaterniond turn(Eigen::AngleAxisd(0.3 * M_PI / 180, Eigen::Vector3d::UnitY()));
    wrong[1].rotation = turn * wrong[1].rotation;
    wrong[1].translation = turn * wrong[1].translation + Eigen::Vector3d(0.02, 0, 0);
    auto position_error = [&](const Rigid3d& estimate) {
      return (estimate.Inverse().translation - problem.rig_from_world.Inverse().translation).norm();
    };
    const Rigid3d rigid = RefineRigPose(wrong, problem.correspondences, all, problem.rig_from_world, 0.01);
    std::vector<Rigid3d> corrections;
    const Rigid3d calibrated = RefineRigPoseWithCalibrationUncertainty(
        wrong, problem.correspondences, all, rigid, 0.01, uncertainty, &corrections);
    rigid_sum += position_error(rigid);
    calibrated_sum += position_error(calibrated);
    ASSERT_EQ(corrections.size(), 6u);
    // The wrong camera gets the largest rotation correction.
    double largest = 0;
    size_t largest_camera = 0;
    for (size_t c = 0; c < corrections.size(); ++c) {
      const double angle = RotationAngle(corrections[c].rotation, Eigen::Quaterniond::Identity());
      if (angle > largest) largest = angle, largest_camera = c;
    }
    EXPECT_EQ(largest_camera, 1u) << trial;
    // Right calibration: hardly any cost.
    const Rigid3d right_rigid =
        RefineRigPose(problem.cams_from_rig, problem.correspondences, all, problem.rig_from_world, 0.01);
    const Rigid3d right_calibrated = RefineRigPoseWithCalibrationUncertainty(
        problem.cams_from_rig, problem.correspondences, all, right_rigid, 0.01, uncertainty);
    EXPECT_LT(position_error(right_calibrated), position_error(right_rigid) + 0.005) << trial;
  }
  std::printf("mean position error over 20 rigs with camera 1 off: rigid %.4f m, with the "
              "calibration uncertainty %.4f m\n", rigid_sum / 20, calibrated_sum / 20);
  EXPECT_LT(calibrated_sum, 0.7 * rigid_sum);
  // Off, or one camera: the pose comes back unchanged.
  const Problem problem = MakeProblem(1, 50, 0, 0, rng);
  const std::vector<char> all(problem.correspondences.size(), 1);
  const Rigid3d start(Eigen::Quaterniond::Identity(), Eigen::Vector3d(1, 2, 3));
  EXPECT_EQ(RefineRigPoseWithCalibrationUncertainty(problem.cams_from_rig, problem.correspondences,
                                                    all, start, 0.01, uncertainty)
                .translation,
            start.translation);
}

// The pose covariance (issue 22): calibrated on random rigs with known ray noise (NEES mean
// near 6, about 68 % of the errors within the 68 % radii), shrinking with more inliers,
// elongated along a single camera's viewing direction, symmetric and positive definite.
TEST(PoseUncertaintyTest, CalibratedOnRandomRigsAndShapedByTheGeometry) {
  std::mt19937_64 rng(17);
  double nees_sum = 0;
  size_t within_horizontal = 0, within_heading = 0, trials = 0;
  for (int trial = 0; trial < 300; ++trial) {
    const Problem problem = MakeProblem(3, 120, 0, 1e-3, rng);
    const std::vector<char> all(problem.correspondences.size(), 1);
    const Rigid3d refined = RefineRigPose(problem.cams_from_rig, problem.correspondences, all,
                                          problem.rig_from_world, 1.0);
    const PoseUncertainty u = EstimatePoseUncertainty(problem.cams_from_rig, problem.correspondences, all, refined);
    ASSERT_TRUE(u.valid) << trial;
    ASSERT_TRUE(u.covariance.allFinite());
    EXPECT_LT((u.covariance - u.covariance.transpose()).norm(), 1e-12 * u.covariance.norm());
    using Solver6 = Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 6, 6>>;
    EXPECT_GT(Solver6(u.covariance).eigenvalues().minCoeff(), 0);
    EXPECT_NEAR(u.sigma_ray, 1e-3, 3e-4);
    const Rigid3d estimate = refined.Inverse(), truth = problem.rig_from_world.Inverse();
    nees_sum += NormalizedSquaredError(u, PoseErrorInRig(estimate, truth));
    within_horizontal += (estimate.translation - truth.translation).head<2>().norm() <= u.horizontal_m;
    within_heading += std::abs(HeadingError(estimate, truth)) <= u.heading_rad;
    ++trials;
  }
  std::printf("300 random rigs: NEES mean %.2f (6 expected), %.1f %% within the horizontal 68 %% "
              "radius, %.1f %% within the heading bound\n", nees_sum / trials,
              100.0 * within_horizontal / trials, 100.0 * within_heading / trials);
  EXPECT_NEAR(nees_sum / trials, 6.0, 1.0);
  EXPECT_NEAR(100.0 * within_horizontal / trials, 68.0, 8.0);
  EXPECT_NEAR(100.0 * within_heading / trials, 68.0, 8.0);

  // More inliers, less uncertainty (about 1/n).
  std::mt19937_64 same_a(3), same_b(3);
  const Problem few = MakeProblem(3, 100, 0, 1e-3, same_a);
  const Problem many = MakeProblem(3, 400, 0, 1e-3, same_b);
  auto trace = [](const Problem& p) {
    const std::vector<char> all(p.correspondences.size(), 1);
    return EstimatePoseUncertainty(p.cams_from_rig, p.correspondences, all, p.rig_from_world)
        .covariance.trace();
  };
  EXPECT_LT(trace(many), 0.5 * trace(few));

  // One camera seeing a narrow cone of distant points: uncertain along its viewing direction.
  const Problem one = MakeProblem(1, 200, 0, 1e-3, rng);
  const std::vector<char> all(one.correspondences.size(), 1);
  // (The classical covariance: its shape is the geometry's; the widening adds noise's.)
  const PoseUncertainty u = EstimatePoseUncertainty(one.cams_from_rig, one.correspondences, all,
                                                    one.rig_from_world, CovarianceModel::kClassical);
  ASSERT_TRUE(u.valid);
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> position(u.covariance.bottomRightCorner<3, 3>());
  const Eigen::Vector3d weakest = position.eigenvectors().col(2);  // largest eigenvalue
  const Eigen::Vector3d optical_axis_in_rig = one.cams_from_rig[0].rotation.conjugate() * Eigen::Vector3d::UnitZ();
  EXPECT_GT(std::abs(weakest.dot(optical_axis_in_rig)), 0.9);
  // Too few inliers: not valid, nothing made up.
  std::vector<char> three(one.correspondences.size(), 0);
  three[0] = three[1] = three[2] = 1;
  EXPECT_FALSE(EstimatePoseUncertainty(one.cams_from_rig, one.correspondences, three, one.rig_from_world).valid);
  // The Cauchy M-estimate's covariance (a threshold given: the refinement's loss scale) is the
  // least-squares one when the residuals are far inside the scale, and valid when they are not.
  const PoseUncertainty least_squares = EstimatePoseUncertainty(few.cams_from_rig, few.correspondences,
      std::vector<char>(few.correspondences.size(), 1), few.rig_from_world);
  const PoseUncertainty wide_loss = EstimatePoseUncertainty(few.cams_from_rig, few.correspondences,
      std::vector<char>(few.correspondences.size(), 1), few.rig_from_world,
      CovarianceModel::kClusterWidened, 1.0);
  const PoseUncertainty tight_loss = EstimatePoseUncertainty(few.cams_from_rig, few.correspondences,
      std::vector<char>(few.correspondences.size(), 1), few.rig_from_world,
      CovarianceModel::kClusterWidened, 3e-3);
  ASSERT_TRUE(least_squares.valid && wide_loss.valid && tight_loss.valid);
  EXPECT_LT((wide_loss.covariance - least_squares.covariance).norm(), 1e-3 * least_squares.covariance.norm());
  using Solver6 = Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 6, 6>>;
  EXPECT_GT(Solver6(tight_loss.covariance).eigenvalues().minCoeff(), 0);
  // A circular Gaussian's 68 % radius: 1.5096 sigma.
  EXPECT_NEAR(Radius2D(Eigen::Matrix2d::Identity() * 4.0, 0.68), 2 * 1.5096, 1e-3);
}

// The inliers' spread understates the errors' (the threshold cut the tail off): the variance is
// recovered from a truncated Gaussian sample, left alone without a threshold, and capped when the
// kept residuals fill the disc evenly.
TEST(PoseUncertaintyTest, TruncatedResidualVarianceUndoesTheInlierThreshold) {
  std::mt19937_64 rng(5);
  std::normal_distribution<double> n(0, 1.0);
  for (const double threshold : {1.5, 2.0, 3.0}) {
    double sum = 0;
    size_t kept = 0;
    for (int i = 0; i < 200000; ++i) {
      const double x = n(rng), y = n(rng);
      if (x * x + y * y >= threshold * threshold) continue;
      sum += x * x + y * y;
      ++kept;
    }
    EXPECT_LT(sum / kept / 2, 0.97) << threshold;  // what the inliers alone say, for 1
    EXPECT_NEAR(TruncatedResidualVariance(sum / kept, threshold), 1.0, 0.03) << threshold;
  }
  EXPECT_DOUBLE_EQ(TruncatedResidualVariance(3.0, 0), 1.5);
  // The Cauchy M-estimate's variance against least squares': about 1 for residuals far inside
  // its scale; above 1 for Gaussian noise at half the scale; below 1 with a heavy tail.
  std::vector<double> small, gaussian, tailed;
  for (int i = 0; i < 20000; ++i) {
    const double x = n(rng), y = n(rng);
    small.push_back(0.01 * (x * x + y * y));
    gaussian.push_back(x * x + y * y);
    tailed.push_back((i % 10 == 0 ? 25.0 : 1.0) * (x * x + y * y));
  }
  EXPECT_NEAR(CauchyVarianceFactor(small, 10.0), 1.0, 0.01);
  EXPECT_GT(CauchyVarianceFactor(gaussian, 2.0), 1.05);
  EXPECT_LT(CauchyVarianceFactor(tailed, 2.0), 1.0);
  EXPECT_DOUBLE_EQ(CauchyVarianceFactor({}, 2.0), 1.0);
  // Uniform in the disc of radius 1: mean squared norm 1/2, no Gaussian to see.
  EXPECT_DOUBLE_EQ(TruncatedResidualVariance(0.5, 1.0), 4 * 0.25);
}

// Errors shared by neighbouring rays (each camera's rays bent by a smooth field, as a small
// calibration error or a map region's common offset does, on top of independent noise): the
// classical covariance, which assumes independent errors, is overconfident; the widened one is
// close to calibrated, and never smaller than the classical one.
TEST(PoseUncertaintyTest, WidenedWhereNeighbouringErrorsAreShared) {
  std::mt19937_64 rng(29);
  std::normal_distribution<double> coefficient(0, 2e-3);
  double nees_classical = 0, nees_widened = 0;
  size_t within_classical = 0, within_widened = 0, trials = 0;
  for (int trial = 0; trial < 300; ++trial) {
    Problem problem = MakeProblem(3, 150, 0, 0.5e-3, rng);
    // Per camera: a field linear and bilinear in the ray's image coordinates (not aligned with
    // the estimator's cells).
    std::vector<Eigen::Matrix<double, 2, 3>> field(3);
    for (auto& f : field)
      for (int k = 0; k < 6; ++k) f(k / 3, k % 3) = coefficient(rng);
    for (RigCorrespondence& c : problem.correspondences) {
      const double x = c.ray_in_cam.x() / c.ray_in_cam.z(), y = c.ray_in_cam.y() / c.ray_in_cam.z();
      const Eigen::Vector2d bend = field[c.camera] * Eigen::Vector3d(x, y, x * y);
      c.ray_in_cam = (c.ray_in_cam + Eigen::Vector3d(bend.x(), bend.y(), 0)).normalized();
    }
    const std::vector<char> all(problem.correspondences.size(), 1);
    const Rigid3d refined = RefineRigPose(problem.cams_from_rig, problem.correspondences, all,
                                          problem.rig_from_world, 1.0);
    const PoseUncertainty classical = EstimatePoseUncertainty(
        problem.cams_from_rig, problem.correspondences, all, refined, CovarianceModel::kClassical);
    const PoseUncertainty widened =
        EstimatePoseUncertainty(problem.cams_from_rig, problem.correspondences, all, refined);
    ASSERT_TRUE(classical.valid && widened.valid) << trial;
    // Never more confident: widened - classical is positive semidefinite.
    using Solver6 = Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 6, 6>>;
    EXPECT_GT(Solver6(widened.covariance - classical.covariance).eigenvalues().minCoeff(),
              -1e-9 * classical.covariance.norm());
    EXPECT_LT((widened.covariance - widened.covariance.transpose()).norm(), 1e-12 * widened.covariance.norm());
    const Rigid3d estimate = refined.Inverse(), truth = problem.rig_from_world.Inverse();
    const auto error = PoseErrorInRig(estimate, truth);
    nees_classical += NormalizedSquaredError(classical, error);
    nees_widened += NormalizedSquaredError(widened, error);
    const double horizontal = (estimate.translation - truth.translation).head<2>().norm();
    within_classical += horizontal <= classical.horizontal_m;
    within_widened += horizontal <= widened.horizontal_m;
    ++trials;
  }
  std::printf("shared errors, 300 random rigs: classical NEES mean %.2f, %.1f %% within the "
              "horizontal radius; widened NEES mean %.2f, %.1f %%\n", nees_classical / trials,
              100.0 * within_classical / trials, nees_widened / trials, 100.0 * within_widened / trials);
  EXPECT_GT(nees_classical / trials, 10.0);
  EXPECT_LT(nees_widened / trials, 9.0);
  EXPECT_LT(100.0 * within_classical / trials, 55.0);
  EXPECT_GT(100.0 * within_widened / trials, 60.0);

  // The cells: equal counts per camera, every inlier in one, the others in none.
  const Problem problem = MakeProblem(2, 100, 0, 1e-3, rng);
  std::vector<char> mask(problem.correspondences.size(), 1);
  mask[0] = 0;
  const std::vector<int> cluster = ClusterByImageRegion(problem.correspondences, mask);
  std::map<int, int> counts;
  for (size_t i = 0; i < cluster.size(); ++i) {
    EXPECT_EQ(cluster[i] < 0, !mask[i]) << i;
    if (cluster[i] >= 0) ++counts[cluster[i]];
  }
  EXPECT_EQ(counts.size(), 2u * kClusterCellsPerAxis * kClusterCellsPerAxis);
  for (const auto& [id, count] : counts) {
    EXPECT_GE(count, 2) << id;
    EXPECT_LE(count, 4) << id;
  }
}

// A weakly constrained pose: one camera seeing a 3 m x 2 m planar patch 40 m away (a narrow
// field of view, where rotation and translation nearly trade off). The refinement must still
// reach the optimum, which takes far more steps than a well-spread rig (fountain-P11's 0007.jpg).
TEST(RefineRigPoseTest, ConvergesOnAWeaklyConstrainedPlanarScene) {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-1, 1);
  const std::vector<Rigid3d> cams_from_rig = {Rigid3d()};
  const Rigid3d truth(Eigen::Quaterniond(Eigen::AngleAxisd(0.2, Eigen::Vector3d::UnitY())),
                      Eigen::Vector3d(0.5, -0.3, 1.0));
  std::vector<RigCorrespondence> correspondences(120);
  for (auto& c : correspondences) {
    const Eigen::Vector3d in_cam(1.5 * u(rng), 1.0 * u(rng), 40);
    c.point_in_world = truth.Inverse() * in_cam;
    c.ray_in_cam = in_cam.normalized();
  }
  const Rigid3d start(Eigen::Quaterniond(Eigen::AngleAxisd(2 * M_PI / 180, Eigen::Vector3d::UnitX())) *
                          truth.rotation,
                      truth.translation + Eigen::Vector3d(1.0, 0.5, 0.5));
  const std::vector<char> all(correspondences.size(), 1);
  const Rigid3d refined = RefineRigPose(cams_from_rig, correspondences, all, start, 0.005);
  EXPECT_LT(RotationAngle(refined.rotation, truth.rotation), 1e-6);
  EXPECT_LT((refined.Inverse().translation - truth.Inverse().translation).norm(), 1e-4);
}

Eigen::Matrix3d ExpMap(const Eigen::Vector3d& w) {
  const double angle = w.norm();
  return angle > 0 ? Eigen::AngleAxisd(angle, w / angle).toRotationMatrix() : Eigen::Matrix3d::Identity();
}

// The refiners' hand-derived ray Jacobians (core/pose/ray_jacobian.h) against central finite
// differences of their own residual under their own parametrizations, at random poses, cameras
// and points (PoseLib's way of checking its Jacobians).
TEST(RayJacobianTest, MatchFiniteDifferences) {
  std::mt19937_64 rng(test::TestSeed());
  std::normal_distribution<double> n(0, 1);
  const double h = 1e-6;
  double worst_pose = 0, worst_calibrated = 0;
  for (int trial = 0; trial < 200; ++trial) {
    const Eigen::Matrix3d Rc = RandomRotation(rng).toRotationMatrix(), R = RandomRotation(rng).toRotationMatrix();
    const Eigen::Matrix3d A = ExpMap(0.05 * Eigen::Vector3d(n(rng), n(rng), n(rng)));
    const Eigen::Vector3d tc(n(rng), n(rng), n(rng)), t(3 * n(rng), 3 * n(rng), 3 * n(rng));
    const Eigen::Vector3d b = 0.05 * Eigen::Vector3d(n(rng), n(rng), n(rng));
    const Eigen::Vector3d X = 10 * Eigen::Vector3d(n(rng), n(rng), n(rng));
    const Eigen::Vector3d f = Eigen::Vector3d(n(rng), n(rng), n(rng)).normalized();
    Eigen::Vector3d r;
    Eigen::Matrix<double, 3, 6> J;
    ASSERT_TRUE(RigPoseRayResidual(Rc, tc, R, t, X, f, &r, &J));
    for (int k = 0; k < 6; ++k) {
      Eigen::Matrix<double, 6, 1> step = Eigen::Matrix<double, 6, 1>::Zero();
      step[k] = h;
      Eigen::Vector3d plus, minus;
      ASSERT_TRUE(RigPoseRayResidual(Rc, tc, ExpMap(step.head<3>()) * R, t + step.tail<3>(), X, f, &plus, nullptr));
      ASSERT_TRUE(RigPoseRayResidual(Rc, tc, ExpMap(-step.head<3>()) * R, t - step.tail<3>(), X, f, &minus, nullptr));
      worst_pose = std::max(worst_pose, ((plus - minus) / (2 * h) - J.col(k)).lpNorm<Eigen::Infinity>() /
                                            std::max(1.0, J.col(k).lpNorm<Eigen::Infinity>()));
    }
    Eigen::Matrix<double, 3, 12> Jc;
    ASSERT_TRUE(CalibratedRayResidual(Rc, tc, A, b, R, t, X, f, &r, &Jc));
    for (int k = 0; k < 12; ++k) {
      auto residual = [&](double sign) {
        Eigen::Matrix<double, 12, 1> step = Eigen::Matrix<double, 12, 1>::Zero();
        step[k] = sign * h;
        const Eigen::Matrix3d turn = ExpMap(step.segment<3>(6));
        Eigen::Vector3d out;
        EXPECT_TRUE(CalibratedRayResidual(Rc, tc, turn * A, turn * b + step.segment<3>(9),
                                          ExpMap(step.head<3>()) * R, t + step.segment<3>(3), X, f, &out, nullptr));
        return out;
      };
      worst_calibrated =
          std::max(worst_calibrated, ((residual(1) - residual(-1)) / (2 * h) - Jc.col(k)).lpNorm<Eigen::Infinity>() /
                                         std::max(1.0, Jc.col(k).lpNorm<Eigen::Infinity>()));
    }
    // The rig-pose residual is the calibrated one at the identity perturbation.
    Eigen::Vector3d r_pose, r_calibrated;
    ASSERT_TRUE(RigPoseRayResidual(Rc, tc, R, t, X, f, &r_pose, nullptr));
    ASSERT_TRUE(CalibratedRayResidual(Rc, tc, Eigen::Matrix3d::Identity(), Eigen::Vector3d::Zero(), R, t, X, f,
                                      &r_calibrated, nullptr));
    EXPECT_LT((r_pose - r_calibrated).norm(), 1e-12);
  }
  std::printf("worst relative Jacobian error: rig pose %.2e, calibrated %.2e\n", worst_pose, worst_calibrated);
  EXPECT_LT(worst_pose, 1e-6);
  EXPECT_LT(worst_calibrated, 1e-6);
  // A point at the camera centre has no ray.
  Eigen::Vector3d r;
  EXPECT_FALSE(RigPoseRayResidual(Eigen::Matrix3d::Identity(), Eigen::Vector3d::Zero(), Eigen::Matrix3d::Identity(),
                                  Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero(), Eigen::Vector3d::UnitZ(), &r, nullptr));
}

TEST(CountInliersTest, StopsEarlyOnlyBelowWhatIsNeeded) {
  std::mt19937_64 rng(test::TestSeed());
  const Problem problem = MakeProblem(4, 300, 0.5, 1e-4, rng);
  std::vector<size_t> per_camera;
  const size_t all = CountInliersPerCamera(problem.cams_from_rig, problem.correspondences,
                                           problem.rig_from_world, 0.01, &per_camera, nullptr);
  ASSERT_GT(all, 100u);
  for (size_t needed : {size_t(1), all / 2, all, all + 1, all + 50, size_t(1000)}) {
    const size_t counted = CountInliersPerCamera(problem.cams_from_rig, problem.correspondences,
                                                 problem.rig_from_world, 0.01, nullptr, nullptr,
                                                 needed);
    if (needed <= all)
      EXPECT_EQ(counted, all) << "needed " << needed;  // reachable: the full count
    else
      EXPECT_LT(counted, needed) << "needed " << needed;  // unreachable: any count below it
  }
  // A wrong pose is abandoned before the end (its count is then only a lower bound).
  const Rigid3d wrong(problem.rig_from_world.rotation,
                      problem.rig_from_world.translation + Eigen::Vector3d(5, 0, 0));
  EXPECT_LT(CountInliersPerCamera(problem.cams_from_rig, problem.correspondences, wrong, 0.01,
                                  nullptr, nullptr, all),
            all);
}

TEST(RansacOptionsTest, RejectsBadValues) {
  RansacOptions options;
  std::string error;
  EXPECT_TRUE(options.IsValid(&error));
  options.max_angular_error = 0.2;  // > 10 degrees
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("max_angular_error"), std::string::npos);
  options = RansacOptions();
  options.confidence = 1.0;
  EXPECT_FALSE(options.IsValid(&error));
}

// Exposure timing (issue 22): the pose where the features were taken, moved to the frame's
// timestamp, is calibrated against a Monte-Carlo run of the model it states: the exposure
// pose's own error (its covariance) and a delay drawn with the stated mean and sigma, the rig
// turning and driving; its NEES mean is 6, and the delay's spread lies along the twist.
TEST(ExposureTimingTest, MovedPoseIsCalibratedAgainstAMonteCarloRunOfItsModel) {
  std::mt19937_64 rng(7);
  std::normal_distribution<double> normal(0, 1);
  const Rigid3d world_from_rig_exposure(Eigen::Quaterniond(Eigen::AngleAxisd(0.7, Eigen::Vector3d::UnitZ())),
                                        Eigen::Vector3d(10, -4, 1.5));
  Matrix6d sigma_exposure = Matrix6d::Zero();
  sigma_exposure.diagonal() << 1e-6, 1e-6, 4e-6, 1e-4, 1e-4, 2e-4;
  sigma_exposure(3, 4) = sigma_exposure(4, 3) = 5e-5;
  PoseUncertainty uncertainty = UncertaintyFromCovariance(sigma_exposure, world_from_rig_exposure);
  ASSERT_TRUE(uncertainty.valid);
  RigTwist twist;
  twist.velocity = Eigen::Vector3d(10, 0.2, 0);
  twist.angular_velocity = Eigen::Vector3d(0, 0, 0.3);
  twist.sigma_velocity = 0.05;
  twist.sigma_angular_velocity = 0.002;
  ExposureTiming timing;
  timing.delay_mean_s = 0.03;
  timing.delay_sigma_s = 0.02;
  Rigid3d moved = world_from_rig_exposure;
  MoveToFrameTimestamp(timing, twist, &moved, &uncertainty);
  ASSERT_TRUE(uncertainty.valid);
  // Moved back by about mean * speed, along the rig's x axis.
  const Eigen::Vector3d back = world_from_rig_exposure.rotation.conjugate() *
                               (moved.translation - world_from_rig_exposure.translation);
  EXPECT_NEAR(back.x(), -0.3, 0.01);
  // The stated horizontal accuracy now holds the delay's spread, 0.02 s * 10 m/s = 0.2 m along
  // one axis (its 68 % radius about 0.2 m; the exposure pose alone states 0.015 m).
  EXPECT_GT(uncertainty.horizontal_m, 0.15);
  EXPECT_LT(uncertainty.horizontal_m, 0.4);
  const Eigen::LLT<Matrix6d> root(sigma_exposure);
  const Matrix6d L = root.matrixL();
  double nees = 0;
  const int n = 4000;
  for (int k = 0; k < n; ++k) {
    Eigen::Matrix<double, 6, 1> z;
    for (int i = 0; i < 6; ++i) z[i] = normal(rng);
    const Eigen::Matrix<double, 6, 1> e = L * z;  // truth = estimate * (Exp(e_theta), e_p)
    const Eigen::Vector3d theta = e.head<3>();
    const Eigen::Quaterniond turn(Eigen::AngleAxisd(theta.norm(), theta.normalized()));
    const Rigid3d exposure_truth = world_from_rig_exposure * Rigid3d(turn, e.tail<3>());
    RigTwist true_twist = twist;
    for (int i = 0; i < 3; ++i) {
      true_twist.velocity[i] += twist.sigma_velocity * normal(rng);
      true_twist.angular_velocity[i] += twist.sigma_angular_velocity * normal(rng);
    }
    const double delay = timing.delay_mean_s + timing.delay_sigma_s * normal(rng);
    const Rigid3d truth = exposure_truth * MotionOverDelay(true_twist, delay).Inverse();
    nees += NormalizedSquaredError(uncertainty, PoseErrorInRig(moved, truth));
  }
  EXPECT_NEAR(nees / n, 6.0, 0.4);
  // Without the moving, the same truths are far outside the exposure pose's covariance.
  const PoseUncertainty unmoved = UncertaintyFromCovariance(sigma_exposure, world_from_rig_exposure);
  const Rigid3d truth_at_mean = world_from_rig_exposure * MotionOverDelay(twist, timing.delay_mean_s).Inverse();
  EXPECT_GT(NormalizedSquaredError(unmoved, PoseErrorInRig(world_from_rig_exposure, truth_at_mean)), 100.0);
}

TEST(ExposureTimingTest, NothingMovesWithoutAStatedDelayAndBadValuesAreNamed) {
  const Rigid3d pose(Eigen::Quaterniond::Identity(), Eigen::Vector3d(1, 2, 3));
  Matrix6d covariance = Matrix6d::Identity() * 1e-4;
  PoseUncertainty uncertainty = UncertaintyFromCovariance(covariance, pose);
  RigTwist twist;
  twist.velocity = Eigen::Vector3d(10, 0, 0);
  Rigid3d moved = pose;
  MoveToFrameTimestamp(ExposureTiming{}, twist, &moved, &uncertainty);
  EXPECT_EQ(moved.translation, pose.translation);
  EXPECT_EQ(uncertainty.covariance, covariance);
  // A stated delay with a standing rig moves nothing either, but is still a stated timing.
  ExposureTiming timing;
  timing.delay_mean_s = 0.02;
  MoveToFrameTimestamp(timing, RigTwist{}, &moved, &uncertainty);
  EXPECT_NEAR((moved.translation - pose.translation).norm(), 0.0, 1e-12);

  auto bad = [](ExposureTiming t, std::optional<RigTwist> w, const std::string& fragment) {
    test::ExpectInputError([&] { CheckExposureTiming(t, w, "frame.exposure"); }, {"frame.exposure", fragment});
  };
  bad({-0.01, 0}, std::nullopt, "delay_mean_s");
  bad({2.0, 0}, std::nullopt, "delay_mean_s");
  bad({0.01, std::nan("")}, std::nullopt, "delay_sigma_s");
  RigTwist fast;
  fast.velocity = Eigen::Vector3d(200, 0, 0);
  bad({0.01, 0.01}, fast, "velocity_mps");
  RigTwist spinning;
  spinning.angular_velocity = Eigen::Vector3d(0, 0, 10);
  bad({0.01, 0.01}, spinning, "angular_velocity_deg_s");
  RigTwist unsure;
  unsure.sigma_velocity = -1;
  bad({0.01, 0.01}, unsure, "velocity_sigma_mps");
  unsure.sigma_velocity = 0;
  unsure.sigma_angular_velocity = std::numeric_limits<double>::infinity();
  bad({0.01, 0.01}, unsure, "angular_velocity_sigma_deg_s");
  EXPECT_NO_THROW(CheckExposureTiming({0.03, 0.02}, twist, "frame.exposure"));
}

}  // namespace
}  // namespace rigloc

#include "core/pose/iterative_ransac.h"
#include "core/pose/pose_ambiguity.h"

namespace rigloc {
namespace {

// `n` points drawn by `point_in_cam` (in the camera's frame), observed by a camera with
// f = 1000 px and `noise_px` of noise.
std::vector<RigCorrespondence> ObservedCorrespondences(const Rigid3d& cam_from_world, int n, double noise_px,
                                                       std::mt19937_64& rng,
                                                       const std::function<Eigen::Vector3d()>& point_in_cam) {
  std::normal_distribution<double> noise(0, noise_px / 1000);
  std::vector<RigCorrespondence> correspondences;
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector3d in_cam = point_in_cam();
    RigCorrespondence correspondence;
    correspondence.point_in_world = cam_from_world.Inverse() * in_cam;
    correspondence.ray_in_cam =
        (in_cam.normalized() + Eigen::Vector3d(noise(rng), noise(rng), noise(rng))).normalized();
    correspondences.push_back(correspondence);
  }
  return correspondences;
}

// The planar pose ambiguity: `n` points on a square patch of `size` metres, 10 m ahead and
// turned `tilt` about the camera's x axis.
std::vector<RigCorrespondence> PatchCorrespondences(const Rigid3d& cam_from_world, double size,
                                                    double tilt, int n, double noise_px,
                                                    std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-0.5, 0.5);
  const Eigen::Matrix3d turn = Eigen::AngleAxisd(tilt, Eigen::Vector3d::UnitX()).toRotationMatrix();
  return ObservedCorrespondences(cam_from_world, n, noise_px, rng, [&] {
    const double x = size * u(rng);
    return Eigen::Vector3d(Eigen::Vector3d(0, 0, 10) + turn * Eigen::Vector3d(x, size * u(rng), 0));
  });
}

// Points over the whole field of view at 4-30 m.
std::vector<RigCorrespondence> SpreadCorrespondences(const Rigid3d& cam_from_world, int n,
                                                     double noise_px, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-0.8, 0.8), depth(4, 30);
  return ObservedCorrespondences(cam_from_world, n, noise_px, rng, [&] {
    const double z = depth(rng);
    const double x = u(rng) * z;
    return Eigen::Vector3d(x, u(rng) * z, z);
  });
}

const Rigid3d kPatchCamFromWorld(Eigen::Quaterniond(Eigen::AngleAxisd(0.2, Eigen::Vector3d::UnitY())),
                                 Eigen::Vector3d(0.5, -0.2, 1));
constexpr double kPatchThreshold = 0.004;  // 4 px at f = 1000

double CentreDistance(const Rigid3d& a, const Rigid3d& b) {
  return (a.Inverse().translation - b.Inverse().translation).norm();
}

// A 30 px patch turned 52 deg, seen with 1 px noise: the pose flipped about the patch (turned
// about twice the tilt, 15 m away) fits its points as well as the true one. The probe finds it
// from the true pose, and the true pose from it (as when the flipped one was accepted: fountain-P11).
TEST(PoseAmbiguityTest, ATiltedPatchHasAMirrorPoseThatFitsAsWell) {
  const double tilt = 0.9;
  for (int trial = 0; trial < 10; ++trial) {
    std::mt19937_64 rng(test::TestSeed() + trial);
    const auto patch = PatchCorrespondences(kPatchCamFromWorld, 0.3, tilt, 60, 1.0, rng);
    const std::vector<char> all(patch.size(), 1);
    const Rigid3d truth = RefineRigPose({Rigid3d()}, patch, all, kPatchCamFromWorld, kPatchThreshold);
    const PoseAmbiguity at_truth =
        ProbePoseAmbiguity({Rigid3d()}, patch, all, truth, kPatchThreshold, false, AmbiguityOptions());
    ASSERT_TRUE(at_truth.ambiguous) << trial << ": " << at_truth.Describe();
    EXPECT_GT(at_truth.rotation_rad, 1.5 * tilt) << at_truth.Describe();
    EXPECT_GT(at_truth.offset_m, 5) << at_truth.Describe();
    EXPECT_GE(at_truth.explained, 0.8 * patch.size());
    EXPECT_EQ(at_truth.inliers, patch.size());
    // From the mirror pose, as a RANSAC hypothesis (refined first): the truth is the other one.
    const PoseAmbiguity at_mirror = ProbePoseAmbiguity({Rigid3d()}, patch, all, at_truth.rig_from_world,
                                                       kPatchThreshold, true, AmbiguityOptions());
    ASSERT_TRUE(at_mirror.ambiguous) << trial << ": " << at_mirror.Describe();
    EXPECT_LT(CentreDistance(at_mirror.rig_from_world, truth), 0.3) << at_mirror.Describe();
    EXPECT_NE(at_truth.Describe().find("fits the 60 inliers as well"), std::string::npos);
  }
}

// The same number of points over the whole image at many depths pin the pose down: every
// distinct pose fits them far worse; and the patch's points with them too.
TEST(PoseAmbiguityTest, PointsOverTheWholeImageAreNotAmbiguous) {
  for (int trial = 0; trial < 10; ++trial) {
    std::mt19937_64 rng(test::TestSeed() + trial);
    auto correspondences = SpreadCorrespondences(kPatchCamFromWorld, 60, 1.0, rng);
    std::vector<char> all(correspondences.size(), 1);
    Rigid3d pose = RefineRigPose({Rigid3d()}, correspondences, all, kPatchCamFromWorld, kPatchThreshold);
    PoseAmbiguity probe =
        ProbePoseAmbiguity({Rigid3d()}, correspondences, all, pose, kPatchThreshold, false, AmbiguityOptions());
    EXPECT_FALSE(probe.ambiguous) << trial << ": " << probe.Describe();
    // Usually no distinct pose explains even half of a few of them; when one does, far worse.
    EXPECT_TRUE(!probe.have_alternative || probe.cost_increase > 100) << probe.Describe();
    // 60 on a patch and 20 elsewhere: the mirror of the patch misses the 20.
    const auto patch = PatchCorrespondences(kPatchCamFromWorld, 0.3, 0.9, 60, 1.0, rng);
    correspondences.resize(20);
    correspondences.insert(correspondences.end(), patch.begin(), patch.end());
    all.assign(correspondences.size(), 1);
    pose = RefineRigPose({Rigid3d()}, correspondences, all, kPatchCamFromWorld, kPatchThreshold);
    probe = ProbePoseAmbiguity({Rigid3d()}, correspondences, all, pose, kPatchThreshold, false, AmbiguityOptions());
    EXPECT_FALSE(probe.ambiguous) << trial << ": " << probe.Describe();
  }
  // Too few inliers to probe, or no probe asked for: nothing is claimed.
  std::mt19937_64 rng(test::TestSeed());
  const auto three = SpreadCorrespondences(kPatchCamFromWorld, 3, 1.0, rng);
  EXPECT_FALSE(ProbePoseAmbiguity({Rigid3d()}, three, std::vector<char>(3, 1), kPatchCamFromWorld,
                                  kPatchThreshold, false, AmbiguityOptions()).have_alternative);
  AmbiguityOptions off;
  off.samples = 0;
  const auto patch = PatchCorrespondences(kPatchCamFromWorld, 0.3, 0.9, 60, 1.0, rng);
  EXPECT_FALSE(ProbePoseAmbiguity({Rigid3d()}, patch, std::vector<char>(patch.size(), 1),
                                  kPatchCamFromWorld, kPatchThreshold, false, off).ambiguous);
}

TEST(PoseAmbiguityTest, BadOptionsAreNamed) {
  const auto refused = [](const AmbiguityOptions& options, const std::string& field) {
    std::string error;
    EXPECT_FALSE(options.IsValid(&error)) << field;
    EXPECT_NE(error.find(field), std::string::npos) << error;
  };
  AmbiguityOptions options;
  std::string error;
  EXPECT_TRUE(options.IsValid(&error)) << error;
  options.samples = -1;
  refused(options, "samples");
  options = AmbiguityOptions();
  options.max_inliers = 3;
  refused(options, "max_inliers");
  options = AmbiguityOptions();
  options.min_rotation = std::nan("");
  refused(options, "min_rotation");
  options = AmbiguityOptions();
  options.min_explained_share = 1.5;
  refused(options, "min_explained_share");
  options = AmbiguityOptions();
  options.max_cost_increase = -1;
  refused(options, "max_cost_increase");
}

// One camera whose first 120 matches lie on a tilted patch, then 100 from the rest of the
// image: with the probe the iterative RANSAC puts off accepting a pose on the patch alone and
// accepts the true one once the other matches arrive; without it it accepts on the patch.
TEST(IterativeRansacTest, PutsOffAcceptingAnAmbiguousPatchUntilMatchesFromElsewhere) {
  std::mt19937_64 rng(test::TestSeed());
  std::vector<RigCorrespondence> correspondences =
      PatchCorrespondences(kPatchCamFromWorld, 0.3, 0.9, 120, 1.0, rng);
  const auto spread = SpreadCorrespondences(kPatchCamFromWorld, 100, 1.0, rng);
  correspondences.insert(correspondences.end(), spread.begin(), spread.end());
  RansacOptions ransac_options;
  ransac_options.max_angular_error = kPatchThreshold;
  for (const bool probe : {true, false}) {
    IterativeRansacOptions options;
    if (!probe) options.ambiguity.samples = 0;
    IterativeRansac ransac({Rigid3d()}, AcceptanceRule(), ransac_options, options, {});
    for (size_t added = 0; added < correspondences.size() && !ransac.accepted(); added += 10) {
      ransac.Add({correspondences.begin() + added, correspondences.begin() + added + 10});
      ransac.Step();
    }
    ASSERT_TRUE(ransac.accepted()) << probe;
    if (probe) {
      EXPECT_GT(ransac.correspondences().size(), 120u);
      EXPECT_GE(ransac.ambiguity_deferrals(), 1);
      EXPECT_NE(ransac.last_ambiguity().find("fits the"), std::string::npos) << ransac.last_ambiguity();
      EXPECT_TRUE(ransac.accepted_after_probe());
      // The true pose, not the mirror 15 m away (a RANSAC hypothesis: unrefined, within a metre).
      EXPECT_LT(CentreDistance(ransac.best().rig_from_world, kPatchCamFromWorld), 2);
    } else {
      EXPECT_LE(ransac.correspondences().size(), 120u);
      EXPECT_EQ(ransac.ambiguity_deferrals(), 0);
    }
  }
}

}  // namespace
}  // namespace rigloc
