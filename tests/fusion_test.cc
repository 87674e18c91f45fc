// Fusion of drifting VIO with noisy, partly wrong localizations (core/fusion).
#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <random>

#include "core/eval/calibration.h"
#include "core/eval/trajectory.h"
#include "core/fusion/pose_fusion.h"
#include "core/fusion/ray_residual.h"
#include "core/fusion/vio_buffer.h"
#include "core/fusion/window_back_end.h"
#include "core/io/vio_twist.h"
#include "core/pose/exposure_timing.h"
#include "core/pose/pose_uncertainty.h"
#include "tests/test_rigs.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {

using test::ExpectInputError;

using test::TwoCameraRig;

// Ground truth on a circle of radius 80 m at 10 m/s, the rig's x axis along the motion.
Rigid3d TrueWorldFromRig(double t) {
  const double radius = 80, omega = 10.0 / radius;
  const double angle = omega * t;
  return Rigid3d(YawRotation(angle + M_PI / 2),
                 Eigen::Vector3d(radius * std::cos(angle), radius * std::sin(angle), 1.5));
}

struct Scenario {
  std::vector<VioMotion> vio;          // 30 Hz, scale error, yaw bias, noise
  std::vector<Rigid3d> vio_only;       // integrated from the true start
  std::vector<double> yaw_rate_bias;   // per motion, rad/s
};

// `constant_yaw_rate_bias` (rad/s) is added to the random walk of the yaw-rate bias.
Scenario MakeVio(double duration, std::mt19937_64* rng, double constant_yaw_rate_bias = 0) {
  std::normal_distribution<double> normal(0, 1);
  Scenario scenario;
  const double rate = 30;
  Rigid3d vio_world_from_rig = TrueWorldFromRig(0);
  double yaw_bias = 0;
  for (int k = 1; k <= duration * rate; ++k) {
    const double t0 = (k - 1) / rate, t1 = k / rate;
    const Rigid3d truth = TrueWorldFromRig(t0).Inverse() * TrueWorldFromRig(t1);
    yaw_bias += 2e-6 * normal(*rng);
    VioMotion motion;
    motion.timestamp_prev = t0;
    motion.timestamp_curr = t1;
    const Eigen::Vector3d rotation_noise(2e-4 * normal(*rng), 2e-4 * normal(*rng),
                                         2e-4 * normal(*rng) + yaw_bias + constant_yaw_rate_bias / rate);
    scenario.yaw_rate_bias.push_back(yaw_bias * rate + constant_yaw_rate_bias);
    motion.prev_rig_from_curr_rig = Rigid3d(
        truth.rotation * Eigen::Quaterniond(Eigen::AngleAxisd(rotation_noise.norm(),
                                                              rotation_noise.normalized())),
        1.02 * truth.translation +
            0.005 * Eigen::Vector3d(normal(*rng), normal(*rng), normal(*rng)));
    motion.sigma_translation = 0.005;
    motion.sigma_rotation = 2e-4;
    scenario.vio.push_back(motion);
    vio_world_from_rig = vio_world_from_rig * motion.prev_rig_from_curr_rig;
    scenario.vio_only.push_back(vio_world_from_rig);
  }
  return scenario;
}

// Inlier rays of a localization whose pose is `world_from_rig` (the rays agree with that pose,
// as the inliers of a wrong localization agree with the wrong pose).
std::vector<RayObservation> Observations(const RigCalibration& rig, const Rigid3d& world_from_rig,
                                         std::mt19937_64* rng) {
  std::normal_distribution<double> normal(0, 1);
  std::uniform_real_distribution<double> uniform(-1, 1);
  std::vector<RayObservation> observations;
  for (uint32_t c = 0; c < rig.cameras.size(); ++c) {
    const Rigid3d world_from_cam = world_from_rig * rig.cameras[c].cam_from_rig.Inverse();
    for (int k = 0; k < 40; ++k) {
      const Eigen::Vector3d in_cam(8 * uniform(*rng), 4 * uniform(*rng), 10 + 20 * (uniform(*rng) + 1));
      RayObservation observation;
      observation.camera = c;
      observation.point_in_world = world_from_cam * in_cam;
      const Eigen::Vector3d noise(normal(*rng), normal(*rng), 0);
      observation.ray_in_cam = (in_cam.normalized() + 0.7 / 320 * noise).normalized();
      observations.push_back(observation);
    }
  }
  return observations;
}

double HorizontalError(const Rigid3d& a, const Rigid3d& b) {
  return (a.translation - b.translation).head<2>().norm();
}

Eigen::Quaterniond RandomRotation(std::mt19937_64& rng) {
  std::normal_distribution<double> n(0, 1);
  return Eigen::Quaterniond(n(rng), n(rng), n(rng), n(rng)).normalized();
}

// The hand-derived ray cost equals the autodiff one, value and Jacobians, also at quaternions
// off the unit sphere (Ceres evaluates the ambient 4-D Jacobian) and for rays behind the camera.
TEST(RayCostTest, MatchesAutoDiff) {
  std::mt19937_64 rng(7);
  std::normal_distribution<double> n(0, 1);
  double max_difference = 0;
  for (int trial = 0; trial < 200; ++trial) {
    const Rigid3d cam_from_rig(RandomRotation(rng), Eigen::Vector3d(n(rng), n(rng), n(rng)));
    const Eigen::Vector3d ray = Eigen::Vector3d(n(rng), n(rng), n(rng)).normalized();
    const Eigen::Vector3d point = 10 * Eigen::Vector3d(n(rng), n(rng), n(rng));
    const double weight = 0.5 + std::abs(n(rng));
    std::unique_ptr<ceres::CostFunction> analytic(RayResidual::Create(cam_from_rig, ray, point, weight));
    std::unique_ptr<ceres::CostFunction> autodiff(RayResidual::CreateAutoDiff(cam_from_rig, ray, point, weight));
    // (x, y, z, w), scaled off the unit sphere by up to +-20 %.
    Eigen::Vector4d q = RandomRotation(rng).coeffs() * (1 + 0.2 * std::tanh(n(rng)));
    Eigen::Vector3d t(n(rng), n(rng), n(rng));
    const double* parameters[2] = {q.data(), t.data()};
    double r_a[3], r_b[3], jq_a[12], jq_b[12], jt_a[9], jt_b[9];
    double* j_a[2] = {jq_a, jt_a};
    double* j_b[2] = {jq_b, jt_b};
    ASSERT_TRUE(analytic->Evaluate(parameters, r_a, j_a));
    ASSERT_TRUE(autodiff->Evaluate(parameters, r_b, j_b));
    for (int k = 0; k < 3; ++k) max_difference = std::max(max_difference, std::abs(r_a[k] - r_b[k]));
    for (int k = 0; k < 12; ++k) max_difference = std::max(max_difference, std::abs(jq_a[k] - jq_b[k]));
    for (int k = 0; k < 9; ++k) max_difference = std::max(max_difference, std::abs(jt_a[k] - jt_b[k]));
    // Residuals alone (no Jacobians requested) agree too.
    ASSERT_TRUE(analytic->Evaluate(parameters, r_a, nullptr));
    for (int k = 0; k < 3; ++k) max_difference = std::max(max_difference, std::abs(r_a[k] - r_b[k]));
  }
  EXPECT_LT(max_difference, 1e-9);
}

// One RobustRaysCost block has the cost and the gradient of one RayCost block per ray under
// ceres::CauchyLoss (the sliding window's two forms), with residuals small and large against
// the loss scale (the series near 0 and the closed form), and a Jacobian that matches numeric
// differentiation of its own residuals.
TEST(RayCostTest, OneRobustBlockEqualsPerRayBlocksUnderCauchy) {
  std::mt19937_64 rng(11);
  std::normal_distribution<double> n(0, 1);
  const double loss_scale = 1.0;
  for (int trial = 0; trial < 20; ++trial) {
    std::vector<RayResidual> rays;
    for (int i = 0; i < 30; ++i) {
      const Rigid3d cam_from_rig(RandomRotation(rng), Eigen::Vector3d(n(rng), n(rng), n(rng)));
      const Eigen::Vector3d point = 10 * Eigen::Vector3d(n(rng), n(rng), n(rng));
      // Weights from 1 to 1000: whitened residuals from ~1e-3 to ~1e3 times the loss scale.
      rays.emplace_back(cam_from_rig, Eigen::Vector3d(n(rng), n(rng), n(rng)).normalized(), point,
                        std::pow(10.0, 3 * std::abs(std::tanh(n(rng)))));
    }
    Eigen::Vector4d q = RandomRotation(rng).coeffs();
    Eigen::Vector3d t(n(rng), n(rng), n(rng));
    ceres::Problem per_ray, one_block;
    for (const RayResidual& ray : rays)
      per_ray.AddResidualBlock(new RayCost(ray), new ceres::CauchyLoss(loss_scale), q.data(), t.data());
    one_block.AddResidualBlock(new RobustRaysCost(rays, loss_scale), nullptr, q.data(), t.data());
    double cost_a, cost_b;
    std::vector<double> gradient_a, gradient_b;
    per_ray.Evaluate(ceres::Problem::EvaluateOptions(), &cost_a, nullptr, &gradient_a, nullptr);
    one_block.Evaluate(ceres::Problem::EvaluateOptions(), &cost_b, nullptr, &gradient_b, nullptr);
    EXPECT_NEAR(cost_a, cost_b, 1e-9 * std::max(1.0, cost_a));
    ASSERT_EQ(gradient_a.size(), gradient_b.size());
    for (size_t k = 0; k < gradient_a.size(); ++k)
      EXPECT_NEAR(gradient_a[k], gradient_b[k], 1e-7 * std::max(1.0, std::abs(gradient_a[k])));
    // The block's Jacobian against central differences of its residuals.
    const RobustRaysCost cost(rays, loss_scale);
    const size_t m = 3 * rays.size();
    std::vector<double> residuals(m), jq(m * 4), jt(m * 3), plus(m), minus(m);
    const double* parameters[2] = {q.data(), t.data()};
    double* jacobians[2] = {jq.data(), jt.data()};
    ASSERT_TRUE(cost.Evaluate(parameters, residuals.data(), jacobians));
    double worst = 0;
    for (int block = 0; block < 2; ++block)
      for (int c = 0; c < (block == 0 ? 4 : 3); ++c) {
        Eigen::Vector4d qp = q, qm = q;
        Eigen::Vector3d tp = t, tm = t;
        const double h = 1e-7;
        if (block == 0) qp[c] += h, qm[c] -= h;
        else tp[c] += h, tm[c] -= h;
        const double* p_plus[2] = {qp.data(), tp.data()};
        const double* p_minus[2] = {qm.data(), tm.data()};
        ASSERT_TRUE(cost.Evaluate(p_plus, plus.data(), nullptr));
        ASSERT_TRUE(cost.Evaluate(p_minus, minus.data(), nullptr));
        const int cols = block == 0 ? 4 : 3;
        const std::vector<double>& j = block == 0 ? jq : jt;
        for (size_t row = 0; row < m; ++row) {
          const double numeric = (plus[row] - minus[row]) / (2 * h);
          worst = std::max(worst, std::abs(numeric - j[row * cols + c]) / std::max(1.0, std::abs(numeric)));
        }
      }
    EXPECT_LT(worst, 1e-4) << "trial " << trial;
  }
}

