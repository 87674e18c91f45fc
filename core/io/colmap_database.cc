#include "core/io/colmap_database.h"

#include <sqlite3.h>

#include <filesystem>

#include "core/util/error.h"

namespace rigloc {
namespace {

constexpr const char* kSchema = R"sql(
CREATE TABLE IF NOT EXISTS cameras (camera_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL,
  model INTEGER NOT NULL, width INTEGER NOT NULL, height INTEGER NOT NULL, params BLOB,
  prior_focal_length INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS images (image_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL,
  name TEXT NOT NULL UNIQUE, camera_id INTEGER NOT NULL, prior_qw REAL, prior_qx REAL,
  prior_qy REAL, prior_qz REAL, prior_tx REAL, prior_ty REAL, prior_tz REAL,
  CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < 2147483647),
  FOREIGN KEY(camera_id) REFERENCES cameras(camera_id));
CREATE UNIQUE INDEX IF NOT EXISTS index_name ON images(name);
CREATE TABLE IF NOT EXISTS keypoints (image_id INTEGER PRIMARY KEY NOT NULL,
  rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB,
  FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE IF NOT EXISTS descriptors (image_id INTEGER PRIMARY KEY NOT NULL,
  rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB,
  FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE IF NOT EXISTS matches (pair_id INTEGER PRIMARY KEY NOT NULL,
  rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB);
CREATE TABLE IF NOT EXISTS two_view_geometries (pair_id INTEGER PRIMARY KEY NOT NULL,
  rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, config INTEGER NOT NULL, F BLOB,
  E BLOB, H BLOB, qvec BLOB, tvec BLOB);
)sql";

class Statement {
 public:
  Statement(sqlite3* db, const std::string& sql, const std::string& path) : path_(path) {
    const int rc = sqlite3_prepare_v2(db, sql.c_str(), -1, &stmt_, nullptr);
    RIGLOC_CHECK_INPUT(rc == SQLITE_OK, path, ": not a COLMAP database (", sqlite3_errmsg(db),
                       ")");
  }
  ~Statement() { sqlite3_finalize(stmt_); }
  sqlite3_stmt* get() { return stmt_; }

 private:
  sqlite3_stmt* stmt_ = nullptr;
  std::string path_;
};

}  // namespace

ColmapDatabase ColmapDatabase::OpenReadOnly(const std::string& path) {
  RIGLOC_CHECK_INPUT(std::filesystem::is_regular_file(path), path,
                     ": database file does not exist");
  sqlite3* db = nullptr;
  if (sqlite3_open_v2(path.c_str(), &db, SQLITE_OPEN_READONLY, nullptr) != SQLITE_OK) {
    const std::string message = db ? sqlite3_errmsg(db) : "out of memory";
    sqlite3_close(db);
    ThrowInputError(path, ": cannot open database (", message, ")");
  }
  ColmapDatabase database(db, path);
  // Fails with a clear message for files that are not SQLite or lack COLMAP's tables.
  Statement check(db, "SELECT count(*) FROM images, keypoints, descriptors LIMIT 1", path);
  return database;
}

ColmapDatabase ColmapDatabase::Create(const std::string& path) {
  std::filesystem::remove(path);
  sqlite3* db = nullptr;
  if (sqlite3_open_v2(path.c_str(), &db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE, nullptr) !=
      SQLITE_OK) {
    const std::string message = db ? sqlite3_errmsg(db) : "out of memory";
    sqlite3_close(db);
    ThrowInputError(path, ": cannot create database (", message, ")");
  }
  ColmapDatabase database(db, path);
  database.Exec(kSchema);
  return database;
}

ColmapDatabase::ColmapDatabase(ColmapDatabase&& other) noexcept
    : db_(other.db_), path_(std::move(other.path_)) {
  other.db_ = nullptr;
}

ColmapDatabase& ColmapDatabase::operator=(ColmapDatabase&& other) noexcept {
  std::swap(db_, other.db_);
  std::swap(path_, other.path_);
  return *this;
}

ColmapDatabase::~ColmapDatabase() {
  if (db_) sqlite3_close(db_);
}

void ColmapDatabase::Exec(const std::string& sql) {
  char* error = nullptr;
  if (sqlite3_exec(db_, sql.c_str(), nullptr, nullptr, &error) != SQLITE_OK) {
    const std::string message = error ? error : "unknown error";
    sqlite3_free(error);
    ThrowInputError(path_, ": SQL failed (", message, ")");
  }
}

std::vector<DatabaseImage> ColmapDatabase::ReadImages() const {
  Statement stmt(db_, "SELECT image_id, name, camera_id FROM images ORDER BY image_id", path_);
  std::vector<DatabaseImage> images;
  while (sqlite3_step(stmt.get()) == SQLITE_ROW) {
    DatabaseImage image;
    image.image_id = static_cast<uint32_t>(sqlite3_column_int64(stmt.get(), 0));
    const auto* name = sqlite3_column_text(stmt.get(), 1);
    image.name = name ? reinterpret_cast<const char*>(name) : "";
    image.camera_id = static_cast<uint32_t>(sqlite3_column_int64(stmt.get(), 2));
    images.push_back(std::move(image));
  }
  return images;
}

std::pair<int, int> ColmapDatabase::ReadCameraSize(uint32_t camera_id) const {
  Statement stmt(db_, "SELECT width, height FROM cameras WHERE camera_id = ?", path_);
  sqlite3_bind_int64(stmt.get(), 1, camera_id);
  RIGLOC_CHECK_INPUT(sqlite3_step(stmt.get()) == SQLITE_ROW, path_, ": has no camera ", camera_id);
  return {static_cast<int>(sqlite3_column_int64(stmt.get(), 0)),
          static_cast<int>(sqlite3_column_int64(stmt.get(), 1))};
}

FeatureSet ColmapDatabase::ReadFeatures(uint32_t image_id) const {
  FeatureSet features;
  const std::string what = path_ + ": image " + std::to_string(image_id);
  {
    Statement stmt(db_, "SELECT rows, cols, data FROM keypoints WHERE image_id = ?", path_);
    sqlite3_bind_int64(stmt.get(), 1, image_id);
    RIGLOC_CHECK_INPUT(sqlite3_step(stmt.get()) == SQLITE_ROW, what, " has no keypoints");
    const auto rows = sqlite3_column_int64(stmt.get(), 0);
    const auto cols = sqlite3_column_int64(stmt.get(), 1);
    RIGLOC_CHECK_INPUT(rows >= 0 && (cols == 2 || cols == 4 || cols == 6 || rows == 0), what,
                       ": keypoints have ", cols, " columns (COLMAP uses 2, 4 or 6)");
    const auto* data = static_cast<const float*>(sqlite3_column_blob(stmt.get(), 2));
    const auto bytes = sqlite3_column_bytes(stmt.get(), 2);
    RIGLOC_CHECK_INPUT(bytes == rows * cols * static_cast<int64_t>(sizeof(float)), what,
                       ": keypoint blob has ", bytes, " bytes, expected ",
                       rows * cols * sizeof(float));
    features.keypoints.resize(2 * rows);
    for (int64_t i = 0; i < rows; ++i) {
      features.keypoints[2 * i] = data[i * cols];
      features.keypoints[2 * i + 1] = data[i * cols + 1];
    }
  }
  {
    Statement stmt(db_, "SELECT rows, cols, data FROM descriptors WHERE image_id = ?", path_);
    sqlite3_bind_int64(stmt.get(), 1, image_id);
    RIGLOC_CHECK_INPUT(sqlite3_step(stmt.get()) == SQLITE_ROW, what, " has no descriptors");
    const auto rows = sqlite3_column_int64(stmt.get(), 0);
    const auto cols = sqlite3_column_int64(stmt.get(), 1);
    RIGLOC_CHECK_INPUT(cols == kDescriptorDim || rows == 0, what, ": descriptor size is ", cols,
                       ", rigloc needs 128-D SIFT descriptors");
    RIGLOC_CHECK_INPUT(static_cast<size_t>(rows) == features.size(), what, ": ", rows,
                       " descriptors for ", features.size(), " keypoints");
    const auto* data = static_cast<const uint8_t*>(sqlite3_column_blob(stmt.get(), 2));
    const auto bytes = sqlite3_column_bytes(stmt.get(), 2);
    RIGLOC_CHECK_INPUT(bytes == rows * kDescriptorDim, what, ": descriptor blob has ", bytes,
                       " bytes, expected ", rows * kDescriptorDim);
    features.descriptors.assign(data, data + bytes);
  }
  return features;
}

void ColmapDatabase::BeginTransaction() { Exec("BEGIN TRANSACTION"); }
void ColmapDatabase::Commit() { Exec("COMMIT"); }

uint32_t ColmapDatabase::WriteCamera(const Camera& camera) {
  Statement stmt(db_,
                 "INSERT INTO cameras(model, width, height, params, prior_focal_length) "
                 "VALUES(?, ?, ?, ?, 1)",
                 path_);
  sqlite3_bind_int64(stmt.get(), 1, CameraModelColmapId(camera.model));
  sqlite3_bind_int64(stmt.get(), 2, camera.width);
  sqlite3_bind_int64(stmt.get(), 3, camera.height);
  sqlite3_bind_blob(stmt.get(), 4, camera.params.data(),
                    static_cast<int>(camera.params.size() * sizeof(double)), SQLITE_STATIC);
  RIGLOC_CHECK_INPUT(sqlite3_step(stmt.get()) == SQLITE_DONE, path_, ": cannot insert camera (",
                     sqlite3_errmsg(db_), ")");
  return static_cast<uint32_t>(sqlite3_last_insert_rowid(db_));
}

uint32_t ColmapDatabase::WriteImage(const std::string& name, uint32_t camera_id) {
  Statement stmt(db_, "INSERT INTO images(name, camera_id) VALUES(?, ?)", path_);
  sqlite3_bind_text(stmt.get(), 1, name.c_str(), -1, SQLITE_TRANSIENT);
  sqlite3_bind_int64(stmt.get(), 2, camera_id);
  RIGLOC_CHECK_INPUT(sqlite3_step(stmt.get()) == SQLITE_DONE, path_, ": cannot insert image '",
                     name, "' (", sqlite3_errmsg(db_), ")");
  return static_cast<uint32_t>(sqlite3_last_insert_rowid(db_));
}

void ColmapDatabase::WriteFeatures(uint32_t image_id, const FeatureSet& features) {
  RIGLOC_ASSERT(features.descriptors.size() == features.size() * kDescriptorDim);
  for (const char* table : {"keypoints", "descriptors"}) {
    const bool is_keypoints = std::string(table) == "keypoints";
    Statement stmt(db_,
                   std::string("INSERT INTO ") + table +
                       "(image_id, rows, cols, data) VALUES(?, ?, ?, ?)",
                   path_);
    sqlite3_bind_int64(stmt.get(), 1, image_id);
    sqlite3_bind_int64(stmt.get(), 2, static_cast<int64_t>(features.size()));
    sqlite3_bind_int64(stmt.get(), 3, is_keypoints ? 2 : kDescriptorDim);
    if (is_keypoints)
      sqlite3_bind_blob(stmt.get(), 4, features.keypoints.data(),
                        static_cast<int>(features.keypoints.size() * sizeof(float)),
                        SQLITE_STATIC);
    else
      sqlite3_bind_blob(stmt.get(), 4, features.descriptors.data(),
                        static_cast<int>(features.descriptors.size()), SQLITE_STATIC);
    RIGLOC_CHECK_INPUT(sqlite3_step(stmt.get()) == SQLITE_DONE, path_, ": cannot insert ", table,
                       " of image ", image_id, " (", sqlite3_errmsg(db_), ")");
  }
}

}  // namespace rigloc
