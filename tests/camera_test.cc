#include <gtest/gtest.h>

#include <random>

#include "core/geometry/camera.h"
#include "core/util/error.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {

Camera MakeCamera(CameraModelId model) {
  Camera camera;
  camera.model = model;
  camera.width = 640;
  camera.height = 480;
  switch (model) {
    case CameraModelId::kSimplePinhole:
      camera.params = {400, 320, 240};
      break;
    case CameraModelId::kPinhole:
      camera.params = {400, 410, 320, 240};
      break;
    case CameraModelId::kSimpleRadial:
      camera.params = {400, 320, 240, -0.08};
      break;
    case CameraModelId::kRadial:
      camera.params = {400, 320, 240, -0.08, 0.01};
      break;
    case CameraModelId::kOpenCV:
      camera.params = {400, 410, 320, 240, -0.1, 0.02, 0.001, -0.0005};
      break;
    case CameraModelId::kOpenCVFisheye:
      camera.params = {200, 200, 320, 240, 0.02, -0.005, 0.001, 0};
      break;
  }
  return camera;
}

class CameraModelTest : public ::testing::TestWithParam<CameraModelId> {};

TEST_P(CameraModelTest, PixelRayPixelRoundTrip) {
  const Camera camera = MakeCamera(GetParam());
  camera.Check("test camera");
  std::mt19937_64 rng(test::TestSeed());
  std::uniform_real_distribution<double> u(0, 1);
  for (int i = 0; i < 500; ++i) {
    const Eigen::Vector2d pixel(u(rng) * camera.width, u(rng) * camera.height);
    const Eigen::Vector3d ray = camera.CamFromImg(pixel);
    EXPECT_NEAR(ray.norm(), 1.0, 1e-12);
    const auto back = camera.ImgFromCam(3.7 * ray);
    ASSERT_TRUE(back.has_value()) << "pixel " << pixel.transpose();
    EXPECT_NEAR((*back - pixel).norm(), 0.0, 1e-6) << "pixel " << pixel.transpose();
  }
}

TEST_P(CameraModelTest, RayPixelRayRoundTrip) {
  const Camera camera = MakeCamera(GetParam());
  std::mt19937_64 rng(test::TestSeed());
  std::normal_distribution<double> n(0, 0.3);
  int checked = 0;
  for (int i = 0; i < 500; ++i) {
    const Eigen::Vector3d ray = Eigen::Vector3d(n(rng), n(rng), 1).normalized();
    const auto pixel = camera.ImgFromCam(ray);
    ASSERT_TRUE(pixel.has_value());
    if (!camera.IsInImage(*pixel)) continue;
    EXPECT_NEAR((camera.CamFromImg(*pixel) - ray).norm(), 0.0, 1e-8);
    ++checked;
  }
  EXPECT_GT(checked, 100);
}

INSTANTIATE_TEST_SUITE_P(AllModels, CameraModelTest,
                         ::testing::Values(CameraModelId::kSimplePinhole, CameraModelId::kPinhole,
                                           CameraModelId::kSimpleRadial, CameraModelId::kRadial,
                                           CameraModelId::kOpenCV,
                                           CameraModelId::kOpenCVFisheye),
                         [](const auto& info) { return CameraModelName(info.param); });

TEST(CameraTest, PinholeRejectsPointsBehind) {
  const Camera camera = MakeCamera(CameraModelId::kPinhole);
  EXPECT_FALSE(camera.ImgFromCam({0.1, 0.2, -1}).has_value());
  EXPECT_FALSE(camera.ImgFromCam({0.1, 0.2, 0}).has_value());
}

TEST(CameraTest, FisheyeImagesRaysBeyondNinetyDegrees) {
  Camera camera = MakeCamera(CameraModelId::kOpenCVFisheye);
  camera.width = 1400;  // wide enough to hold a 110-degree ray
  camera.height = 1400;
  camera.params[2] = camera.params[3] = 700;
  for (double degrees : {91.0, 100.0, 110.0}) {
    const double theta = degrees * M_PI / 180;
    const Eigen::Vector3d ray(std::sin(theta) * std::cos(0.3), std::sin(theta) * std::sin(0.3),
                              std::cos(theta));
    ASSERT_LT(ray.z(), 0);
    const auto pixel = camera.ImgFromCam(ray);
    ASSERT_TRUE(pixel.has_value()) << degrees;
    // theta_d grows beyond pi/2, so the pixel is farther out than the 90-degree circle.
    const double radius = (*pixel - Eigen::Vector2d(700, 700)).norm();
    EXPECT_GT(radius, 200 * M_PI / 2);
    EXPECT_NEAR((camera.CamFromImg(*pixel) - ray).norm(), 0, 1e-8) << degrees;
  }
  EXPECT_GT(camera.MaxRayAngle(), M_PI / 2);
}

TEST(CameraTest, CheckNamesTheProblem) {
  Camera camera = MakeCamera(CameraModelId::kPinhole);
  camera.params.pop_back();
  try {
    camera.Check("cam0");
    FAIL() << "expected InputError";
  } catch (const InputError& error) {
    EXPECT_NE(std::string(error.what()).find("cam0: model PINHOLE takes 4 parameters, got 3"),
              std::string::npos)
        << error.what();
  }
  camera = MakeCamera(CameraModelId::kPinhole);
  camera.params[0] = -1;
  EXPECT_THROW(camera.Check("cam0"), InputError);
  camera = MakeCamera(CameraModelId::kPinhole);
  camera.width = 0;
  EXPECT_THROW(camera.Check("cam0"), InputError);
  camera = MakeCamera(CameraModelId::kPinhole);
  camera.params[2] = std::nan("");
  EXPECT_THROW(camera.Check("cam0"), InputError);
  EXPECT_THROW(CameraModelFromName("FOV"), InputError);
  // A focal length of 1e308 px made every angular threshold vanish (a second of RANSAC).
  camera = MakeCamera(CameraModelId::kPinhole);
  camera.params[0] = 1e308;
  try {
    camera.Check("cam0");
    FAIL() << "expected InputError";
  } catch (const InputError& error) {
    EXPECT_NE(std::string(error.what()).find("is implausible"), std::string::npos) << error.what();
  }
  camera.params[0] = 1e-6;
  EXPECT_THROW(camera.Check("cam0"), InputError);
}

}  // namespace
}  // namespace rigloc
