// Features of one camera image: keypoints in pixels (COLMAP's convention: the centre of the top
// left pixel is (0.5, 0.5)) and their SIFT descriptors, 128 uint8 each.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace rigloc {

constexpr int kDescriptorDim = 128;

struct FeatureSet {
  std::vector<float> keypoints;      // x0, y0, x1, y1, ... (pixels, COLMAP convention)
  std::vector<uint8_t> descriptors;  // row-major, kDescriptorDim bytes per keypoint
  size_t size() const { return keypoints.size() / 2; }
};

}  // namespace rigloc
