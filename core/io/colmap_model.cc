#include "core/io/colmap_model.h"

#include <filesystem>
#include <fstream>
#include <iomanip>
#include <sstream>

#include "core/io/binary_io.h"
#include "core/util/strings.h"

namespace rigloc {
namespace fs = std::filesystem;

void ColmapModel::CheckConsistency(const std::string& what) const {
  for (const auto& [image_id, image] : images) {
    RIGLOC_CHECK_INPUT(cameras.count(image.camera_id), what, ": image ", image_id, " ('",
                       image.name, "') refers to camera ", image.camera_id,
                       " which is not in cameras");
  }
  for (const auto& [point_id, point] : points3D) {
    for (const auto& element : point.track) {
      const auto it = images.find(element.image_id);
      RIGLOC_CHECK_INPUT(it != images.end(), what, ": point3D ", point_id,
                         " has a track element in image ", element.image_id,
                         " which is not in images");
      RIGLOC_CHECK_INPUT(element.point2D_idx < it->second.points2D.size(), what, ": point3D ",
                         point_id, " refers to keypoint ", element.point2D_idx, " of image ",
                         element.image_id, " which has only ", it->second.points2D.size());
    }
  }
}

namespace {

std::ifstream OpenText(const std::string& path) {
  std::ifstream file(path);
  RIGLOC_CHECK_INPUT(file.good(), path, ": cannot open");
  return file;
}

void ReadCamerasText(const std::string& path, ColmapModel* model) {
  std::ifstream file = OpenText(path);
  std::string line;
  int line_number = 0;
  while (std::getline(file, line)) {
    ++line_number;
    if (IsCommentOrEmpty(line)) continue;
    const std::string where = path + ":" + std::to_string(line_number);
    const auto tokens = SplitWhitespace(line);
    RIGLOC_CHECK_INPUT(tokens.size() >= 4, where, ": expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS");
    Camera camera;
    const auto camera_id = static_cast<uint32_t>(ParseInt(tokens[0], where + " CAMERA_ID"));
    camera.model = CameraModelFromName(tokens[1]);
    camera.width = static_cast<int>(ParseInt(tokens[2], where + " WIDTH"));
    camera.height = static_cast<int>(ParseInt(tokens[3], where + " HEIGHT"));
    for (size_t i = 4; i < tokens.size(); ++i)
      camera.params.push_back(ParseDouble(tokens[i], where + " PARAMS"));
    camera.Check(where + " camera " + tokens[0]);
    model->cameras[camera_id] = camera;
  }
}

void ReadImagesText(const std::string& path, ColmapModel* model) {
  std::ifstream file = OpenText(path);
  std::string line;
  int line_number = 0;
  while (std::getline(file, line)) {
    ++line_number;
    if (IsCommentOrEmpty(line)) continue;
    const std::string where = path + ":" + std::to_string(line_number);
    const auto tokens = SplitWhitespace(line);
    RIGLOC_CHECK_INPUT(tokens.size() == 10, where,
                       ": expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got ",
                       tokens.size(), " fields");
    ColmapImage image;
    image.image_id = static_cast<uint32_t>(ParseInt(tokens[0], where + " IMAGE_ID"));
    const Eigen::Quaterniond rotation(
        ParseDouble(tokens[1], where + " QW"), ParseDouble(tokens[2], where + " QX"),
        ParseDouble(tokens[3], where + " QY"), ParseDouble(tokens[4], where + " QZ"));
    // COLMAP writes unit quaternions; another norm is a damaged or hand-made file (a silent
    // normalization would hide which pose was meant).
    RIGLOC_CHECK_INPUT(rotation.coeffs().allFinite() && std::abs(rotation.norm() - 1) < 1e-3, where,
                       ": quaternion (QW QX QY QZ) has norm ", rotation.norm(),
                       ", expected a unit quaternion");
    image.cam_from_world = Rigid3d(
        rotation, Eigen::Vector3d(ParseDouble(tokens[5], where + " TX"),
                                  ParseDouble(tokens[6], where + " TY"),
                                  ParseDouble(tokens[7], where + " TZ")));
    image.camera_id = static_cast<uint32_t>(ParseInt(tokens[8], where + " CAMERA_ID"));
    image.name = tokens[9];
    // The second line (possibly empty) lists POINTS2D as (X, Y, POINT3D_ID).
    std::string points_line;
    if (std::getline(file, points_line)) {
      ++line_number;
      const std::string points_where = path + ":" + std::to_string(line_number);
      const auto values = SplitWhitespace(points_line);
      RIGLOC_CHECK_INPUT(values.size() % 3 == 0, points_where,
                         ": POINTS2D needs triples (X, Y, POINT3D_ID), got ", values.size(),
                         " values");
      image.points2D.resize(values.size() / 3);
      for (size_t i = 0; i < image.points2D.size(); ++i) {
        image.points2D[i].xy = {ParseDouble(values[3 * i], points_where + " X"),
                                ParseDouble(values[3 * i + 1], points_where + " Y")};
        image.points2D[i].point3D_id = ParseInt(values[3 * i + 2], points_where + " POINT3D_ID");
      }
    }
    RIGLOC_CHECK_INPUT(model->images.emplace(image.image_id, image).second, where, ": image id ",
                       image.image_id, " appears twice");
  }
}

void ReadPoints3DText(const std::string& path, ColmapModel* model) {
  std::ifstream file = OpenText(path);
  std::string line;
  int line_number = 0;
  while (std::getline(file, line)) {
    ++line_number;
    if (IsCommentOrEmpty(line)) continue;
    const std::string where = path + ":" + std::to_string(line_number);
    const auto tokens = SplitWhitespace(line);
    RIGLOC_CHECK_INPUT(tokens.size() >= 8 && (tokens.size() - 8) % 2 == 0, where,
                       ": expected POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, "
                       "POINT2D_IDX)");
    ColmapPoint3D point;
    const auto point_id = static_cast<uint64_t>(ParseInt(tokens[0], where + " POINT3D_ID"));
    point.xyz = {ParseDouble(tokens[1], where + " X"), ParseDouble(tokens[2], where + " Y"),
                 ParseDouble(tokens[3], where + " Z")};
    for (int c = 0; c < 3; ++c)
      point.color[c] = static_cast<uint8_t>(ParseInt(tokens[4 + c], where + " RGB"));
    point.error = ParseDouble(tokens[7], where + " ERROR");
    for (size_t i = 8; i < tokens.size(); i += 2) {
      point.track.push_back(
          {static_cast<uint32_t>(ParseInt(tokens[i], where + " IMAGE_ID")),
           static_cast<uint32_t>(ParseInt(tokens[i + 1], where + " POINT2D_IDX"))});
    }
    model->points3D[point_id] = std::move(point);
  }
}

std::string BinaryWhat(const std::string& path) { return path; }

}  // namespace

ColmapModel ReadColmapModelText(const std::string& folder) {
  ColmapModel model;
  ReadCamerasText((fs::path(folder) / "cameras.txt").string(), &model);
  ReadImagesText((fs::path(folder) / "images.txt").string(), &model);
  ReadPoints3DText((fs::path(folder) / "points3D.txt").string(), &model);
  model.CheckConsistency(folder);
  return model;
}

ColmapModel ReadColmapModelBinary(const std::string& folder) {
  ColmapModel model;
  {
    const std::string path = (fs::path(folder) / "cameras.bin").string();
    const std::string bytes = ReadFileBytes(path);
    ByteReader reader(bytes.data(), bytes.size(), BinaryWhat(path));
    const auto count = reader.Get<uint64_t>();
    for (uint64_t i = 0; i < count; ++i) {
      const auto camera_id = reader.Get<uint32_t>();
      Camera camera;
      camera.model = CameraModelFromColmapId(reader.Get<int32_t>());
      const auto width = reader.Get<uint64_t>(), height = reader.Get<uint64_t>();
      RIGLOC_CHECK_INPUT(width <= 1000000 && height <= 1000000, path, ": camera ", camera_id,
                         " is ", width, " x ", height, " pixels (at most 1000000 each)");
      camera.width = static_cast<int>(width);
      camera.height = static_cast<int>(height);
      camera.params.resize(CameraModelNumParams(camera.model));
      for (auto& param : camera.params) param = reader.Get<double>();
      camera.Check(path + " camera " + std::to_string(camera_id));
      model.cameras[camera_id] = camera;
    }
  }
  {
    const std::string path = (fs::path(folder) / "images.bin").string();
    const std::string bytes = ReadFileBytes(path);
    ByteReader reader(bytes.data(), bytes.size(), BinaryWhat(path));
    const auto count = reader.Get<uint64_t>();
    for (uint64_t i = 0; i < count; ++i) {
      ColmapImage image;
      image.image_id = reader.Get<uint32_t>();
      double q[4], t[3];
      for (double& v : q) v = reader.Get<double>();
      for (double& v : t) v = reader.Get<double>();
      const Eigen::Quaterniond rotation(q[0], q[1], q[2], q[3]);
      RIGLOC_CHECK_INPUT(rotation.coeffs().allFinite() && std::abs(rotation.norm() - 1) < 1e-3, path,
                         ": image ", image.image_id, " has a quaternion of norm ", rotation.norm(),
                         ", expected a unit quaternion");
      image.cam_from_world = Rigid3d(rotation, Eigen::Vector3d(t[0], t[1], t[2]));
      image.camera_id = reader.Get<uint32_t>();
      for (char c = reader.Get<char>(); c != '\0'; c = reader.Get<char>()) image.name += c;
      const auto num_points = reader.Get<uint64_t>();
      // Divided, not multiplied: a corrupted count times 24 can wrap around.
      RIGLOC_CHECK_INPUT(num_points <= reader.remaining() / 24, path, ": image ", image.image_id,
                         " claims ", num_points,
                         " keypoints, more than the file holds (truncated or corrupted)");
      image.points2D.resize(num_points);
      for (auto& point : image.points2D) {
        point.xy.x() = reader.Get<double>();
        point.xy.y() = reader.Get<double>();
        point.point3D_id = reader.Get<int64_t>();
      }
      model.images[image.image_id] = std::move(image);
    }
  }
  {
    const std::string path = (fs::path(folder) / "points3D.bin").string();
    const std::string bytes = ReadFileBytes(path);
    ByteReader reader(bytes.data(), bytes.size(), BinaryWhat(path));
    const auto count = reader.Get<uint64_t>();
    for (uint64_t i = 0; i < count; ++i) {
      const auto point_id = reader.Get<uint64_t>();
      ColmapPoint3D point;
      for (int c = 0; c < 3; ++c) point.xyz[c] = reader.Get<double>();
      for (auto& c : point.color) c = reader.Get<uint8_t>();
      point.error = reader.Get<double>();
      const auto track_length = reader.Get<uint64_t>();
      RIGLOC_CHECK_INPUT(track_length <= reader.remaining() / 8, path, ": point3D ", point_id,
                         " claims a track of ", track_length,
                         ", more than the file holds (truncated or corrupted)");
      point.track.resize(track_length);
      for (auto& element : point.track) {
        element.image_id = reader.Get<uint32_t>();
        element.point2D_idx = reader.Get<uint32_t>();
      }
      model.points3D[point_id] = std::move(point);
    }
  }
  model.CheckConsistency(folder);
  return model;
}

ColmapModel ReadColmapModel(const std::string& folder) {
  RIGLOC_CHECK_INPUT(fs::is_directory(folder), folder, ": not a folder (expected a COLMAP model)");
  if (fs::exists(fs::path(folder) / "cameras.bin")) return ReadColmapModelBinary(folder);
  RIGLOC_CHECK_INPUT(fs::exists(fs::path(folder) / "cameras.txt"), folder,
                     ": holds neither cameras.bin nor cameras.txt (not a COLMAP model)");
  return ReadColmapModelText(folder);
}

void WriteColmapModelText(const ColmapModel& model, const std::string& folder) {
  fs::create_directories(folder);
  {
    std::ostringstream out;
    out << std::setprecision(17);
    out << "# Camera list with one line of data per camera:\n"
        << "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n";
    for (const auto& [id, camera] : model.cameras) {
      out << id << ' ' << CameraModelName(camera.model) << ' ' << camera.width << ' '
          << camera.height;
      for (double p : camera.params) out << ' ' << p;
      out << '\n';
    }
    WriteFileAtomically((fs::path(folder) / "cameras.txt").string(), out.str());
  }
  {
    std::ostringstream out;
    out << std::setprecision(17);
    out << "# Image list with two lines of data per image:\n"
        << "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
        << "#   POINTS2D[] as (X, Y, POINT3D_ID)\n";
    for (const auto& [id, image] : model.images) {
      const auto& q = image.cam_from_world.rotation;
      const auto& t = image.cam_from_world.translation;
      out << id << ' ' << q.w() << ' ' << q.x() << ' ' << q.y() << ' ' << q.z() << ' ' << t.x()
          << ' ' << t.y() << ' ' << t.z() << ' ' << image.camera_id << ' ' << image.name << '\n';
      for (size_t i = 0; i < image.points2D.size(); ++i) {
        const auto& point = image.points2D[i];
        out << (i ? " " : "") << point.xy.x() << ' ' << point.xy.y() << ' ' << point.point3D_id;
      }
      out << '\n';
    }
    WriteFileAtomically((fs::path(folder) / "images.txt").string(), out.str());
  }
  {
    std::ostringstream out;
    out << std::setprecision(17);
    out << "# 3D point list with one line of data per point:\n"
        << "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n";
    for (const auto& [id, point] : model.points3D) {
      out << id << ' ' << point.xyz.x() << ' ' << point.xyz.y() << ' ' << point.xyz.z() << ' '
          << int(point.color[0]) << ' ' << int(point.color[1]) << ' ' << int(point.color[2])
          << ' ' << point.error;
      for (const auto& element : point.track)
        out << ' ' << element.image_id << ' ' << element.point2D_idx;
      out << '\n';
    }
    WriteFileAtomically((fs::path(folder) / "points3D.txt").string(), out.str());
  }
}

void WriteColmapModelBinary(const ColmapModel& model, const std::string& folder) {
  fs::create_directories(folder);
  {
    ByteWriter out;
    out.Put<uint64_t>(model.cameras.size());
    for (const auto& [id, camera] : model.cameras) {
      out.Put<uint32_t>(id);
      out.Put<int32_t>(CameraModelColmapId(camera.model));
      out.Put<uint64_t>(camera.width);
      out.Put<uint64_t>(camera.height);
      for (double p : camera.params) out.Put<double>(p);
    }
    WriteFileAtomically((fs::path(folder) / "cameras.bin").string(), out.data());
  }
  {
    ByteWriter out;
    out.Put<uint64_t>(model.images.size());
    for (const auto& [id, image] : model.images) {
      out.Put<uint32_t>(id);
      const auto& q = image.cam_from_world.rotation;
      const auto& t = image.cam_from_world.translation;
      for (double v : {q.w(), q.x(), q.y(), q.z(), t.x(), t.y(), t.z()}) out.Put<double>(v);
      out.Put<uint32_t>(image.camera_id);
      out.PutBytes(image.name.c_str(), image.name.size() + 1);
      out.Put<uint64_t>(image.points2D.size());
      for (const auto& point : image.points2D) {
        out.Put<double>(point.xy.x());
        out.Put<double>(point.xy.y());
        out.Put<int64_t>(point.point3D_id);
      }
    }
    WriteFileAtomically((fs::path(folder) / "images.bin").string(), out.data());
  }
  {
    ByteWriter out;
    out.Put<uint64_t>(model.points3D.size());
    for (const auto& [id, point] : model.points3D) {
      out.Put<uint64_t>(id);
      for (int c = 0; c < 3; ++c) out.Put<double>(point.xyz[c]);
      for (uint8_t c : point.color) out.Put<uint8_t>(c);
      out.Put<double>(point.error);
      out.Put<uint64_t>(point.track.size());
      for (const auto& element : point.track) {
        out.Put<uint32_t>(element.image_id);
        out.Put<uint32_t>(element.point2D_idx);
      }
    }
    WriteFileAtomically((fs::path(folder) / "points3D.bin").string(), out.data());
  }
}

}  // namespace rigloc