TEST(VioBuffer, IntegratesWholeAndPartialMotions) {
  std::mt19937_64 rng(test::TestSeed());
  const Scenario scenario = MakeVio(3, &rng);
  VioBuffer buffer;
  for (const VioMotion& motion : scenario.vio) buffer.Add(motion, "vio");
  // Whole motions: the composition of motions 3..44.
  Rigid3d expected;
  for (int k = 3; k < 45; ++k) expected = expected * scenario.vio[k].prev_rig_from_curr_rig;
  const auto whole = buffer.Integrate(3 / 30.0, 45 / 30.0);
  ASSERT_TRUE(whole.has_value());
  EXPECT_LT((whole->start_from_end.translation - expected.translation).norm(), 1e-9);
  EXPECT_LT(RotationAngle(whole->start_from_end.rotation, expected.rotation), 1e-9);
  EXPECT_NEAR(whole->sigma_translation, 0.005 * std::sqrt(42.0), 1e-9);
  // Halves compose to the whole.
  const auto first = buffer.Integrate(0.2, 0.5 + 1 / 60.0);
  const auto second = buffer.Integrate(0.5 + 1 / 60.0, 1.1);
  const auto both = buffer.Integrate(0.2, 1.1);
  ASSERT_TRUE(first && second && both);
  const Rigid3d composed = first->start_from_end * second->start_from_end;
  EXPECT_LT((composed.translation - both->start_from_end.translation).norm(), 1e-9);
  // Not covered: before the first motion, after the last.
  EXPECT_FALSE(buffer.Integrate(-1, 0.5).has_value());
  EXPECT_FALSE(buffer.Integrate(2.5, 3.5).has_value());
}

TEST(VioBuffer, GapsAreNotBridged) {
  VioBuffer buffer;
  VioMotion motion;
  motion.timestamp_prev = 0;
  motion.timestamp_curr = 1;
  buffer.Add(motion, "vio");
  motion.timestamp_prev = 2;
  motion.timestamp_curr = 3;
  buffer.Add(motion, "vio");
  EXPECT_TRUE(buffer.Integrate(0, 1).has_value());
  EXPECT_FALSE(buffer.Integrate(0.5, 2.5).has_value());
}

TEST(VioBuffer, BadMotionsNameTheProblem) {
  VioBuffer buffer;
  VioMotion motion;
  motion.timestamp_prev = 1;
  motion.timestamp_curr = 1;
  ExpectInputError([&] { buffer.Add(motion, "vio 7"); }, {"vio 7", "must be after"});
  motion.timestamp_curr = 2;
  motion.prev_rig_from_curr_rig.translation.x() = NAN;
  ExpectInputError([&] { buffer.Add(motion, "vio 7"); }, {"not a finite"});
  motion.prev_rig_from_curr_rig = Rigid3d();
  motion.sigma_rotation = -1;
  ExpectInputError([&] { buffer.Add(motion, "vio 7"); }, {"vio 7", "sigma_rotation_rad = -1"});
  for (const double huge : {4.0, 1e6, 1e300}) {  // a non-finite covariance downstream, until 2026-12-25
    motion.sigma_rotation = huge;
    ExpectInputError([&] { buffer.Add(motion, "vio 7"); }, {"sigma_rotation_rad", "must be within [0, pi]"});
  }
  motion.sigma_rotation = 0;
  for (const double huge : {1001.0, 1e160, 1e300}) {
    motion.sigma_translation = huge;
    ExpectInputError([&] { buffer.Add(motion, "vio 7"); }, {"sigma_translation_m", "must be within [0, 1000] m"});
  }
  motion.sigma_translation = NAN;
  ExpectInputError([&] { buffer.Add(motion, "vio 7"); }, {"sigma_translation_m = nan"});
  motion.sigma_translation = 1000;
  motion.sigma_rotation = 3.14;
  buffer.Add(motion, "vio 7");  // the bounds themselves are accepted
  buffer = VioBuffer();
  motion.sigma_translation = 0;
  motion.sigma_rotation = 0;
  buffer.Add(motion, "vio 7");
  motion.timestamp_prev = 0.5;
  ExpectInputError([&] { buffer.Add(motion, "vio 8"); }, {"vio 8", "time order"});
}

// Marginalizing the node that leaves the window keeps what it knew: with the window's
// factors exact (no VIO floors), the newest node of a 4-node window that marginalizes ends
// close to the newest node of one optimization over all 25 nodes, much closer than a window
// that holds its oldest node fixed instead.
TEST(SlidingWindow, MarginalizingTheOldestNodeApproachesTheFullBatch) {
  std::mt19937_64 rng(test::TestSeed());
  std::normal_distribution<double> normal(0, 1);
  const RigCalibration rig = TwoCameraRig();
  const int num_nodes = 25;
  const Scenario scenario = MakeVio(num_nodes + 1, &rng);
  VioBuffer buffer;
  for (const VioMotion& motion : scenario.vio) buffer.Add(motion, "vio");
  SlidingWindowOptions options;
  options.vio_sigma_translation_per_metre = 0;
  options.vio_sigma_rotation_per_second = 0;
  // The batch holds the scale and bias constant over all 25 nodes: so must the window.
  options.vio_scale_walk = 0;
  options.yaw_rate_bias_walk = 0;
  SlidingWindowOptions batch_options = options, fixed_options = options;
  options.window_size = fixed_options.window_size = 4;
  fixed_options.marginalize_oldest = false;
  batch_options.window_size = num_nodes;
  SlidingWindow marginalized(rig, options), fixed(rig, fixed_options), batch(rig, batch_options);
  for (int k = 0; k < num_nodes; ++k) {
    const double t = k + 0.5;
    // A localization 5 cm off as the initial estimate; its rays carry the pixel noise.
    Rigid3d world_from_rig = TrueWorldFromRig(t);
    world_from_rig.translation += 0.05 * Eigen::Vector3d(normal(rng), normal(rng), 0);
    const std::vector<RayObservation> rays = Observations(rig, TrueWorldFromRig(t), &rng);
    IntegratedMotion motion;
    if (k > 0) {
      const auto integrated = buffer.Integrate(t - 1, t);
      ASSERT_TRUE(integrated.has_value());
      motion = *integrated;
    }
    for (SlidingWindow* window : {&marginalized, &fixed, &batch}) {
      window->AddNode(t, world_from_rig.Inverse(), rays, motion);
      ASSERT_TRUE(window->Optimize().usable);
    }
  }
  ASSERT_TRUE(marginalized.marginal_prior().has_value());
  EXPECT_FALSE(fixed.marginal_prior().has_value());
  EXPECT_FALSE(marginalized.nodes().front().fixed);
  EXPECT_TRUE(fixed.nodes().front().fixed);
  const Rigid3d best = batch.newest().rig_from_world.Inverse();
  const double marginalized_gap =
      (marginalized.newest().rig_from_world.Inverse().translation - best.translation).norm();
  const double fixed_gap = (fixed.newest().rig_from_world.Inverse().translation - best.translation).norm();
  const double truth_gap = (TrueWorldFromRig(num_nodes - 0.5).translation - best.translation).norm();
  std::printf("newest node vs the full batch: marginalized %.2f mm, fixed %.2f mm (batch vs truth "
              "%.2f mm); scale %.4f / %.4f / %.4f\n",
              1e3 * marginalized_gap, 1e3 * fixed_gap, 1e3 * truth_gap, marginalized.vio_scale(),
              fixed.vio_scale(), batch.vio_scale());
  EXPECT_LT(marginalized_gap, 0.3 * fixed_gap);
  EXPECT_NEAR(marginalized.vio_scale(), batch.vio_scale(), 1e-3);
}

