#include "core/matching/prepared_frame.h"

#include <algorithm>

#include "core/util/parallel.h"
#include "core/util/timer.h"
#include "core/types/features.h"

namespace rigloc {

PreparedFrame PrepareFrame(const Map& map, const RigCalibration& rig, const RigFrame& frame,
                           int word_threads) {
  PreparedFrame prepared;
  prepared.cameras.resize(frame.cameras.size());
  Timer timer;
  for (size_t c = 0; c < frame.cameras.size(); ++c) {
    const FeatureSet& features = frame.cameras[c];
    PreparedCamera& camera = prepared.cameras[c];
    const size_t n = features.size();
    camera.rays_in_cam.resize(n);
    for (size_t i = 0; i < n; ++i)
      camera.rays_in_cam[i] = rig.cameras[c].camera.CamFromImg(
          Eigen::Vector2d(features.keypoints[2 * i], features.keypoints[2 * i + 1]));
    camera.descriptors.resize(n, kDescriptorDim);
    for (size_t i = 0; i < n; ++i)
      for (int k = 0; k < kDescriptorDim; ++k) camera.descriptors(i, k) = features.descriptors[i * kDescriptorDim + k];
  }
  prepared.time_rays_ms = timer.ElapsedMs();
  timer.Restart();
  // Features numbered across cameras; a thread's range may span several cameras.
  std::vector<size_t> first(prepared.cameras.size() + 1, 0);
  for (size_t c = 0; c < prepared.cameras.size(); ++c) {
    prepared.cameras[c].words.resize(prepared.cameras[c].size());
    first[c + 1] = first[c] + prepared.cameras[c].size();
  }
  // Chunks of at least a few hundred descriptors (a hand-off costs more than a few), four per
  // thread so the caller can take over the shares of a pool thread that is slow to wake up.
  constexpr size_t kMinChunk = 256;
  const size_t chunks = std::min<size_t>(first.back() / kMinChunk, 4 * std::max(1, word_threads));
  PooledParallelFor(first.back(), word_threads, chunks, [&](size_t begin, size_t end) {
    for (size_t c = 0; c < prepared.cameras.size(); ++c) {
      const size_t from = std::max(begin, first[c]), to = std::min(end, first[c + 1]);
      if (from >= to) continue;
      PreparedCamera& camera = prepared.cameras[c];
      map.vocabulary.Assign(camera.descriptors.row(from - first[c]).data(), to - from,
                            camera.words.data() + (from - first[c]));
    }
  });
  prepared.time_words_ms = timer.ElapsedMs();
  return prepared;
}

}  // namespace rigloc
