// COLMAP's SQLite feature database (database.db): images, keypoints and SIFT descriptors.
// Only what rigloc needs is read or written; the schema written is COLMAP 3.8's, so COLMAP's own
// tools open the files rigloc writes and vice versa.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "core/geometry/camera.h"
#include "core/types/features.h"

struct sqlite3;

namespace rigloc {

struct DatabaseImage {
  uint32_t image_id = 0;
  uint32_t camera_id = 0;
  std::string name;
};

class ColmapDatabase {
 public:
  // Opens an existing database read-only; throws InputError if missing or not a COLMAP database.
  static ColmapDatabase OpenReadOnly(const std::string& path);
  // Creates a new database (replacing any file at `path`) with COLMAP's schema.
  static ColmapDatabase Create(const std::string& path);

  ColmapDatabase(ColmapDatabase&&) noexcept;
  ColmapDatabase& operator=(ColmapDatabase&&) noexcept;
  ~ColmapDatabase();

  std::vector<DatabaseImage> ReadImages() const;
  // The width and height COLMAP recorded for a camera (from its images); throws InputError
  // naming the database when the camera is missing.
  std::pair<int, int> ReadCameraSize(uint32_t camera_id) const;
  // Throws InputError naming the database and image if features are missing or malformed
  // (e.g. descriptors that are not 128-D).
  FeatureSet ReadFeatures(uint32_t image_id) const;

  void BeginTransaction();
  void Commit();
  uint32_t WriteCamera(const Camera& camera);
  uint32_t WriteImage(const std::string& name, uint32_t camera_id);
  void WriteFeatures(uint32_t image_id, const FeatureSet& features);

  const std::string& path() const { return path_; }

 private:
  ColmapDatabase(sqlite3* db, std::string path) : db_(db), path_(std::move(path)) {}
  void Exec(const std::string& sql);
  sqlite3* db_ = nullptr;
  std::string path_;
};

}  // namespace rigloc
