// A rig frame prepared for 2D-3D matching: per camera, each feature's ray in the camera frame
// (through the camera model), its descriptor as floats and its visual word.
#pragma once

#include <vector>

#include "core/geometry/rig.h"
#include "core/io/query_format.h"
#include "core/map/map.h"

namespace rigloc {

struct PreparedCamera {
  std::vector<Eigen::Vector3d> rays_in_cam;
  RowMatrixXf descriptors;  // n x 128
  std::vector<int> words;
  size_t size() const { return rays_in_cam.size(); }
};

struct PreparedFrame {
  std::vector<PreparedCamera> cameras;
  double time_rays_ms = 0;
  double time_words_ms = 0;
  size_t num_features() const {
    size_t n = 0;
    for (const auto& camera : cameras) n += camera.size();
    return n;
  }
};

// `frame` must have passed CheckRigFrame against `rig`. Word assignment, the costliest part,
// runs on up to `word_threads` (>= 1) threads, the calling one and the shared pool's
// (PooledParallelFor), in chunks of the frame's features across camera boundaries; the words do
// not depend on it.
PreparedFrame PrepareFrame(const Map& map, const RigCalibration& rig, const RigFrame& frame,
                           int word_threads = 1);

}  // namespace rigloc
