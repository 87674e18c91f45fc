// The API conversion layer (proto/convert.h): covariances round-trip and malformed ones are named.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "proto/convert.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {

Matrix6d SomeCovariance() {
  Matrix6d a = Matrix6d::Identity();
  for (int r = 0; r < 6; ++r)
    for (int c = 0; c < 6; ++c) a(r, c) += 0.01 * (r + 1) * (c + 2);
  return a * a.transpose() * 1e-3;  // symmetric positive definite
}

TEST(ApiConvertTest, CovarianceRoundTripsWithItsAccuracies) {
  const Rigid3d world_from_rig(Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ())),
                               Eigen::Vector3d(10, -4, 2));
  const PoseUncertainty uncertainty = UncertaintyFromCovariance(SomeCovariance(), world_from_rig);
  v1::FusedPose pose;
  ToProto(uncertainty, pose.mutable_covariance(), pose.mutable_accuracy());
  ASSERT_EQ(pose.covariance_size(), 36);
  EXPECT_DOUBLE_EQ(pose.accuracy().horizontal_m(), uncertainty.horizontal_m);
  EXPECT_NEAR(pose.accuracy().heading_deg(), uncertainty.heading_rad * 180 / M_PI, 1e-12);
  const PoseUncertainty back = UncertaintyFromProto(pose.covariance(), world_from_rig, "pose.covariance");
  ASSERT_TRUE(back.valid);
  EXPECT_LT((back.covariance - uncertainty.covariance).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_DOUBLE_EQ(back.horizontal_m, uncertainty.horizontal_m);
}

TEST(ApiConvertTest, NoCovarianceIsNoneAndMalformedOnesAreNamed) {
  v1::FusedPose pose;
  EXPECT_FALSE(CovarianceFromProto(pose.covariance(), "fused.covariance").has_value());
  EXPECT_FALSE(UncertaintyFromProto(pose.covariance(), Rigid3d(), "fused.covariance").valid);

  for (int k = 0; k < 35; ++k) pose.add_covariance(0);
  test::ExpectInputError([&] { CovarianceFromProto(pose.covariance(), "fused.covariance"); },
                         {"fused.covariance", "35 values, expected 36"});
  pose.clear_covariance();
  const Matrix6d covariance = SomeCovariance();
  for (int k = 0; k < 36; ++k) pose.add_covariance(covariance(k / 6, k % 6));
  pose.set_covariance(7, std::numeric_limits<double>::quiet_NaN());
  test::ExpectInputError([&] { CovarianceFromProto(pose.covariance(), "fused.covariance"); },
                         {"fused.covariance[7] is not finite"});
  pose.set_covariance(7, covariance(1, 1) + 1);  // (1, 1): still symmetric
  pose.set_covariance(1, covariance(0, 1) + 1);  // (0, 1) without (1, 0)
  test::ExpectInputError([&] { CovarianceFromProto(pose.covariance(), "loc.covariance"); },
                         {"loc.covariance is not symmetric"});
}

}  // namespace
}  // namespace rigloc
