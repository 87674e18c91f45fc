// The query format: what a vehicle sends (docs/FORMATS.md). A query traversal is a folder:
//   rig.txt          rig calibration, one camera per line:
//                    INDEX NAME QW QX QY QZ TX TY TZ MODEL WIDTH HEIGHT PARAMS...  (cam_from_rig)
//   frames.bin       rig frames: per camera keypoints (pixels) and 128-D uint8 descriptors
//   groundtruth.txt  TUM lines of world_from_rig at the frame timestamps (synthetic data only)
//   groundtruth_vio.txt  the same at every VIO timestamp (synthetic data only)
//   gps.txt          GPS priors: T X Y Z HEADING_DEG SIGMA_POS_M SIGMA_HEADING_DEG (map frame)
//   vio.txt          VIO motions: T_PREV T_CURR TX TY TZ QW QX QY QZ SIGMA_T_M SIGMA_R_RAD,
//                    the pose prev_rig_from_curr_rig
//   exposure_timing.txt  (optional) the cameras' exposure delay: DELAY_MEAN_S DELAY_SIGMA_S
//                    (ExposureTiming, core/types/frame.h), for every frame
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/geometry/rig.h"
#include "core/types/frame.h"

namespace rigloc {

RigCalibration ReadRigCalibration(const std::string& path);
void WriteRigCalibration(const std::string& path, const RigCalibration& rig);

// frames.bin: "RGLQ", uint32 version (1), uint32 num_cameras, uint64 num_frames, then per frame:
// float64 timestamp, per camera: uint32 n, n*2 float32 keypoints, n*128 uint8 descriptors;
// then uint32 CRC-32 of the frame record.
void WriteRigFrames(const std::string& path, size_t num_cameras,
                    const std::vector<RigFrame>& frames);
std::vector<RigFrame> ReadRigFrames(const std::string& path, size_t expected_num_cameras);

std::vector<GpsPrior> ReadGpsPriors(const std::string& path);
void WriteGpsPriors(const std::string& path, const std::vector<GpsPrior>& priors);
std::vector<VioMotion> ReadVioMotions(const std::string& path);
void WriteVioMotions(const std::string& path, const std::vector<VioMotion>& motions);

// Checks a frame against its rig: one feature set per camera, finite keypoints, sizes agree.
void CheckRigFrame(const RigFrame& frame, const RigCalibration& rig, const std::string& what);

struct QueryTraversal {
  RigCalibration rig;
  std::vector<RigFrame> frames;
  std::vector<GpsPrior> gps;
  std::vector<VioMotion> vio;
};
// Reads rig.txt and frames.bin (required) and gps.txt, vio.txt, exposure_timing.txt (if
// present). With a stated exposure delay and VIO, each frame's twist is the VIO's at its
// timestamp plus the mean delay (VioTwistAt, core/io/vio_twist.h; as a vehicle's odometry
// would tell it).
QueryTraversal ReadQueryTraversal(const std::string& folder);

ExposureTiming ReadExposureTiming(const std::string& path);
void WriteExposureTiming(const std::string& path, const ExposureTiming& timing);

}  // namespace rigloc