// A timed node's rays (issue 22, exposure timing): TimedRaysCost is the RobustRaysCost of the
// pose moved by the offset along the twist (M(e)^-1 rig_from_world, MotionOverDelay), and its
// Jacobians in all three blocks match central differences of its own residuals.
TEST(RayCostTest, TimedRaysAreTheRaysOfTheMovedPoseWithExactJacobians) {
  std::mt19937_64 rng(5);
  std::normal_distribution<double> n(0, 1);
  double max_value_gap = 0, max_jacobian_gap = 0;
  for (int trial = 0; trial < 50; ++trial) {
    std::vector<RayResidual> rays;
    const Rigid3d cam_from_rig(RandomRotation(rng), Eigen::Vector3d(n(rng), n(rng), n(rng)));
    for (int k = 0; k < 4; ++k)
      rays.emplace_back(cam_from_rig, Eigen::Vector3d(n(rng), n(rng), 3 + n(rng)).normalized(),
                        Eigen::Vector3d(10 * n(rng), 10 * n(rng), 10 * n(rng)), 50.0);
    RigTwist twist;
    twist.velocity = Eigen::Vector3d(10 * n(rng), n(rng), n(rng));
    twist.angular_velocity = trial % 5 == 0 ? Eigen::Vector3d::Zero() : Eigen::Vector3d(0.2 * n(rng), 0.2 * n(rng), n(rng));
    const TimedRaysCost timed(rays, 1.0, twist.angular_velocity, twist.velocity);
    const RobustRaysCost plain(rays, 1.0);
    Eigen::Quaterniond q = RandomRotation(rng);
    Eigen::Vector3d t(n(rng), n(rng), n(rng));
    double e = 0.05 * n(rng);
    const int m = timed.num_residuals();
    std::vector<double> r_timed(m), r_plain(m);
    const double* timed_parameters[3] = {q.coeffs().data(), t.data(), &e};
    ASSERT_TRUE(timed.Evaluate(timed_parameters, r_timed.data(), nullptr));
    const Rigid3d moved = MotionOverDelay(twist, e).Inverse() * Rigid3d(q, t);
    const double* plain_parameters[2] = {moved.rotation.coeffs().data(), moved.translation.data()};
    ASSERT_TRUE(plain.Evaluate(plain_parameters, r_plain.data(), nullptr));
    for (int k = 0; k < m; ++k) max_value_gap = std::max(max_value_gap, std::abs(r_timed[k] - r_plain[k]));
    std::vector<double> jq(m * 4), jt(m * 3), je(m);
    double* jacobians[3] = {jq.data(), jt.data(), je.data()};
    ASSERT_TRUE(timed.Evaluate(timed_parameters, r_timed.data(), jacobians));
    double* blocks[3] = {q.coeffs().data(), t.data(), &e};
    const int sizes[3] = {4, 3, 1};
    for (int b = 0; b < 3; ++b)
      for (int c = 0; c < sizes[b]; ++c) {
        const double h = 1e-6, saved = blocks[b][c];
        std::vector<double> up(m), down(m);
        blocks[b][c] = saved + h;
        timed.Evaluate(timed_parameters, up.data(), nullptr);
        blocks[b][c] = saved - h;
        timed.Evaluate(timed_parameters, down.data(), nullptr);
        blocks[b][c] = saved;
        for (int k = 0; k < m; ++k) {
          const double numeric = (up[k] - down[k]) / (2 * h);
          max_jacobian_gap = std::max(max_jacobian_gap, std::abs(numeric - jacobians[b][k * sizes[b] + c]));
        }
      }
  }
  EXPECT_LT(max_value_gap, 1e-9);
  EXPECT_LT(max_jacobian_gap, 1e-5);
}

// Cameras looking left and right, which see where along the road the rig is (a forward and a
// backward camera see it only through the depth of their points).
RigCalibration SideLookingRig() {
  RigCalibration rig = TwoCameraRig();
  for (int k = 0; k < 2; ++k) {
    const double s = k == 0 ? 1 : -1;
    Eigen::Matrix3d cam_from_rig;
    cam_from_rig << s, 0, 0, 0, 0, -1, 0, s, 0;
    rig.cameras[k].cam_from_rig = Rigid3d(Eigen::Quaterniond(cam_from_rig), Eigen::Vector3d::Zero());
  }
  return rig;
}

// Frames with long exposures (|N(0, 42 ms)| after the timestamp) as window nodes at the
// timestamp plus the stated mean delay, with the stated sigma and the VIO's twist: one a second
// for num_nodes seconds, each with ray_sets sets of Observations where the rig was at exposure.
struct TimedFrame {
  double timestamp = 0, node_time = 0, delay = 0;
  Rigid3d initial;  // the localization's rig_from_world (where the rig was at exposure)
  std::vector<RayObservation> rays;
  IntegratedMotion motion;  // from the previous node
  NodeExposure exposure;
};
std::vector<TimedFrame> TimedFrames(const RigCalibration& rig, int num_nodes, int ray_sets, std::mt19937_64* rng) {
  std::normal_distribution<double> normal(0, 1);
  const Scenario scenario = MakeVio(num_nodes + 1, rng);
  VioBuffer buffer;
  for (const VioMotion& motion : scenario.vio) buffer.Add(motion, "vio");
  const double sigma = 0.042;
  std::vector<TimedFrame> frames(num_nodes);
  for (int k = 0; k < num_nodes; ++k) {
    TimedFrame& frame = frames[k];
    frame.timestamp = k + 0.5;
    frame.exposure.delay_mean_s = sigma * std::sqrt(2 / M_PI);
    frame.exposure.delay_sigma_s = sigma * std::sqrt(1 - 2 / M_PI);
    frame.node_time = frame.timestamp + frame.exposure.delay_mean_s;
    frame.delay = std::abs(sigma * normal(*rng));
    const Rigid3d at_exposure = TrueWorldFromRig(frame.timestamp + frame.delay);
    for (int set = 0; set < ray_sets; ++set)
      for (const RayObservation& ray : Observations(rig, at_exposure, rng)) frame.rays.push_back(ray);
    frame.initial = at_exposure.Inverse();
    if (k > 0) {
      const auto integrated = buffer.Integrate(frames[k - 1].node_time, frame.node_time);
      RIGLOC_ASSERT(integrated.has_value());
      frame.motion = *integrated;
    }
    const std::optional<RigTwist> twist = VioTwistAt(scenario.vio, frame.node_time);
    RIGLOC_ASSERT(twist.has_value());
    frame.exposure.twist = *twist;
  }
  return frames;
}

// Long exposures in the window (issue 22): each frame's rays show the rig |N(0, 42 ms)| after its
// timestamp. Nodes at the timestamp plus the stated mean delay, with the stated sigma and the
// VIO's twist, let the window estimate each frame's delay against the VIO links: the newest node
// is nearer the truth than in a window that takes the rays at the node's time, its covariance
// is calibrated (NEES mean near 6, against thousands without the delays; 6.6 on this seed),
// and the differences between frames' delays are found to a few milliseconds (a delay common
// to all frames is a clock offset that constant-velocity motion cannot show: only the delays'
// prior bounds it, which the covariance states).
TEST(SlidingWindow, EstimatesEachFramesExposureDelay) {
  std::mt19937_64 rng(test::TestSeed());
  const RigCalibration rig = SideLookingRig();
  const std::vector<TimedFrame> frames = TimedFrames(rig, 25, 2, &rng);
  SlidingWindowOptions options;
  SlidingWindow timed(rig, options), untimed(rig, options);
  double timed_squared = 0, untimed_squared = 0, timed_nees = 0, untimed_nees = 0;
  double difference_squared = 0;
  std::vector<double> delays;  // each frame's delay
  const double spread = frames.front().exposure.delay_sigma_s;
  int compared = 0;
  for (size_t k = 0; k < frames.size(); ++k) {
    const TimedFrame& frame = frames[k];
    delays.push_back(frame.delay);
    timed.AddNode(frame.node_time, frame.initial, frame.rays, frame.motion, frame.exposure);
    untimed.AddNode(frame.node_time, frame.initial, frame.rays, frame.motion);
    ASSERT_TRUE(timed.Optimize().usable);
    ASSERT_TRUE(untimed.Optimize().usable);
    if (k < 8) continue;  // once the window is full and the VIO scale settled
    const Rigid3d truth = TrueWorldFromRig(frame.node_time);
    const Rigid3d timed_pose = timed.newest().rig_from_world.Inverse();
    const Rigid3d untimed_pose = untimed.newest().rig_from_world.Inverse();
    timed_squared += (timed_pose.translation - truth.translation).squaredNorm();
    untimed_squared += (untimed_pose.translation - truth.translation).squaredNorm();
    ASSERT_TRUE(timed.newest_covariance().has_value() && untimed.newest_covariance().has_value());
    timed_nees += NormalizedSquaredError(
        UncertaintyFromCovariance(timed.newest_covariance()->topLeftCorner<6, 6>(), timed_pose),
        PoseErrorInRig(timed_pose, truth));
    untimed_nees += NormalizedSquaredError(
        UncertaintyFromCovariance(untimed.newest_covariance()->topLeftCorner<6, 6>(), untimed_pose),
        PoseErrorInRig(untimed_pose, truth));
    ++compared;
  }
  // Differences between the window's offsets (a delay common to all frames is a clock offset
  // that constant-velocity motion cannot show; only the delays' prior bounds it).
  for (size_t k = 1; k < timed.size(); ++k) {
    const size_t frame = delays.size() - timed.size() + k;
    const double estimated = timed.nodes()[k].delay_offset_s - timed.nodes()[k - 1].delay_offset_s;
    const double actual = delays[frame] - delays[frame - 1];
    difference_squared += (estimated - actual) * (estimated - actual);
  }
  const double timed_rms = std::sqrt(timed_squared / compared), untimed_rms = std::sqrt(untimed_squared / compared);
  const double difference_rms = std::sqrt(difference_squared / (timed.size() - 1));
  std::printf("newest node: %.1f mm RMS from the truth with the delays estimated (NEES mean %.1f), %.1f mm "
              "without (%.1f); consecutive offsets within %.1f ms RMS (spread %.1f ms)\n",
              1e3 * timed_rms, timed_nees / compared, 1e3 * untimed_rms, untimed_nees / compared,
              1e3 * difference_rms, 1e3 * spread);
  EXPECT_LT(timed_rms, 0.75 * untimed_rms);
  EXPECT_LT(timed_nees / compared, 12.0);
  EXPECT_GT(untimed_nees / compared, 10 * timed_nees / compared);
  EXPECT_LT(difference_rms, 0.25 * std::sqrt(2.0) * spread);
}

