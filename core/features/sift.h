// SIFT features of a camera image with OpenCV (a vehicle's side of the service: it sends
// features, not images), made to look like the map's, which come from COLMAP 3.8's extractor:
// the same detector thresholds (COLMAP's peak threshold 0.02 / 3 octave layers is OpenCV's
// contrastThreshold 0.02), at most 8192 features, images larger than 1600 px downscaled (the
// keypoints scaled back), keypoints in COLMAP's pixel convention (the top-left pixel's centre
// at (0.5, 0.5); OpenCV's is at (0, 0)), and descriptors L1-root normalized and stored as
// bytes as COLMAP stores them (min(255, round(512 x value))).
#pragma once

#include <string>

#include <opencv2/core.hpp>

#include "core/io/colmap_database.h"

namespace rigloc {

struct SiftOptions {
  int max_features = 8192;     // COLMAP's SiftExtraction.max_num_features
  int max_image_size = 1600;   // rigloc's ColmapCliOptions (COLMAP's SiftExtraction.max_image_size)
  double contrast_threshold = 0.02;
  double edge_threshold = 10;

  bool IsValid(std::string* error) const;
};

// `image`: 8-bit, 1 or 3 channels. Throws InputError naming `what` for an empty image or an
// unsupported type.
FeatureSet ExtractSift(const cv::Mat& image, const SiftOptions& options, const std::string& what);

// Reads an image file (any format OpenCV reads) as grayscale; throws InputError naming the file
// if it cannot be read.
cv::Mat ReadGrayImage(const std::string& path);

}  // namespace rigloc
