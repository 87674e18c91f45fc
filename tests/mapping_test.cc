// The known poses' agreement with a bundle adjustment (core/mapping/pose_agreement.h), on
// constructed models: the adjustment's own gauge (a similarity) is removed, the residuals are
// recovered, and models that cannot be compared are refused with a clear error.
#include <gtest/gtest.h>

#include <random>

#include "core/mapping/pose_agreement.h"
#include "core/util/error.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {

ColmapModel Cameras(size_t n, std::mt19937_64* rng) {
  std::uniform_real_distribution<double> u(-1, 1);
  ColmapModel model;
  for (size_t k = 0; k < n; ++k) {
    ColmapImage image;
    image.image_id = static_cast<uint32_t>(k + 1);
    image.name = "img" + std::to_string(k) + ".jpg";
    const Eigen::Quaterniond rotation = Eigen::Quaterniond(Eigen::AngleAxisd(0.3 * u(*rng), Eigen::Vector3d::UnitY()));
    const Eigen::Vector3d centre(2.0 * k, 0.5 * u(*rng), 0.3 * u(*rng));
    image.cam_from_world = Rigid3d(rotation, Eigen::Vector3d::Zero());
    image.cam_from_world.translation = -(rotation * centre);
    model.images[image.image_id] = image;
  }
  return model;
}

// world_from_adjusted applied to every pose, and optional noise on the centres and rotations.
ColmapModel Adjusted(const ColmapModel& known, const Eigen::Quaterniond& q, double scale,
                     const Eigen::Vector3d& shift, double position_noise, double rotation_noise,
                     std::mt19937_64* rng) {
  std::normal_distribution<double> n(0, 1);
  ColmapModel out = known;
  for (auto& [id, image] : out.images) {
    const Rigid3d world_from_cam = image.cam_from_world.Inverse();
    // adjusted = world_from_adjusted^-1: centre c' = q^-1 (c - shift) / scale, rotation q^-1 R.
    const Eigen::Vector3d centre = world_from_cam.translation +
                                   position_noise * Eigen::Vector3d(n(*rng), n(*rng), n(*rng));
    const Eigen::Vector3d turn = rotation_noise * Eigen::Vector3d(n(*rng), n(*rng), n(*rng));
    const Eigen::Quaterniond rotation =
        q.conjugate() * world_from_cam.rotation * Eigen::Quaterniond(Eigen::AngleAxisd(turn.norm(), turn.normalized()));
    const Rigid3d moved(rotation, q.conjugate() * (centre - shift) / scale);
    image.cam_from_world = moved.Inverse();
  }
  return out;
}

TEST(PoseAgreementTest, RemovesTheGaugeAndRecoversTheResiduals) {
  std::mt19937_64 rng(test::TestSeed());
  const ColmapModel known = Cameras(40, &rng);
  const Eigen::Quaterniond q(Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, 2, 3).normalized()));
  // The same poses in another frame and scale: no residual, the scale found.
  const PoseAgreement exact = ComparePoses(known, Adjusted(known, q, 2.5, {4, -1, 7}, 0, 0, &rng), "exact");
  EXPECT_EQ(exact.images, 40u);
  EXPECT_NEAR(exact.scale, 2.5, 1e-9);
  EXPECT_LT(exact.sigma_position_m, 1e-9);
  EXPECT_LT(exact.sigma_rotation_rad, 1e-9);
  // Known residuals: 3 mm and 0.05 deg per axis.
  const PoseAgreement noisy =
      ComparePoses(known, Adjusted(known, q, 2.5, {4, -1, 7}, 0.003, 0.05 * M_PI / 180, &rng), "noisy");
  EXPECT_NEAR(noisy.sigma_position_m, 0.003, 0.0008);
  EXPECT_NEAR(noisy.sigma_rotation_rad, 0.05 * M_PI / 180, 0.015 * M_PI / 180);
  EXPECT_GT(noisy.max_position_m, noisy.median_position_m);
  // A rotation every camera shares (what a principal point error makes) is not a residual.
  ColmapModel turned = known;
  const Eigen::Quaterniond common(Eigen::AngleAxisd(0.01, Eigen::Vector3d::UnitX()));
  for (auto& [id, image] : turned.images) image.cam_from_world = Rigid3d(common, Eigen::Vector3d::Zero()) * image.cam_from_world;
  EXPECT_LT(ComparePoses(known, turned, "turned").sigma_rotation_rad, 1e-9);
}

TEST(PoseAgreementTest, RefusesModelsThatCannotBeCompared) {
  std::mt19937_64 rng(test::TestSeed());
  const ColmapModel known = Cameras(5, &rng);
  ColmapModel renamed = known;
  for (auto& [id, image] : renamed.images) image.name = "other_" + image.name;
  try {
    ComparePoses(known, renamed, "renamed");
    FAIL() << "no shared image accepted";
  } catch (const InputError& error) {
    EXPECT_NE(std::string(error.what()).find("renamed: 0 images in both models"), std::string::npos) << error.what();
  }
  ColmapModel line = known;  // every centre on the x axis
  for (auto& [id, image] : line.images) {
    const Eigen::Vector3d centre(3.0 * id, 0, 0);
    image.cam_from_world.translation = -(image.cam_from_world.rotation * centre);
  }
  try {
    ComparePoses(line, line, "line");
    FAIL() << "collinear centres accepted";
  } catch (const InputError& error) {
    EXPECT_NE(std::string(error.what()).find("lie on a line"), std::string::npos) << error.what();
  }
}

}  // namespace
}  // namespace rigloc