// The VIO translation floor weights the window's solve, not its covariance: with long
// exposures a node's place along the road comes from the VIO links to the other nodes (its own
// rays see it only up to its delay), and links stated at the VIO's sigma plus the floor made
// the newest node's covariance conservative along the road. Over six seeds, the same frames
// through a window that states the links at the VIO's sigma in its covariance and marginal
// prior (the default) and one that floors them there too.
TEST(SlidingWindow, TheTranslationFloorWeightsTheSolveNotTheCovariance) {
  const RigCalibration rig = SideLookingRig();
  double nees_stated = 0, nees_floored = 0, position_gap = 0, along_stated = 0, along_floored = 0;
  int compared = 0;
  for (int seed = 0; seed < 6; ++seed) {
    std::mt19937_64 rng(test::TestSeed() + seed);
    const std::vector<TimedFrame> frames = TimedFrames(rig, 40, 1, &rng);
    SlidingWindowOptions floored_options;
    floored_options.translation_floor_in_covariance = true;
    SlidingWindow stated(rig, SlidingWindowOptions()), floored(rig, floored_options);
    for (size_t k = 0; k < frames.size(); ++k) {
      const TimedFrame& frame = frames[k];
      stated.AddNode(frame.node_time, frame.initial, frame.rays, frame.motion, frame.exposure);
      floored.AddNode(frame.node_time, frame.initial, frame.rays, frame.motion, frame.exposure);
      ASSERT_TRUE(stated.Optimize().usable);
      ASSERT_TRUE(floored.Optimize().usable);
      if (k < 8) continue;
      const Rigid3d truth = TrueWorldFromRig(frame.node_time);
      const Rigid3d pose = stated.newest().rig_from_world.Inverse();
      const Rigid3d floored_pose = floored.newest().rig_from_world.Inverse();
      position_gap = std::max(position_gap, (pose.translation - floored_pose.translation).norm());
      ASSERT_TRUE(stated.newest_covariance().has_value() && floored.newest_covariance().has_value());
      nees_stated += NormalizedSquaredError(
          UncertaintyFromCovariance(stated.newest_covariance()->topLeftCorner<6, 6>(), pose),
          PoseErrorInRig(pose, truth));
      nees_floored += NormalizedSquaredError(
          UncertaintyFromCovariance(floored.newest_covariance()->topLeftCorner<6, 6>(), floored_pose),
          PoseErrorInRig(floored_pose, truth));
      // Along the direction of travel (the rig's x): e^2 / sigma^2, 1 when calibrated.
      along_stated += std::pow(PoseErrorInRig(pose, truth)(3), 2) / (*stated.newest_covariance())(3, 3);
      along_floored += std::pow(PoseErrorInRig(floored_pose, truth)(3), 2) / (*floored.newest_covariance())(3, 3);
      ++compared;
    }
  }
  nees_stated /= compared;
  nees_floored /= compared;
  along_stated /= compared;
  along_floored /= compared;
  std::printf("newest node over %d windows: NEES mean %.2f with the links at the VIO's sigma, %.2f floored "
              "(6 when calibrated); along the road e^2 / sigma^2 %.2f and %.2f (1); the poses differ by "
              "at most %.1f mm\n",
              compared, nees_stated, nees_floored, along_stated, along_floored, 1e3 * position_gap);
  // Measured: NEES 5.69 against 5.28, along the road 0.97 against 0.77, poses 27 mm apart at
  // most (the marginal prior, which the solve uses, differs too).
  EXPECT_GT(nees_stated, 4.5);
  EXPECT_LT(nees_stated, 8.0);
  EXPECT_GT(along_stated, 0.6);
  EXPECT_LT(along_stated, 1.5);
  EXPECT_LT(along_floored, 0.9 * along_stated);
  EXPECT_LT(nees_floored, nees_stated);
}

// A VIO whose heading drifts at 1 deg/s (a constant yaw-rate bias plus the random walk): the
// window estimates the bias, and its camera-rate poses stay closer to the truth than those of
// a window that does not.
TEST(SlidingWindow, EstimatesTheVioYawRateBias) {
  std::mt19937_64 rng(test::TestSeed());
  const RigCalibration rig = TwoCameraRig();
  const double duration = 60, bias = M_PI / 180;
  const Scenario scenario = MakeVio(duration, &rng, bias);
  PoseFusionOptions with, without;
  without.window.estimate_yaw_rate_bias = false;
  PoseFusion fusion(rig, with), plain(rig, without);
  double squared = 0, squared_plain = 0;
  size_t count = 0;
  for (size_t k = 0; k < scenario.vio.size(); ++k) {
    const double t = scenario.vio[k].timestamp_curr;
    const FusedPose fused = fusion.AddVio(scenario.vio[k]), fused_plain = plain.AddVio(scenario.vio[k]);
    if (t > 20 && fused.source == PoseSource::kFused && fused_plain.source == PoseSource::kFused) {
      squared += std::pow(HorizontalError(fused.world_from_rig, TrueWorldFromRig(t)), 2);
      squared_plain += std::pow(HorizontalError(fused_plain.world_from_rig, TrueWorldFromRig(t)), 2);
      ++count;
    }
    if ((k + 1) % 30 != 0) continue;
    const std::vector<RayObservation> rays = Observations(rig, TrueWorldFromRig(t), &rng);
    fusion.AddLocalization(t, TrueWorldFromRig(t).Inverse(), rays);
    plain.AddLocalization(t, TrueWorldFromRig(t).Inverse(), rays);
  }
  ASSERT_GT(count, 1000u);
  const double rmse = std::sqrt(squared / count), rmse_plain = std::sqrt(squared_plain / count);
  const double truth = scenario.yaw_rate_bias.back();
  std::printf("yaw-rate bias %.5f rad/s estimated %.5f; fused RMSE %.4f m, without the bias %.4f m\n",
              truth, fusion.window().yaw_rate_bias(), rmse, rmse_plain);
  EXPECT_NEAR(fusion.window().yaw_rate_bias(), truth, 0.1 * std::abs(truth));
  EXPECT_EQ(plain.window().yaw_rate_bias(), 0);
  EXPECT_LT(rmse, 0.8 * rmse_plain);
}

// The VIO's scale error changes during the session (2 % for a minute, then none, as after a VIO
// re-initialization): the scale's random walk lets the window follow it; with the walk off, a
// window that marginalized a minute at 2 % stays near that.
TEST(SlidingWindow, TheVioScaleFollowsAChange) {
  std::mt19937_64 rng(test::TestSeed());
  const RigCalibration rig = TwoCameraRig();
  const double duration = 240, change = 60;
  Scenario scenario = MakeVio(duration, &rng);
  for (VioMotion& motion : scenario.vio)
    if (motion.timestamp_prev >= change) motion.prev_rig_from_curr_rig.translation /= 1.02;
  PoseFusionOptions walking, frozen;
  frozen.window.vio_scale_walk = 0;
  PoseFusion fusion(rig, walking), fixed_scale(rig, frozen);
  for (size_t k = 0; k < scenario.vio.size(); ++k) {
    fusion.AddVio(scenario.vio[k]);
    fixed_scale.AddVio(scenario.vio[k]);
    if ((k + 1) % 30 != 0) continue;
    const double t = scenario.vio[k].timestamp_curr;
    const std::vector<RayObservation> rays = Observations(rig, TrueWorldFromRig(t), &rng);
    fusion.AddLocalization(t, TrueWorldFromRig(t).Inverse(), rays);
    fixed_scale.AddLocalization(t, TrueWorldFromRig(t).Inverse(), rays);
  }
  std::printf("VIO scale after the change (true 1): %.4f with the walk, %.4f without\n",
              fusion.window().vio_scale(), fixed_scale.window().vio_scale());
  EXPECT_NEAR(fusion.window().vio_scale(), 1.0, 0.005);
  EXPECT_GT(std::abs(fixed_scale.window().vio_scale() - 1.0),
            2 * std::abs(fusion.window().vio_scale() - 1.0));
}

TEST(PoseFusion, InvalidOptionsAreNamed) {
  PoseFusionOptions options;
  options.window.window_size = 1;
  ExpectInputError([&] { PoseFusion(TwoCameraRig(), options); },
                   {"window_size = 1", "window_size >= 2"});
  options = PoseFusionOptions();
  options.gate_rotation_deg = 0;
  ExpectInputError([&] { PoseFusion(TwoCameraRig(), options); }, {"gate_rotation_deg = 0"});
  // The VIO error model's options.
  options = PoseFusionOptions();
  options.window.yaw_rate_bias_sigma = 0;
  ExpectInputError([&] { PoseFusion(TwoCameraRig(), options); }, {"yaw_rate_bias_sigma = 0"});
  options = PoseFusionOptions();
  options.window.yaw_rate_bias_walk = std::nan("");
  ExpectInputError([&] { PoseFusion(TwoCameraRig(), options); }, {"yaw_rate_bias_walk = nan"});
  options = PoseFusionOptions();
  options.window.vio_scale_walk = -1;
  ExpectInputError([&] { PoseFusion(TwoCameraRig(), options); }, {"vio_scale_walk = -1"});
}

