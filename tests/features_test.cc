// SIFT with OpenCV in the map's conventions (core/features/sift.h).
#include <gtest/gtest.h>

#include <random>

#include <opencv2/imgproc.hpp>

#include "core/features/sift.h"
#include "core/util/error.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {

cv::Mat Blobs(int width, int height) {
  cv::Mat image(height, width, CV_8UC1, cv::Scalar(90));
  std::mt19937 rng(3);
  std::uniform_int_distribution<int> x(0, width - 1), y(0, height - 1), r(3, 12), v(0, 255);
  for (int i = 0; i < 400; ++i) cv::circle(image, {x(rng), y(rng)}, r(rng), cv::Scalar(v(rng)), -1);
  cv::GaussianBlur(image, image, cv::Size(5, 5), 1.0);
  return image;
}

TEST(SiftTest, FeaturesInTheMapsConventions) {
  const cv::Mat image = Blobs(640, 480);
  const FeatureSet set = ExtractSift(image, SiftOptions(), "blobs");
  ASSERT_GT(set.size(), 100u);
  ASSERT_EQ(set.descriptors.size(), set.size() * kDescriptorDim);
  for (size_t i = 0; i < set.size(); ++i) {
    // Inside the image in COLMAP's convention: (0, 0) is the top-left corner, not a centre.
    EXPECT_GT(set.keypoints[2 * i], 0.0f);
    EXPECT_LT(set.keypoints[2 * i], 640.0f);
    // L1-root descriptors stored as min(255, 512 v): the squares of v sum to ~1.
    double sum = 0;
    for (int k = 0; k < kDescriptorDim; ++k) {
      const double v = set.descriptors[i * kDescriptorDim + k] / 512.0;
      sum += v * v;
    }
    EXPECT_NEAR(sum, 1.0, 0.1) << i;
  }
  // A larger image is downscaled for the detector and its keypoints scaled back.
  SiftOptions small;
  small.max_image_size = 320;
  const FeatureSet scaled = ExtractSift(image, small, "blobs");
  ASSERT_GT(scaled.size(), 10u);
  float max_x = 0;
  for (size_t i = 0; i < scaled.size(); ++i) max_x = std::max(max_x, scaled.keypoints[2 * i]);
  EXPECT_GT(max_x, 400.0f);  // in the 640-pixel image's coordinates
  EXPECT_LT(max_x, 640.0f);
}

TEST(SiftTest, BadInputIsNamed) {
  test::ExpectInputError([] { ExtractSift(cv::Mat(), SiftOptions(), "cam0"); }, {"cam0", "empty"});
  test::ExpectInputError([] { ExtractSift(cv::Mat(10, 10, CV_32FC1), SiftOptions(), "cam0"); },
                         {"cam0", "8-bit"});
  SiftOptions options;
  options.max_features = 0;
  test::ExpectInputError([&] { ExtractSift(Blobs(64, 64), options, "cam0"); }, {"max_features = 0"});
  test::ExpectInputError([] { ReadGrayImage("/nonexistent/x.jpg"); }, {"x.jpg", "cannot read"});
}

}  // namespace
}  // namespace rigloc
