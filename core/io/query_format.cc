#include "core/io/query_format.h"

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "core/io/binary_io.h"
#include "core/io/vio_twist.h"
#include "core/util/crc32.h"
#include "core/util/strings.h"

namespace rigloc {
namespace fs = std::filesystem;
namespace {

constexpr char kFramesMagic[4] = {'R', 'G', 'L', 'Q'};
constexpr uint32_t kFramesVersion = 1;
// A generous bound that still rejects absurd counts in corrupted files.
constexpr uint32_t kMaxFeaturesPerCamera = 1u << 20;

std::vector<std::vector<std::string>> ReadDataLines(const std::string& path,
                                                    std::vector<int>* line_numbers) {
  std::ifstream file(path);
  RIGLOC_CHECK_INPUT(file.good(), path, ": cannot open");
  std::vector<std::vector<std::string>> lines;
  std::string line;
  int number = 0;
  while (std::getline(file, line)) {
    ++number;
    if (IsCommentOrEmpty(line)) continue;
    lines.push_back(SplitWhitespace(line));
    line_numbers->push_back(number);
  }
  return lines;
}

std::string Fixed(double value, int precision = 9) {
  char buffer[64];
  std::snprintf(buffer, sizeof(buffer), "%.*f", precision, value);
  return buffer;
}

}  // namespace

RigCalibration ReadRigCalibration(const std::string& path) {
  std::vector<int> numbers;
  const auto lines = ReadDataLines(path, &numbers);
  RigCalibration rig;
  for (size_t i = 0; i < lines.size(); ++i) {
    const std::string where = path + ":" + std::to_string(numbers[i]);
    const auto& t = lines[i];
    RIGLOC_CHECK_INPUT(t.size() >= 12, where,
                       ": expected INDEX NAME QW QX QY QZ TX TY TZ MODEL WIDTH HEIGHT PARAMS...");
    RIGLOC_CHECK_INPUT(ParseInt(t[0], where + " INDEX") == static_cast<long long>(i), where,
                       ": camera INDEX must be ", i, " (cameras are listed in order from 0)");
    RigCamera camera;
    camera.name = t[1];
    const Eigen::Quaterniond rotation(ParseDouble(t[2], where + " QW"),
                                      ParseDouble(t[3], where + " QX"),
                                      ParseDouble(t[4], where + " QY"),
                                      ParseDouble(t[5], where + " QZ"));
    RIGLOC_CHECK_INPUT(rotation.norm() > 1e-9, where, ": quaternion has zero norm");
    camera.cam_from_rig =
        Rigid3d(rotation, Eigen::Vector3d(ParseDouble(t[6], where + " TX"),
                                          ParseDouble(t[7], where + " TY"),
                                          ParseDouble(t[8], where + " TZ")));
    camera.camera.model = CameraModelFromName(t[9]);
    camera.camera.width = static_cast<int>(ParseInt(t[10], where + " WIDTH"));
    camera.camera.height = static_cast<int>(ParseInt(t[11], where + " HEIGHT"));
    for (size_t k = 12; k < t.size(); ++k)
      camera.camera.params.push_back(ParseDouble(t[k], where + " PARAMS"));
    rig.cameras.push_back(std::move(camera));
  }
  rig.Check(path);
  return rig;
}

void WriteRigCalibration(const std::string& path, const RigCalibration& rig) {
  std::ostringstream out;
  out << "# rigloc rig calibration v1, one camera per line (cam_from_rig, COLMAP camera model):\n"
      << "# INDEX NAME QW QX QY QZ TX TY TZ MODEL WIDTH HEIGHT PARAMS...\n";
  for (size_t i = 0; i < rig.cameras.size(); ++i) {
    const auto& camera = rig.cameras[i];
    const auto& q = camera.cam_from_rig.rotation;
    const auto& t = camera.cam_from_rig.translation;
    out << i << ' ' << camera.name;
    for (double v : {q.w(), q.x(), q.y(), q.z(), t.x(), t.y(), t.z()}) out << ' ' << Fixed(v);
    out << ' ' << CameraModelName(camera.camera.model) << ' ' << camera.camera.width << ' '
        << camera.camera.height;
    for (double p : camera.camera.params) out << ' ' << Fixed(p);
    out << '\n';
  }
  WriteFileAtomically(path, out.str());
}

void WriteRigFrames(const std::string& path, size_t num_cameras,
                    const std::vector<RigFrame>& frames) {
  ByteWriter out;
  out.PutBytes(kFramesMagic, 4);
  out.Put<uint32_t>(kFramesVersion);
  out.Put<uint32_t>(static_cast<uint32_t>(num_cameras));
  out.Put<uint64_t>(frames.size());
  for (const auto& frame : frames) {
    RIGLOC_ASSERT(frame.cameras.size() == num_cameras);
    const size_t start = out.data().size();
    out.Put<double>(frame.timestamp);
    for (const auto& features : frame.cameras) {
      out.Put<uint32_t>(static_cast<uint32_t>(features.size()));
      out.PutBytes(features.keypoints.data(), features.keypoints.size() * sizeof(float));
      out.PutBytes(features.descriptors.data(), features.descriptors.size());
    }
    out.Put<uint32_t>(Crc32(0, out.data().data() + start, out.data().size() - start));
  }
  WriteFileAtomically(path, out.data());
}

std::vector<RigFrame> ReadRigFrames(const std::string& path, size_t expected_num_cameras) {
  const std::string bytes = ReadFileBytes(path);
  ByteReader reader(bytes.data(), bytes.size(), path);
  char magic[4];
  reader.GetBytes(magic, 4);
  RIGLOC_CHECK_INPUT(std::equal(magic, magic + 4, kFramesMagic), path,
                     ": not a rigloc frames file (magic is not RGLQ)");
  const auto version = reader.Get<uint32_t>();
  RIGLOC_CHECK_INPUT(version == kFramesVersion, path, ": frames version ", version,
                     " is not supported (this build reads version ", kFramesVersion, ")");
  const auto num_cameras = reader.Get<uint32_t>();
  RIGLOC_CHECK_INPUT(num_cameras == expected_num_cameras, path, ": frames have ", num_cameras,
                     " cameras but the rig has ", expected_num_cameras);
  const auto num_frames = reader.Get<uint64_t>();
  std::vector<RigFrame> frames;
  for (uint64_t f = 0; f < num_frames; ++f) {
    const size_t start = reader.offset();
    RigFrame frame;
    frame.timestamp = reader.Get<double>();
    frame.cameras.resize(num_cameras);
    for (auto& features : frame.cameras) {
      const auto n = reader.Get<uint32_t>();
      RIGLOC_CHECK_INPUT(n <= kMaxFeaturesPerCamera, path, ": frame ", f, " claims ", n,
                         " features in one camera (corrupted?)");
      features.keypoints.resize(2 * n);
      reader.GetBytes(features.keypoints.data(), features.keypoints.size() * sizeof(float));
      features.descriptors.resize(static_cast<size_t>(n) * kDescriptorDim);
      reader.GetBytes(features.descriptors.data(), features.descriptors.size());
    }
    const uint32_t crc = Crc32(0, bytes.data() + start, reader.offset() - start);
    RIGLOC_CHECK_INPUT(ChecksumMatches(crc, reader.Get<uint32_t>()), path, ": frame ", f,
                       " fails its checksum (corrupted)");
    frames.push_back(std::move(frame));
  }
  RIGLOC_CHECK_INPUT(reader.remaining() == 0, path, ": ", reader.remaining(),
                     " unexpected bytes after the last frame");
  return frames;
}

void CheckRigFrame(const RigFrame& frame, const RigCalibration& rig, const std::string& what) {
  RIGLOC_CHECK_INPUT(std::isfinite(frame.timestamp), what, ": timestamp is not finite");
  RIGLOC_CHECK_INPUT(frame.cameras.size() == rig.cameras.size(), what, ": has features for ",
                     frame.cameras.size(), " cameras but the rig has ", rig.cameras.size());
  for (size_t c = 0; c < frame.cameras.size(); ++c) {
    const auto& features = frame.cameras[c];
    RIGLOC_CHECK_INPUT(features.keypoints.size() % 2 == 0, what, " camera ", c,
                       ": keypoints must be (x, y) pairs, got ", features.keypoints.size(),
                       " values");
    RIGLOC_CHECK_INPUT(features.descriptors.size() == features.size() * kDescriptorDim, what,
                       " camera ", c, ": ", features.descriptors.size(),
                       " descriptor bytes for ", features.size(), " keypoints (need 128 each)");
    for (size_t i = 0; i < features.keypoints.size(); ++i)
      RIGLOC_CHECK_INPUT(std::isfinite(features.keypoints[i]), what, " camera ", c,
                         ": keypoint ", i / 2, " is not finite");
  }
}

std::vector<GpsPrior> ReadGpsPriors(const std::string& path) {
  std::vector<int> numbers;
  const auto lines = ReadDataLines(path, &numbers);
  std::vector<GpsPrior> priors;
  for (size_t i = 0; i < lines.size(); ++i) {
    const std::string where = path + ":" + std::to_string(numbers[i]);
    const auto& t = lines[i];
    RIGLOC_CHECK_INPUT(t.size() == 7, where,
                       ": expected T X Y Z HEADING_DEG SIGMA_POS_M SIGMA_HEADING_DEG");
    GpsPrior prior;
    prior.timestamp = ParseDouble(t[0], where + " T");
    prior.position_in_world = {ParseDouble(t[1], where + " X"), ParseDouble(t[2], where + " Y"),
                               ParseDouble(t[3], where + " Z")};
    prior.heading = ParseDouble(t[4], where + " HEADING_DEG") * M_PI / 180;
    prior.sigma_position = ParseDouble(t[5], where + " SIGMA_POS_M");
    prior.sigma_heading = ParseDouble(t[6], where + " SIGMA_HEADING_DEG") * M_PI / 180;
    RIGLOC_CHECK_INPUT(prior.sigma_position >= 0 && prior.sigma_heading >= 0, where,
                       ": sigmas must be non-negative");
    priors.push_back(prior);
  }
  return priors;
}

void WriteGpsPriors(const std::string& path, const std::vector<GpsPrior>& priors) {
  std::ostringstream out;
  out << "# GPS priors in the map frame: T X Y Z HEADING_DEG SIGMA_POS_M SIGMA_HEADING_DEG\n";
  for (const auto& p : priors) {
    out << Fixed(p.timestamp, 6) << ' ' << Fixed(p.position_in_world.x(), 4) << ' '
        << Fixed(p.position_in_world.y(), 4) << ' ' << Fixed(p.position_in_world.z(), 4) << ' '
        << Fixed(p.heading * 180 / M_PI, 4) << ' ' << Fixed(p.sigma_position, 3) << ' '
        << Fixed(p.sigma_heading * 180 / M_PI, 3) << '\n';
  }
  WriteFileAtomically(path, out.str());
}

ExposureTiming ReadExposureTiming(const std::string& path) {
  std::vector<int> numbers;
  const auto lines = ReadDataLines(path, &numbers);
  RIGLOC_CHECK_INPUT(lines.size() == 1, path, ": expected one line DELAY_MEAN_S DELAY_SIGMA_S, found ",
                     lines.size());
  const std::string where = path + ":" + std::to_string(numbers[0]);
  RIGLOC_CHECK_INPUT(lines[0].size() == 2, where, ": expected DELAY_MEAN_S DELAY_SIGMA_S");
  ExposureTiming timing;
  timing.delay_mean_s = ParseDouble(lines[0][0], where + " DELAY_MEAN_S");
  timing.delay_sigma_s = ParseDouble(lines[0][1], where + " DELAY_SIGMA_S");
  for (const double value : {timing.delay_mean_s, timing.delay_sigma_s})
    RIGLOC_CHECK_INPUT(value >= 0 && value <= 1, where, ": delays must be in [0, 1] seconds, got ", value);
  return timing;
}

void WriteExposureTiming(const std::string& path, const ExposureTiming& timing) {
  std::ostringstream out;
  out << "# the middle of each frame's exposure after its timestamp: DELAY_MEAN_S DELAY_SIGMA_S\n"
      << Fixed(timing.delay_mean_s, 6) << ' ' << Fixed(timing.delay_sigma_s, 6) << '\n';
  WriteFileAtomically(path, out.str());
}

std::vector<VioMotion> ReadVioMotions(const std::string& path) {
  std::vector<int> numbers;
  const auto lines = ReadDataLines(path, &numbers);
  std::vector<VioMotion> motions;
  for (size_t i = 0; i < lines.size(); ++i) {
    const std::string where = path + ":" + std::to_string(numbers[i]);
    const auto& t = lines[i];
    RIGLOC_CHECK_INPUT(t.size() == 11, where,
                       ": expected T_PREV T_CURR TX TY TZ QW QX QY QZ SIGMA_T_M SIGMA_R_RAD");
    double v[11];
    for (int k = 0; k < 11; ++k) v[k] = ParseDouble(t[k], where);
    const Eigen::Quaterniond rotation(v[5], v[6], v[7], v[8]);
    RIGLOC_CHECK_INPUT(rotation.norm() > 1e-9, where, ": quaternion has zero norm");
    RIGLOC_CHECK_INPUT(v[1] >= v[0], where, ": T_CURR is before T_PREV");
    motions.push_back(
        {v[0], v[1], Rigid3d(rotation, Eigen::Vector3d(v[2], v[3], v[4])), v[9], v[10]});
  }
  return motions;
}

void WriteVioMotions(const std::string& path, const std::vector<VioMotion>& motions) {
  std::ostringstream out;
  out << "# VIO motions prev_rig_from_curr_rig: T_PREV T_CURR TX TY TZ QW QX QY QZ SIGMA_T_M "
         "SIGMA_R_RAD\n";
  for (const auto& m : motions) {
    const auto& q = m.prev_rig_from_curr_rig.rotation;
    const auto& t = m.prev_rig_from_curr_rig.translation;
    out << Fixed(m.timestamp_prev, 6) << ' ' << Fixed(m.timestamp_curr, 6);
    for (double v : {t.x(), t.y(), t.z(), q.w(), q.x(), q.y(), q.z()}) out << ' ' << Fixed(v);
    out << ' ' << Fixed(m.sigma_translation, 6) << ' ' << Fixed(m.sigma_rotation, 8) << '\n';
  }
  WriteFileAtomically(path, out.str());
}

QueryTraversal ReadQueryTraversal(const std::string& folder) {
  RIGLOC_CHECK_INPUT(fs::is_directory(folder), folder, ": not a query folder");
  QueryTraversal traversal;
  traversal.rig = ReadRigCalibration((fs::path(folder) / "rig.txt").string());
  traversal.frames =
      ReadRigFrames((fs::path(folder) / "frames.bin").string(), traversal.rig.cameras.size());
  for (size_t i = 0; i < traversal.frames.size(); ++i)
    CheckRigFrame(traversal.frames[i], traversal.rig, folder + " frame " + std::to_string(i));
  const fs::path gps = fs::path(folder) / "gps.txt";
  if (fs::exists(gps)) traversal.gps = ReadGpsPriors(gps.string());
  const fs::path vio = fs::path(folder) / "vio.txt";
  if (fs::exists(vio)) traversal.vio = ReadVioMotions(vio.string());
  const fs::path exposure = fs::path(folder) / "exposure_timing.txt";
  if (fs::exists(exposure)) {
    const ExposureTiming timing = ReadExposureTiming(exposure.string());
    for (RigFrame& frame : traversal.frames) {
      frame.exposure = timing;
      frame.twist = VioTwistAt(traversal.vio, frame.timestamp + timing.delay_mean_s);
    }
  }
  return traversal;
}

}  // namespace rigloc