// Noisy localizations (0.15 m, 0.3 deg), 20 % of them wrong by 4-15 m, 1 Hz; VIO with a 2 %
// scale error and a yaw bias random walk: the fused error stays bounded while VIO alone drifts,
// no wrong localization enters the window, and the VIO scale is recovered.
TEST(PoseFusion, BoundedErrorWithDriftingVioAndWrongLocalizations) {
  std::mt19937_64 rng(test::TestSeed());
  std::normal_distribution<double> normal(0, 1);
  std::uniform_real_distribution<double> uniform(0, 1);
  const RigCalibration rig = TwoCameraRig();
  const double duration = 120;
  const Scenario scenario = MakeVio(duration, &rng);
  PoseFusion fusion(rig, PoseFusionOptions());
  size_t gated = 0, wrong = 0, wrong_accepted = 0;
  double max_fused_error = 0, sum_squared = 0, sum_squared_localization = 0;
  size_t fused_count = 0, localization_count = 0;
  for (size_t k = 0; k < scenario.vio.size(); ++k) {
    const FusedPose fused = fusion.AddVio(scenario.vio[k]);
    const double t = scenario.vio[k].timestamp_curr;
    if (fused.source == PoseSource::kFused) {
      const double error = HorizontalError(fused.world_from_rig, TrueWorldFromRig(t));
      if (t > 5) max_fused_error = std::max(max_fused_error, error);
      sum_squared += error * error;
      ++fused_count;
    }
    if ((k + 1) % 30 != 0) continue;
    // A localization at t.
    Rigid3d world_from_rig = TrueWorldFromRig(t);
    const bool is_wrong = uniform(rng) < 0.2;
    if (is_wrong) {
      ++wrong;
      const double angle = 2 * M_PI * uniform(rng);
      world_from_rig.translation += (4 + 11 * uniform(rng)) * Eigen::Vector3d(std::cos(angle), std::sin(angle), 0);
    } else {
      world_from_rig.translation += 0.15 * Eigen::Vector3d(normal(rng), normal(rng), normal(rng));
      world_from_rig.rotation = world_from_rig.rotation * YawRotation(0.3 * M_PI / 180 * normal(rng));
    }
    const double localization_error = HorizontalError(world_from_rig, TrueWorldFromRig(t));
    sum_squared_localization += localization_error * localization_error;
    ++localization_count;
    // The inliers of a correct localization see the true pose (its error comes from them); those
    // of a wrong one agree with the wrong pose.
    const FusionUpdate update = fusion.AddLocalization(
        t, world_from_rig.Inverse(),
        Observations(rig, is_wrong ? world_from_rig : TrueWorldFromRig(t), &rng));
    if (update.decision == FusionDecision::kGated) ++gated;
    // The gate states its decision as a Mahalanobis distance against its threshold.
    if (update.decision == FusionDecision::kAccepted && update.gate_threshold > 0) {
      EXPECT_LE(update.gate_distance, update.gate_threshold);
    }
    if (update.decision == FusionDecision::kGated) {
      EXPECT_NEAR(update.gate_threshold, std::sqrt(PoseFusionOptions().gate_chi_square), 1e-12);
      EXPECT_GT(update.gate_distance, update.gate_threshold);
    }
    if (is_wrong && (update.decision == FusionDecision::kAccepted ||
                     update.decision == FusionDecision::kRestarted))
      ++wrong_accepted;
  }
  const double fused_rmse = std::sqrt(sum_squared / fused_count);
  const double localization_rmse = std::sqrt(sum_squared_localization / localization_count);
  const double vio_drift = HorizontalError(scenario.vio_only.back(), TrueWorldFromRig(duration));
  std::printf("fused RMSE %.3f m (max %.3f), localization RMSE %.3f m, VIO-only final %.2f m, "
              "%zu wrong, %zu gated, %zu wrong accepted, scale %.4f\n",
              fused_rmse, max_fused_error, localization_rmse, vio_drift, wrong, gated,
              wrong_accepted, fusion.window().vio_scale());
  EXPECT_TRUE(fusion.tracking());
  EXPECT_GT(vio_drift, 5.0);               // the VIO alone drifts away
  EXPECT_LT(max_fused_error, 0.5);         // the fused pose does not
  EXPECT_LT(fused_rmse, 0.5 * localization_rmse);
  EXPECT_EQ(wrong_accepted, 0u);
  EXPECT_GE(gated, wrong);
  EXPECT_NEAR(fusion.window().vio_scale(), 1 / 1.02, 0.01);
}

TEST(PoseFusion, GpsBeforeTrackingThenFused) {
  std::mt19937_64 rng(test::TestSeed());
  const RigCalibration rig = TwoCameraRig();
  const Scenario scenario = MakeVio(4, &rng);
  PoseFusion fusion(rig, PoseFusionOptions());
  EXPECT_EQ(fusion.AddVio(scenario.vio[0]).source, PoseSource::kNone);
  PosePrior gps;
  gps.position_in_world = TrueWorldFromRig(1 / 30.0).translation + Eigen::Vector3d(3, 0, 0);
  gps.heading = YawOf(TrueWorldFromRig(1 / 30.0).rotation);
  fusion.AddGps(1 / 30.0, gps);
  FusedPose pose;
  for (size_t k = 1; k < 30; ++k) pose = fusion.AddVio(scenario.vio[k]);
  EXPECT_EQ(pose.source, PoseSource::kGps);
  EXPECT_LT(HorizontalError(pose.world_from_rig, TrueWorldFromRig(1.0)), 4.0);
  bool predicted = true;
  ASSERT_TRUE(fusion.PriorFor(1.0, &predicted).has_value());
  EXPECT_FALSE(predicted);
  // One localization is a candidate; the second, consistent one starts tracking.
  EXPECT_EQ(fusion.AddLocalization(1.0, TrueWorldFromRig(1.0).Inverse(),
                                   Observations(rig, TrueWorldFromRig(1.0), &rng)).decision,
            FusionDecision::kCandidate);
  for (size_t k = 30; k < 60; ++k) fusion.AddVio(scenario.vio[k]);
  EXPECT_EQ(fusion.AddLocalization(2.0, TrueWorldFromRig(2.0).Inverse(),
                                   Observations(rig, TrueWorldFromRig(2.0), &rng)).decision,
            FusionDecision::kAccepted);
  EXPECT_EQ(fusion.Current().source, PoseSource::kFused);
  EXPECT_LT(HorizontalError(fusion.Current().world_from_rig, TrueWorldFromRig(2.0)), 0.1);
  ASSERT_TRUE(fusion.PriorFor(2.0, &predicted).has_value());
  EXPECT_TRUE(predicted);
  // A localization ahead of the VIO waits for it.
  EXPECT_EQ(fusion.AddLocalization(2.5, TrueWorldFromRig(2.5).Inverse(),
                                   Observations(rig, TrueWorldFromRig(2.5), &rng)).decision,
            FusionDecision::kDeferred);
  std::vector<FusionUpdate> released;
  for (size_t k = 60; k < 76; ++k) fusion.AddVio(scenario.vio[k], &released);
  ASSERT_EQ(released.size(), 1u);
  EXPECT_EQ(released[0].decision, FusionDecision::kAccepted);
  EXPECT_EQ(fusion.window().size(), 3u);
  // Older than the newest node: stale.
  EXPECT_EQ(fusion.AddLocalization(2.2, TrueWorldFromRig(2.2).Inverse(), {}).decision,
            FusionDecision::kStale);
}

// The window started from two wrong (but mutually consistent) localizations; consecutive correct
// ones are gated first, then restart the window.
TEST(PoseFusion, RestartsFromConsistentGatedLocalizations) {
  std::mt19937_64 rng(test::TestSeed());
  const RigCalibration rig = TwoCameraRig();
  const Scenario scenario = MakeVio(10, &rng);
  PoseFusion fusion(rig, PoseFusionOptions());
  const Eigen::Vector3d offset(20, 0, 0);
  std::vector<FusionDecision> decisions;
  for (size_t k = 0; k < scenario.vio.size(); ++k) {
    fusion.AddVio(scenario.vio[k]);
    if ((k + 1) % 30) continue;
    const double t = scenario.vio[k].timestamp_curr;
    Rigid3d world_from_rig = TrueWorldFromRig(t);
    if (t < 2.5) world_from_rig.translation += offset;
    decisions.push_back(
        fusion.AddLocalization(t, world_from_rig.Inverse(), Observations(rig, world_from_rig, &rng)).decision);
  }
  ASSERT_GE(decisions.size(), 6u);
  EXPECT_EQ(decisions[0], FusionDecision::kCandidate);
  EXPECT_EQ(decisions[1], FusionDecision::kAccepted);
  EXPECT_EQ(decisions[2], FusionDecision::kGated);
  EXPECT_EQ(decisions[3], FusionDecision::kGated);
  EXPECT_EQ(decisions[4], FusionDecision::kRestarted);
  EXPECT_EQ(decisions[5], FusionDecision::kAccepted);
  EXPECT_LT(HorizontalError(fusion.Current().world_from_rig, TrueWorldFromRig(10)), 0.3);
}

// A random symmetric positive definite matrix with the given standard deviations.
StateCovariance RandomCovariance(const Eigen::Matrix<double, 8, 1>& sigmas, std::mt19937_64* rng) {
  std::normal_distribution<double> normal(0, 1);
  StateCovariance a;
  for (int i = 0; i < 8; ++i)
    for (int j = 0; j < 8; ++j) a(i, j) = normal(*rng);
  // Correlations from a random factor, scaled to the sigmas.
  StateCovariance correlation = a * a.transpose() + 8 * StateCovariance::Identity();
  const Eigen::Matrix<double, 8, 1> d = correlation.diagonal().cwiseSqrt().cwiseInverse();
  correlation = d.asDiagonal() * correlation * d.asDiagonal();
  return sigmas.asDiagonal() * correlation * sigmas.asDiagonal();
}

