#include "core/features/image_folder.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>

#include "core/util/error.h"
#include "core/util/strings.h"
#include "core/util/timer.h"

namespace rigloc {
namespace fs = std::filesystem;

ImageFolder ListImageFolder(const std::string& folder, const RigCalibration& rig,
                            double sync_tolerance_s) {
  RIGLOC_CHECK_INPUT(fs::is_directory(folder), folder, ": not a folder of camera images");
  RIGLOC_CHECK_INPUT(!rig.cameras.empty(), folder, ": the rig has no cameras");
  RIGLOC_CHECK_INPUT(sync_tolerance_s >= 0 && sync_tolerance_s < 1, "sync tolerance ",
                     sync_tolerance_s, " s is outside [0, 1)");
  // Per camera: timestamp -> file, sorted.
  std::vector<std::map<double, std::string>> cameras(rig.cameras.size());
  for (size_t c = 0; c < rig.cameras.size(); ++c) {
    const fs::path dir = fs::path(folder) / rig.cameras[c].name;
    RIGLOC_CHECK_INPUT(fs::is_directory(dir), dir.string(),
                       ": missing; the folder needs one subfolder per rig camera, named as in the rig");
    for (const fs::directory_entry& entry : fs::directory_iterator(dir)) {
      if (!entry.is_regular_file() || entry.path().filename().string().front() == '.') continue;
      const std::string stem = entry.path().stem().string();
      const double timestamp = ParseDouble(stem, entry.path().string() + ": the file name");
      RIGLOC_CHECK_INPUT(timestamp >= 0, entry.path().string(), ": a negative timestamp");
      const auto [it, inserted] = cameras[c].emplace(timestamp, entry.path().string());
      RIGLOC_CHECK_INPUT(inserted, entry.path().string(), " and ", it->second,
                         ": two images of one camera at one timestamp");
    }
  }
  // The first camera's timestamps, each matched to the nearest image of every other camera.
  ImageFolder result;
  for (const auto& [timestamp, path] : cameras[0]) {
    ImageFrame frame{timestamp, {path}};
    for (size_t c = 1; c < cameras.size() && frame.paths.size() == c; ++c) {
      const auto& images = cameras[c];
      auto it = images.lower_bound(timestamp - sync_tolerance_s);
      if (it != images.end() && std::abs(it->first - timestamp) <= sync_tolerance_s)
        frame.paths.push_back(it->second);
    }
    if (frame.paths.size() == cameras.size()) result.frames.push_back(std::move(frame));
  }
  size_t images = 0;
  for (const auto& camera : cameras) images += camera.size();
  result.unused_images = images - result.frames.size() * cameras.size();
  RIGLOC_CHECK_INPUT(!result.frames.empty(), folder, ": no timestamp has an image in every one of ",
                     "the rig's ", rig.cameras.size(), " cameras");
  return result;
}

RigFrame ExtractRigFrame(const ImageFrame& frame, const RigCalibration& rig,
                         const SiftOptions& options, std::vector<double>* extraction_ms) {
  RIGLOC_CHECK_INPUT(frame.paths.size() == rig.cameras.size(), "frame at ", frame.timestamp, ": ",
                     frame.paths.size(), " images for a rig of ", rig.cameras.size(), " cameras");
  RigFrame out;
  out.timestamp = frame.timestamp;
  for (size_t c = 0; c < frame.paths.size(); ++c) {
    const cv::Mat image = ReadGrayImage(frame.paths[c]);
    const Camera& camera = rig.cameras[c].camera;
    RIGLOC_CHECK_INPUT(image.cols == camera.width && image.rows == camera.height, frame.paths[c],
                       ": ", image.cols, "x", image.rows, " pixels, but camera ", c, " ('",
                       rig.cameras[c].name, "') of the rig is ", camera.width, "x", camera.height);
    const Timer timer;
    out.cameras.push_back(ExtractSift(image, options, frame.paths[c]));
    if (extraction_ms) extraction_ms->push_back(timer.ElapsedMs());
  }
  return out;
}

}  // namespace rigloc
