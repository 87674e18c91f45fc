// SIFT with OpenCV in the map's conventions (core/features/sift.h).
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <random>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/features/image_folder.h"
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


RigCalibration TwoCameraRig(int width, int height) {
  RigCalibration rig;
  for (const char* name : {"front", "rear"}) {
    RigCamera camera;
    camera.name = name;
    camera.camera.model = CameraModelId::kPinhole;
    camera.camera.width = width;
    camera.camera.height = height;
    camera.camera.params = {300, 300, width / 2.0, height / 2.0};
    rig.cameras.push_back(camera);
  }
  return rig;
}

TEST(ImageFolderTest, FramesFromTimestampedImagesOfEveryCamera) {
  namespace fs = std::filesystem;
  const std::string dir = test::MakeTempDir("images");
  const RigCalibration rig = TwoCameraRig(320, 240);
  const cv::Mat image = Blobs(320, 240);
  fs::create_directories(dir + "/front");
  fs::create_directories(dir + "/rear");
  for (const char* name : {"10.000", "10.100", "10.200", "10.300"}) cv::imwrite(dir + "/front/" + name + ".png", image);
  // The rear camera's clock is 0.4 ms off; 10.300 has no rear image, 10.500 no front one.
  for (const char* name : {"10.0004", "10.1004", "10.2004", "10.500"}) cv::imwrite(dir + "/rear/" + name + ".png", image);
  const ImageFolder folder = ListImageFolder(dir, rig);
  ASSERT_EQ(folder.frames.size(), 3u);
  EXPECT_EQ(folder.unused_images, 2u);
  EXPECT_DOUBLE_EQ(folder.frames[1].timestamp, 10.1);
  EXPECT_EQ(folder.frames[1].paths[1], dir + "/rear/10.1004.png");
  std::vector<double> times;
  const RigFrame frame = ExtractRigFrame(folder.frames[0], rig, SiftOptions(), &times);
  EXPECT_EQ(frame.cameras.size(), 2u);
  EXPECT_GT(frame.cameras[0].size(), 50u);
  EXPECT_EQ(frame.cameras[0].size(), frame.cameras[1].size());  // the same image
  EXPECT_EQ(times.size(), 2u);
  // Without the tolerance no timestamp is in both cameras.
  test::ExpectInputError([&] { ListImageFolder(dir, rig, 0); }, {"no timestamp has an image in every one"});
}

TEST(ImageFolderTest, BadFoldersAreNamed) {
  namespace fs = std::filesystem;
  const std::string dir = test::MakeTempDir("images");
  const RigCalibration rig = TwoCameraRig(320, 240);
  test::ExpectInputError([&] { ListImageFolder(dir + "/none", rig); }, {"/none", "not a folder"});
  fs::create_directories(dir + "/front");
  test::ExpectInputError([&] { ListImageFolder(dir, rig); }, {"/rear", "one subfolder per rig camera"});
  fs::create_directories(dir + "/rear");
  test::ExpectInputError([&] { ListImageFolder(dir, rig); }, {"no timestamp has an image in every one"});
  cv::imwrite(dir + "/front/1.0.png", Blobs(320, 240));
  cv::imwrite(dir + "/rear/1.png", Blobs(200, 100));  // the wrong size
  const ImageFolder folder = ListImageFolder(dir, rig);
  ASSERT_EQ(folder.frames.size(), 1u);
  test::ExpectInputError([&] { ExtractRigFrame(folder.frames[0], rig, SiftOptions()); },
                         {"/rear/1.png", "200x100 pixels", "camera 1 ('rear')", "320x240"});
  cv::imwrite(dir + "/rear/1.000.png", Blobs(320, 240));
  test::ExpectInputError([&] { ListImageFolder(dir, rig); }, {"two images of one camera at one timestamp"});
  fs::remove(dir + "/rear/1.000.png");
  std::ofstream(dir + "/front/notes.txt") << "x";
  test::ExpectInputError([&] { ListImageFolder(dir, rig); }, {"/front/notes.txt", "the file name", "not a number"});
  fs::remove(dir + "/front/notes.txt");
  std::ofstream(dir + "/front/2.png") << "not an image";
  std::ofstream(dir + "/rear/2.png") << "not an image";
  const ImageFolder broken = ListImageFolder(dir, rig);
  ASSERT_EQ(broken.frames.size(), 2u);
  test::ExpectInputError([&] { ExtractRigFrame(broken.frames[1], rig, SiftOptions()); }, {"/front/2.png"});
}

}  // namespace
}  // namespace rigloc