// The pose error of `samples` Monte-Carlo runs of the VIO model over the scenario's motions: a
// start drawn from `start` (its scale and bias parts added to `scale` and `bias`), each motion
// with white noise of sigma_t and sigma_r, and the scale and bias walking by `walks` per motion.
// Also the first-order propagation of `start` over the same motions (`propagated`).
Matrix6d MonteCarloPropagation(const Scenario& scenario, const StateCovariance& start, double scale,
                               double bias, double sigma_t, double sigma_r, const VioWalks& walks,
                               int samples, std::mt19937_64* rng, StateCovariance* propagated) {
  std::normal_distribution<double> normal(0, 1);
  const Rigid3d world_from_start = TrueWorldFromRig(0);
  *propagated = start;
  Rigid3d nominal = world_from_start;
  for (const VioMotion& motion : scenario.vio) {
    const double dt = motion.timestamp_curr - motion.timestamp_prev;
    const Rigid3d step = CorrectedVio(motion.prev_rig_from_curr_rig, dt, scale, bias);
    *propagated = PropagateStateCovariance(*propagated, step, scale, dt, sigma_t, sigma_r, walks);
    nominal = nominal * step;
  }
  const Eigen::LLT<StateCovariance> root(start);
  RIGLOC_ASSERT(root.info() == Eigen::Success);
  Matrix6d empirical = Matrix6d::Zero();
  for (int n = 0; n < samples; ++n) {
    Eigen::Matrix<double, 8, 1> z;
    for (int i = 0; i < 8; ++i) z[i] = normal(*rng);
    const Eigen::Matrix<double, 8, 1> delta = root.matrixL() * z;
    const Eigen::Vector3d dtheta = delta.head<3>();
    Rigid3d pose = world_from_start * Rigid3d(Eigen::Quaterniond(Eigen::AngleAxisd(
                                                  dtheta.norm(), dtheta.normalized())),
                                              delta.segment<3>(3));
    double sample_scale = scale + delta[6], sample_bias = bias + delta[7];
    for (const VioMotion& motion : scenario.vio) {
      const double dt = motion.timestamp_curr - motion.timestamp_prev;
      const Eigen::Vector3d n_r = sigma_r * Eigen::Vector3d(normal(*rng), normal(*rng), normal(*rng));
      const Eigen::Vector3d n_t = sigma_t * Eigen::Vector3d(normal(*rng), normal(*rng), normal(*rng));
      const Rigid3d noisy(motion.prev_rig_from_curr_rig.rotation *
                              Eigen::Quaterniond(Eigen::AngleAxisd(n_r.norm(), n_r.normalized())),
                          motion.prev_rig_from_curr_rig.translation + n_t);
      pose = pose * CorrectedVio(noisy, dt, sample_scale, sample_bias);
      sample_scale += walks.scale * std::sqrt(dt) * normal(*rng);
      sample_bias += walks.yaw_rate_bias * std::sqrt(dt) * normal(*rng);
    }
    const Eigen::Matrix<double, 6, 1> error = PoseErrorInRig(nominal, pose);
    empirical += error * error.transpose() / samples;
  }
  return empirical;
}

// Each entry within `fraction` of the diagonal scale.
void ExpectCovarianceNear(const Matrix6d& empirical, const Matrix6d& expected, double fraction) {
  for (int i = 0; i < 6; ++i)
    for (int j = 0; j < 6; ++j)
      EXPECT_NEAR(empirical(i, j), expected(i, j), fraction * std::sqrt(expected(i, i) * expected(j, j)))
          << "entry (" << i << ", " << j << ")";
}

// The propagation of a state's covariance over VIO motions (with the scale's and the yaw-rate
// bias' uncertainty and the motions' white noise) against a Monte-Carlo run of the same model.
TEST(FusionUncertainty, PropagationMatchesMonteCarlo) {
  std::mt19937_64 rng(test::TestSeed());
  const Scenario scenario = MakeVio(1.0, &rng);  // 30 motions, 10 m along a curve
  Eigen::Matrix<double, 8, 1> sigmas;
  sigmas << 0.01, 0.01, 0.02, 0.1, 0.1, 0.05, 0.02, 0.005;
  const StateCovariance start = RandomCovariance(sigmas, &rng);
  StateCovariance propagated;
  const Matrix6d empirical = MonteCarloPropagation(scenario, start, 0.98, 0.003, 0.005, 2e-4, {}, 20000, &rng,
                                                   &propagated);
  // 20000 samples: ~1-2 % sampling error.
  ExpectCovarianceNear(empirical, propagated.topLeftCorner<6, 6>(), 0.1);
}

// The same over 5 s with the scale and the bias walking (as the window's model has them): the
// propagation takes the walks, and without them its heading variance falls short.
TEST(FusionUncertainty, PropagationTakesTheScaleAndBiasWalks) {
  std::mt19937_64 rng(test::TestSeed());
  const Scenario scenario = MakeVio(5.0, &rng);  // 150 motions, 50 m
  Eigen::Matrix<double, 8, 1> sigmas;
  sigmas << 0.005, 0.005, 0.01, 0.05, 0.05, 0.05, 0.005, 0.001;
  const StateCovariance start = RandomCovariance(sigmas, &rng);
  const VioWalks walks{2e-3, 3e-3};
  StateCovariance propagated, without;
  const Matrix6d empirical =
      MonteCarloPropagation(scenario, start, 1.0, 0.0, 0.005, 2e-4, walks, 8000, &rng, &propagated);
  MonteCarloPropagation(scenario, start, 1.0, 0.0, 0.005, 2e-4, {}, 1, &rng, &without);
  std::printf("heading variance after 5 s: Monte Carlo %.3g, propagated %.3g, without the walks %.3g\n",
              empirical(2, 2), propagated(2, 2), without(2, 2));
  ExpectCovarianceNear(empirical, propagated.topLeftCorner<6, 6>(), 0.12);
  EXPECT_LT(without(2, 2), 0.8 * empirical(2, 2));
}

// A window of one node has no VIO, only its rays: its covariance is the localization's from the
// same rays (core/pose/pose_uncertainty.h), which checks the conversion from Ceres' tangent.
TEST(FusionUncertainty, OneNodeWindowHasTheLocalizationsCovariance) {
  std::mt19937_64 rng(test::TestSeed());
  const RigCalibration rig = TwoCameraRig();
  SlidingWindowOptions options;
  SlidingWindow window(rig, options);
  const Rigid3d world_from_rig = TrueWorldFromRig(3);
  const std::vector<RayObservation> observations = Observations(rig, world_from_rig, &rng);
  window.AddNode(3, world_from_rig.Inverse(), observations, IntegratedMotion());
  ASSERT_TRUE(window.Optimize().usable);
  ASSERT_TRUE(window.newest_covariance().has_value());
  std::vector<RigCorrespondence> correspondences;
  for (const RayObservation& o : observations) correspondences.push_back({o.camera, o.ray_in_cam, o.point_in_world});
  std::vector<Rigid3d> cams_from_rig;
  for (const RigCamera& camera : rig.cameras) cams_from_rig.push_back(camera.cam_from_rig);
  // The window's normal equations are the classical covariance's (without the localization's
  // widening for errors shared by neighbouring inliers).
  const PoseUncertainty localization = EstimatePoseUncertainty(
      cams_from_rig, correspondences, std::vector<char>(correspondences.size(), 1),
      window.newest().rig_from_world, CovarianceModel::kClassical);
  ASSERT_TRUE(localization.valid);
  const Matrix6d from_window = window.newest_covariance()->topLeftCorner<6, 6>();
  for (int i = 0; i < 6; ++i)
    for (int j = 0; j < 6; ++j)
      EXPECT_NEAR(from_window(i, j), localization.covariance(i, j),
                  0.05 * std::sqrt(localization.covariance(i, i) * localization.covariance(j, j)))
          << "entry (" << i << ", " << j << ")";
}

// A localization at t from rays of the true pose, its covariance the rays' own estimate.
void AddTrueLocalization(const RigCalibration& rig, double t, std::mt19937_64* rng, PoseFusion* fusion) {
  std::vector<Rigid3d> cams_from_rig;
  for (const RigCamera& camera : rig.cameras) cams_from_rig.push_back(camera.cam_from_rig);
  std::vector<RayObservation> rays = Observations(rig, TrueWorldFromRig(t), rng);
  std::vector<RigCorrespondence> correspondences;
  for (const RayObservation& o : rays) correspondences.push_back({o.camera, o.ray_in_cam, o.point_in_world});
  const Rigid3d rig_from_world = TrueWorldFromRig(t).Inverse();
  const PoseUncertainty own = EstimatePoseUncertainty(
      cams_from_rig, correspondences, std::vector<char>(correspondences.size(), 1), rig_from_world);
  RIGLOC_ASSERT(own.valid);
  fusion->AddLocalization(t, rig_from_world, std::move(rays), own.covariance);
}

// Every fused pose states a valid covariance (finite, symmetric, positive definite), the true
// errors are consistent with it (NEES about 6), and the predicted prior's bounds follow it.
TEST(FusionUncertainty, FusedPosesStateAConsistentCovariance) {
  std::mt19937_64 rng(test::TestSeed());
  const RigCalibration rig = TwoCameraRig();
  const Scenario scenario = MakeVio(60, &rng);
  PoseFusion fusion(rig, PoseFusionOptions());
  double nees_sum = 0;
  size_t poses = 0, within_horizontal = 0;
  for (size_t k = 0; k < scenario.vio.size(); ++k) {
    const FusedPose fused = fusion.AddVio(scenario.vio[k]);
    const double t = scenario.vio[k].timestamp_curr;
    if (fused.source == PoseSource::kFused && t > 10) {
      const PoseUncertainty& u = fused.uncertainty;
      ASSERT_TRUE(u.valid) << "t = " << t;
      ASSERT_TRUE(u.covariance.allFinite());
      EXPECT_LT((u.covariance - u.covariance.transpose()).cwiseAbs().maxCoeff(), 1e-12);
      EXPECT_GT(Eigen::SelfAdjointEigenSolver<Matrix6d>(u.covariance).eigenvalues().minCoeff(), 0);
      const Rigid3d truth = TrueWorldFromRig(t);
      nees_sum += NormalizedSquaredError(u, PoseErrorInRig(fused.world_from_rig, truth));
      within_horizontal += HorizontalError(fused.world_from_rig, truth) <= u.horizontal_m;
      ++poses;
      // The predicted prior's bounds: at least the floors, and at least prior_sigmas sigmas.
      const std::optional<PosePrior> prior = fusion.PriorFor(t);
      ASSERT_TRUE(prior.has_value());
      EXPECT_GE(prior->position_uncertainty, PoseFusionOptions().prior_position_m);
      EXPECT_GE(prior->position_uncertainty, PoseFusionOptions().prior_sigmas * u.horizontal_m / 1.5096 - 1e-9);
    }
    if ((k + 1) % 30 != 0) continue;
    AddTrueLocalization(rig, t, &rng, &fusion);
  }
  ASSERT_GT(poses, 1000u);
  const double nees_mean = nees_sum / poses;
  const double within = 100.0 * within_horizontal / poses;
  std::printf("fused poses %zu: NEES mean %.2f (6 when calibrated), %.1f %% within the 68 %% radius\n",
              poses, nees_mean, within);
  // One run's poses are correlated over time: wide bands, which a covariance off by a factor
  // of two (in sigma) leaves.
  EXPECT_GT(nees_mean, 2.0);
  EXPECT_LT(nees_mean, 18.0);
  EXPECT_GT(within, 35.0);
  EXPECT_LT(within, 95.0);
}

