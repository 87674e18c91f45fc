#include "core/features/sift.h"

#include <algorithm>
#include <cmath>
#include <filesystem>

#include <opencv2/features2d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "core/util/error.h"

namespace rigloc {

bool SiftOptions::IsValid(std::string* error) const {
  if (max_features < 1) {
    *error = "max_features = " + std::to_string(max_features) + ". Violated constraint: >= 1";
    return false;
  }
  if (max_image_size < 16) {
    *error = "max_image_size = " + std::to_string(max_image_size) + ". Violated constraint: >= 16";
    return false;
  }
  if (!(contrast_threshold > 0 && edge_threshold > 0)) {
    *error = "contrast_threshold and edge_threshold must be > 0";
    return false;
  }
  return true;
}

cv::Mat ReadGrayImage(const std::string& path) {
  // Checked first: OpenCV would also print a warning of its own for a missing file.
  RIGLOC_CHECK_INPUT(std::filesystem::is_regular_file(path), path, ": cannot read the image (no such file)");
  cv::Mat image = cv::imread(path, cv::IMREAD_GRAYSCALE);
  RIGLOC_CHECK_INPUT(!image.empty(), path, ": cannot read the image (missing, or not an image "
                                           "format OpenCV reads)");
  return image;
}

FeatureSet ExtractSift(const cv::Mat& image, const SiftOptions& options, const std::string& what) {
  std::string error;
  RIGLOC_CHECK_INPUT(options.IsValid(&error), "SIFT options: ", error);
  RIGLOC_CHECK_INPUT(!image.empty(), what, ": empty image");
  RIGLOC_CHECK_INPUT(image.depth() == CV_8U && (image.channels() == 1 || image.channels() == 3),
                     what, ": expected an 8-bit gray or colour image");
  cv::Mat gray;
  if (image.channels() == 3) cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
  else gray = image;
  // Downscale as COLMAP does, and scale the keypoints back.
  double scale = 1;
  const int longest = std::max(gray.cols, gray.rows);
  if (longest > options.max_image_size) {
    scale = static_cast<double>(longest) / options.max_image_size;
    cv::Mat resized;
    cv::resize(gray, resized,
               cv::Size(static_cast<int>(std::lround(gray.cols / scale)),
                        static_cast<int>(std::lround(gray.rows / scale))),
               0, 0, cv::INTER_AREA);
    gray = resized;
  }
  const double scale_x = static_cast<double>(image.cols) / gray.cols;
  const double scale_y = static_cast<double>(image.rows) / gray.rows;
  cv::Ptr<cv::SIFT> sift = cv::SIFT::create(options.max_features, 3, options.contrast_threshold,
                                            options.edge_threshold, 1.6);
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat descriptors;
  sift->detectAndCompute(gray, cv::noArray(), keypoints, descriptors);
  FeatureSet set;
  set.keypoints.reserve(2 * keypoints.size());
  set.descriptors.reserve(kDescriptorDim * keypoints.size());
  for (size_t i = 0; i < keypoints.size(); ++i) {
    // COLMAP's convention: the pixel centre at +0.5.
    set.keypoints.push_back(static_cast<float>((keypoints[i].pt.x + 0.5) * scale_x));
    set.keypoints.push_back(static_cast<float>((keypoints[i].pt.y + 0.5) * scale_y));
    const float* d = descriptors.ptr<float>(static_cast<int>(i));
    double l1 = 0;
    for (int k = 0; k < kDescriptorDim; ++k) l1 += std::abs(d[k]);
    for (int k = 0; k < kDescriptorDim; ++k) {
      const double root = l1 > 0 ? std::sqrt(std::abs(d[k]) / l1) : 0;
      set.descriptors.push_back(static_cast<uint8_t>(std::min(255.0, std::round(512 * root))));
    }
  }
  return set;
}

}  // namespace rigloc
