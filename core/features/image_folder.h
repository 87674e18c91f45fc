// A recorded rig as a folder of timestamped camera images, the input of `rigloc-client session
// --images DIR` (docs/FORMATS.md, "Image folders"): one subfolder per rig camera, named as the
// camera in the rig file, each holding images named by their timestamp in seconds
// (DIR/front/1700000000.250.jpg). Images of all cameras with the same timestamp (within
// `sync_tolerance_s`) form a rig frame; images of a timestamp missing in some camera are skipped
// and counted.
#pragma once

#include <string>
#include <vector>

#include "core/features/sift.h"
#include "core/geometry/rig.h"
#include "core/types/frame.h"

namespace rigloc {

struct ImageFrame {
  double timestamp = 0;
  std::vector<std::string> paths;  // one per rig camera, in the rig's order
};

struct ImageFolder {
  std::vector<ImageFrame> frames;  // by timestamp
  size_t unused_images = 0;        // images in no complete frame (skipped)
};

// Lists the folder's frames. Throws InputError naming the folder or the file: a camera
// subfolder missing, a file whose name is not a timestamp, two images of one camera at one
// timestamp, no complete frame.
ImageFolder ListImageFolder(const std::string& folder, const RigCalibration& rig,
                            double sync_tolerance_s = 1e-3);

// SIFT of every camera's image, as rigloc-client localize --images does; throws InputError
// naming the file whose size is not its camera's. `extraction_ms` (if set) gets the time per image.
RigFrame ExtractRigFrame(const ImageFrame& frame, const RigCalibration& rig,
                         const SiftOptions& options, std::vector<double>* extraction_ms = nullptr);

}  // namespace rigloc