// Localizations 5 s apart with a VIO whose yaw-rate bias walks (MakeVio's, the simulator's
// 2e-6 rad per step^2): between them the heading drifts by the bias' error, and its stated
// bound holds only if the window's model walks the bias as the VIO does, within its span and
// after its newest node. The heading error squared over its stated variance, averaged over the
// camera-rate poses (1 when calibrated), with the default walk and with a third of it (the
// default before 2026-12-25: 1e-4 rad/s per sqrt(s)).
TEST(FusionUncertainty, SparseLocalizationsKeepTheHeadingBound) {
  const RigCalibration rig = TwoCameraRig();
  auto heading_ratio = [&](double walk, int seed) {
    std::mt19937_64 rng(test::TestSeed() + seed);
    const Scenario scenario = MakeVio(240, &rng);
    PoseFusionOptions options;
    options.window.yaw_rate_bias_walk = walk;
    PoseFusion fusion(rig, options);
    double sum = 0;
    size_t poses = 0;
    for (size_t k = 0; k < scenario.vio.size(); ++k) {
      const FusedPose fused = fusion.AddVio(scenario.vio[k]);
      const double t = scenario.vio[k].timestamp_curr;
      if (fused.source == PoseSource::kFused && t > 60) {
        const Eigen::Matrix<double, 6, 1> e = PoseErrorInRig(fused.world_from_rig, TrueWorldFromRig(t));
        sum += e(2) * e(2) / fused.uncertainty.covariance(2, 2);
        ++poses;
      }
      if ((k + 1) % 150 == 0) AddTrueLocalization(rig, t, &rng, &fusion);
    }
    RIGLOC_ASSERT(poses > 1000);
    return sum / poses;
  };
  const double walk = SlidingWindowOptions().yaw_rate_bias_walk;
  double ratio = 0, understated = 0;
  for (int seed = 0; seed < 3; ++seed) {  // one run's poses are correlated: 0.66-1.63 over six seeds
    ratio += heading_ratio(walk, seed) / 3;
    understated += heading_ratio(walk / 3, seed) / 3;
  }
  std::printf("heading e^2 / sigma^2 between localizations 5 s apart: %.2f with the VIO's bias walk, %.2f "
              "with a third of it (1 when calibrated; three seeds)\n", ratio, understated);
  EXPECT_GT(ratio, 0.5);
  EXPECT_LT(ratio, 1.8);
  EXPECT_GT(understated, 2 * ratio);
}

// Between a node's arrival and its solve (a few milliseconds, or until a solve succeeds) the
// published covariance is the localization's; the scale's and bias' rows are what the last
// solve said of them, or their priors after the window was cleared, never zero (a pose
// propagated from there would state its heading drift as none).
TEST(FusionUncertainty, ANodeNotYetSolvedKeepsTheDriftsCovariance) {
  std::mt19937_64 rng(test::TestSeed());
  const RigCalibration rig = TwoCameraRig();
  const Scenario scenario = MakeVio(3, &rng);
  VioBuffer buffer;
  for (const VioMotion& motion : scenario.vio) buffer.Add(motion, "vio");
  std::vector<Rigid3d> cams_from_rig;
  for (const RigCamera& camera : rig.cameras) cams_from_rig.push_back(camera.cam_from_rig);
  auto node = [&](double t, double previous) {
    NodeToAdd add;
    add.timestamp = t;
    add.rig_from_world = TrueWorldFromRig(t).Inverse();
    add.observations = Observations(rig, TrueWorldFromRig(t), &rng);
    std::vector<RigCorrespondence> correspondences;
    for (const RayObservation& o : add.observations)
      correspondences.push_back({o.camera, o.ray_in_cam, o.point_in_world});
    add.covariance = EstimatePoseUncertainty(cams_from_rig, correspondences,
                                             std::vector<char>(correspondences.size(), 1), add.rig_from_world)
                         .covariance;
    if (previous >= 0) add.motion_from_previous = *buffer.Integrate(previous, t);
    return add;
  };
  const SlidingWindowOptions options;
  WindowBackEnd back(rig, options);
  auto drift = [&] { return back.snapshot()->newest_covariance->bottomRightCorner<2, 2>().eval(); };
  WindowCommand restart{WindowCommand::Kind::kRestart, {}};
  restart.nodes.push_back(node(0.5, -1));
  back.Apply(restart);
  ASSERT_TRUE(back.snapshot()->newest_covariance.has_value());
  EXPECT_DOUBLE_EQ(drift()(0, 0), options.vio_scale_sigma * options.vio_scale_sigma);
  EXPECT_DOUBLE_EQ(drift()(1, 1), options.yaw_rate_bias_sigma * options.yaw_rate_bias_sigma);
  WindowCommand append{WindowCommand::Kind::kAppend, {}};
  append.nodes.push_back(node(1.5, 0.5));
  back.Apply(append);
  ASSERT_TRUE(back.Optimize().usable);
  const Eigen::Matrix2d solved = drift();
  EXPECT_GT(solved(1, 1), 0);
  append.nodes = {node(2.5, 1.5)};
  back.Apply(append);  // not yet solved
  EXPECT_EQ(drift(), solved);
  back.Apply(WindowCommand{WindowCommand::Kind::kClear, {}});
  restart.nodes = {node(2.5, -1)};
  back.Apply(restart);
  EXPECT_DOUBLE_EQ(drift()(1, 1), options.yaw_rate_bias_sigma * options.yaw_rate_bias_sigma);
}

// Before tracking the pose's uncertainty is the GPS fix's stated sigmas (a third of its bounds
// when it states none); bad sigmas are refused, naming the field.
TEST(FusionUncertainty, GpsPoseCarriesTheFixsSigmas) {
  std::mt19937_64 rng(test::TestSeed());
  const Scenario scenario = MakeVio(2, &rng);
  PoseFusion fusion(TwoCameraRig(), PoseFusionOptions());
  PosePrior gps;
  gps.position_in_world = TrueWorldFromRig(1 / 30.0).translation;
  gps.heading = YawOf(TrueWorldFromRig(1 / 30.0).rotation);
  gps.position_uncertainty = 30;
  gps.heading_uncertainty = 0.3;
  fusion.AddVio(scenario.vio[0]);
  fusion.AddGps(1 / 30.0, gps, GpsSigmas{2.0, 0.05});
  FusedPose pose = fusion.AddVio(scenario.vio[1]);
  ASSERT_EQ(pose.source, PoseSource::kGps);
  ASSERT_TRUE(pose.uncertainty.valid);
  EXPECT_NEAR(pose.uncertainty.horizontal_m, 1.5096 * 2.0, 0.05);  // the Rayleigh 68 % radius
  EXPECT_NEAR(pose.uncertainty.heading_rad, 0.9945 * 0.05, 0.002);
  fusion.AddGps(2 / 30.0, gps);  // no sigmas: a third of the bounds
  pose = fusion.AddVio(scenario.vio[2]);
  EXPECT_NEAR(pose.uncertainty.horizontal_m, 1.5096 * 10.0, 0.2);
  EXPECT_NEAR(pose.uncertainty.heading_rad, 0.9945 * 0.1, 0.003);
  ExpectInputError([&] { fusion.AddGps(3 / 30.0, gps, GpsSigmas{-1, 0}); }, {"gps fix.sigma_position_m = -1"});
  ExpectInputError([&] { fusion.AddGps(3 / 30.0, gps, GpsSigmas{1, NAN}); }, {"gps fix.sigma_heading_deg"});
}

TEST(PoseFusion, BadLocalizationAndGpsInput) {
  PoseFusion fusion(TwoCameraRig(), PoseFusionOptions());
  ExpectInputError([&] { fusion.AddLocalization(NAN, Rigid3d(), {}); }, {"timestamp"});
  RayObservation observation;
  observation.camera = 5;
  ExpectInputError([&] { fusion.AddLocalization(1, Rigid3d(), {observation}); }, {"camera index"});
  PosePrior gps;
  gps.position_uncertainty = -1;
  ExpectInputError([&] { fusion.AddGps(1, gps); }, {"gps fix"});
  gps.position_uncertainty = 10;
  fusion.AddGps(2, gps);
  ExpectInputError([&] { fusion.AddGps(1.5, gps); }, {"gps fix.timestamp = 1.5", "before the previous fix's 2"});
  // A fix far in the future is refused once there is VIO to compare with; one that came before
  // any VIO does not lock the real fixes out (it was accepted: they used to be "before" it).
  fusion.AddGps(1e9, gps);
  VioMotion motion;
  motion.timestamp_prev = 2;
  motion.timestamp_curr = 2.1;
  fusion.AddVio(motion);
  fusion.AddGps(2.1, gps);
  ExpectInputError([&] { fusion.AddGps(1e9, gps); },
                   {"gps fix.timestamp = 1e+09", "after the latest VIO (t = 2.1)", "at most 60 s"});
  ExpectInputError([&] { fusion.AddGps(1e300, gps); }, {"gps fix.timestamp = 1e+300"});
  fusion.AddGps(2.2, gps);
  ExpectInputError([&] { fusion.AddGps(2.15, gps); }, {"before the previous fix's 2.2"});
}

// What a client sends cannot make the fusion's work unbounded: implausible VIO motions are
// refused with the field and the bound named, and the fusion goes on with the next good one.
TEST(PoseFusion, ImplausibleVioIsRefused) {
  PoseFusion fusion(TwoCameraRig(), PoseFusionOptions());
  VioMotion motion;
  motion.timestamp_prev = 0;
  motion.timestamp_curr = 0.033;
  motion.prev_rig_from_curr_rig.translation = Eigen::Vector3d(1e9, 0, 0);
  ExpectInputError([&] { fusion.AddVio(motion); },
                   {"vio.prev_rig_from_curr_rig.translation", "1e+09 m", "100 m/s", "max_vio_speed_mps"});
  motion.prev_rig_from_curr_rig.translation = Eigen::Vector3d(1, 0, 0);
  motion.prev_rig_from_curr_rig.rotation = Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ()));
  ExpectInputError([&] { fusion.AddVio(motion); }, {"vio.prev_rig_from_curr_rig.rotation", "max_vio_turn_rate_deg_s"});
  motion.prev_rig_from_curr_rig.rotation = Eigen::Quaterniond::Identity();
  motion.timestamp_curr = 1000;
  ExpectInputError([&] { fusion.AddVio(motion); }, {"spans 1000 s", "max_vio_interval_s"});
  // A plausible motion after them is fused as usual.
  motion.timestamp_curr = 0.033;
  EXPECT_NEAR(fusion.AddVio(motion).timestamp, 0.033, 1e-12);
  PoseFusionOptions options;
  options.max_vio_speed_mps = 0;
  ExpectInputError([&] { PoseFusion(TwoCameraRig(), options); }, {"max_vio_speed_mps = 0"});
}

// The causal-fusion bound (quoted against the fused ATE in docs/BENCHMARKS.md) against a Kalman
// filter run on its model: a 2D random walk with white VIO noise per step and localizations
// with white errors every k steps. The filter's camera-rate RMSE matches the bound, and an
// estimator that only resets to each localization stays above it.
TEST(FusionBound, IsTheKalmanFilterOfTheModel) {
  std::mt19937_64 rng(test::TestSeed());
  std::normal_distribution<double> normal(0, 1);
  struct Case { double vio, loc; int k; } cases[] = {{0.005, 0.015, 30}, {0.005, 0.015, 1}, {0.005, 0.1, 10}, {0.0005, 0.015, 30}};
  for (const Case& c : cases) {
    const double r = c.loc * c.loc / 2, q = c.vio * c.vio;
    double truth[2] = {0, 0}, estimate[2] = {0, 0}, reset[2] = {0, 0}, variance = r;
    double squared = 0, reset_squared = 0;
    size_t count = 0;
    for (int step = 1; step <= 300000; ++step) {
      // The step's motion less the VIO's measurement of it: the estimate moves by the VIO's
      // motion, so only this difference (white, c.vio per axis) separates the two.
      for (int axis = 0; axis < 2; ++axis) truth[axis] += c.vio * normal(rng);
      variance += q;
      if (step % c.k == 0) {
        const double gain = variance / (variance + r);
        for (int axis = 0; axis < 2; ++axis) {
          const double measured = truth[axis] + std::sqrt(r) * normal(rng);
          estimate[axis] += gain * (measured - estimate[axis]);
          reset[axis] = measured;
        }
        variance *= 1 - gain;
      }
      if (step > 1000) {
        for (int axis = 0; axis < 2; ++axis) {
          squared += (estimate[axis] - truth[axis]) * (estimate[axis] - truth[axis]);
          reset_squared += (reset[axis] - truth[axis]) * (reset[axis] - truth[axis]);
        }
        ++count;
      }
    }
    const double filter = std::sqrt(squared / count), bound = CausalFusionAteBound(c.vio, c.loc, c.k);
    std::printf("vio %.4f loc %.3f k %d: bound %.4f, filter %.4f, reset-only %.4f\n", c.vio, c.loc,
                c.k, bound, filter, std::sqrt(reset_squared / count));
    EXPECT_NEAR(filter / bound, 1.0, 0.04);
    EXPECT_GT(std::sqrt(reset_squared / count), bound);
  }
  EXPECT_THROW(CausalFusionAteBound(0, 0.015, 30), InputError);
  EXPECT_THROW(CausalFusionAteBound(0.005, -1, 30), InputError);
  EXPECT_THROW(CausalFusionAteBound(0.005, 0.015, 0.5), InputError);
  EXPECT_THROW(CausalFusionAteBound(0.005, std::nan(""), 30), InputError);
}

// The calibration summary's NEES and its rotation and translation parts (issue 22): for errors
// drawn from the stated covariance (rotation and translation correlated), the means are 6, 3
// and 3; a covariance whose rotation block is stated 1.5x too small shows in the rotation part
// alone.
TEST(CalibrationSummaryTest, NeesSplitsIntoRotationAndTranslation) {
  std::mt19937_64 rng(test::TestSeed());
  std::normal_distribution<double> normal(0, 1);
  Matrix6d a;
  for (int r = 0; r < 6; ++r)
    for (int c = 0; c < 6; ++c) a(r, c) = normal(rng);
  Matrix6d covariance = 1e-4 * (a * a.transpose() + 0.5 * Matrix6d::Identity());
  const Eigen::LLT<Matrix6d> factor(covariance);
  const Rigid3d estimate(Eigen::Quaterniond(Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 2, 3).normalized())),
                         Eigen::Vector3d(10, -4, 2));
  Matrix6d understated = covariance;
  understated.topLeftCorner<3, 3>() /= 1.5;
  understated.topRightCorner<3, 3>() /= std::sqrt(1.5);
  understated.bottomLeftCorner<3, 3>() /= std::sqrt(1.5);
  std::vector<CalibrationSample> stated, wrong;
  for (int k = 0; k < 4000; ++k) {
    Eigen::Matrix<double, 6, 1> z;
    for (int i = 0; i < 6; ++i) z(i) = normal(rng);
    const Eigen::Matrix<double, 6, 1> e = factor.matrixL() * z;
    // truth = estimate * (Exp(dtheta), dp) (PoseErrorInRig's convention).
    const Rigid3d truth(estimate.rotation * Eigen::Quaterniond(Eigen::AngleAxisd(e.head<3>().norm(), e.head<3>().normalized())),
                        estimate.translation + estimate.rotation * e.tail<3>());
    stated.push_back(SampleCalibration(UncertaintyFromCovariance(covariance, estimate), estimate, truth));
    wrong.push_back(SampleCalibration(UncertaintyFromCovariance(understated, estimate), estimate, truth));
  }
  const CalibrationSummary calibrated = SummarizeCalibration(stated);
  const CalibrationSummary overconfident = SummarizeCalibration(wrong);
  std::printf("4000 draws: NEES %.2f, rotation %.2f, translation %.2f; rotation stated 1.5x too small: "
              "%.2f, %.2f, %.2f\n", calibrated.nees_mean, calibrated.nees_rotation_mean,
              calibrated.nees_translation_mean, overconfident.nees_mean, overconfident.nees_rotation_mean,
              overconfident.nees_translation_mean);
  EXPECT_NEAR(calibrated.nees_mean, 6, 0.3);
  EXPECT_NEAR(calibrated.nees_rotation_mean, 3, 0.2);
  EXPECT_NEAR(calibrated.nees_translation_mean, 3, 0.2);
  EXPECT_NEAR(overconfident.nees_rotation_mean, 4.5, 0.3);
  EXPECT_NEAR(overconfident.nees_translation_mean, 3, 0.2);
  EXPECT_NE(FormatCalibration("x", calibrated).find(" rot "), std::string::npos);
  EXPECT_NE(FormatCalibration("x", calibrated).find(" n_eff "), std::string::npos);
  // Independent draws are worth about as many poses as there are.
  EXPECT_GT(calibrated.effective_horizontal, 3000);
  EXPECT_GT(calibrated.effective_nees, 3000);
}

// The effective sample size: n for independent values, about n / 10 when each value is held
// for 10 samples (a camera-rate pose between localizations), and the bands a calibrated
// estimator's results fall in shrink with it as 1 / sqrt(n).
TEST(CalibrationSummaryTest, EffectiveSampleSizeCountsIndependentPoses) {
  std::mt19937_64 rng(test::TestSeed());
  std::normal_distribution<double> normal(0, 1);
  std::vector<double> independent, held;
  for (int k = 0; k < 2000; ++k) independent.push_back(normal(rng));
  for (int k = 0; k < 200; ++k) {
    const double value = normal(rng);
    for (int j = 0; j < 10; ++j) held.push_back(value);
  }
  const double n_independent = EffectiveSampleSize(independent);
  const double n_held = EffectiveSampleSize(held);
  std::printf("effective sample sizes: independent %.0f of 2000, held x10 %.0f of 2000\n", n_independent, n_held);
  EXPECT_GT(n_independent, 1600);
  EXPECT_GT(n_held, 120);
  EXPECT_LT(n_held, 320);
  EXPECT_EQ(EffectiveSampleSize(std::vector<double>(50, 1.0)), 50);
  EXPECT_EQ(EffectiveSampleSize({}), 0);
  // 101 frames: 68 +- 9 %; 4 x 101: +- 4.5 %.
  EXPECT_NEAR(CalibratedShareHalfWidthPct(101), 9.1, 0.1);
  EXPECT_NEAR(CalibratedShareHalfWidthPct(404), 4.5, 0.1);
  EXPECT_NEAR(CalibratedNeesHalfWidth(48), 0.98, 0.01);
}

}  // namespace
}  // namespace rigloc
