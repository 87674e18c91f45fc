#include "tests/fuzz/fuzz_support.h"

#include <spdlog/spdlog.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>

#include "core/map/map_builder.h"

namespace rigloc::fuzz {
namespace fs = std::filesystem;

namespace {

// Removed at exit.
struct Folder {
  Folder() : path((fs::temp_directory_path() / ("rigloc-fuzz-" + std::to_string(getpid()))).string()) {
    fs::create_directories(path);
  }
  ~Folder() {
    std::error_code ignored;
    fs::remove_all(path, ignored);
  }
  std::string path;
};

const std::string& ProcessFolder() {
  static const Folder folder;
  return folder.path;
}

}  // namespace

const TinyWorld& GetTinyWorld() {
  static const TinyWorld tiny = [] {
    spdlog::set_level(spdlog::level::warn);
    TinyWorld t;
    SimOptions options;
    options.seed = 3;
    options.loop_length = 100;
    options.corner_radius = 10;
    options.facade_density = 0.2;
    options.ground_density = 0.02;
    options.map_frame_spacing = 4;
    options.query_frame_spacing = 25;
    options.max_features_per_camera = 60;
    options.num_threads = 1;
    t.world = SimulateWorld(options);
    t.folder = ProcessFolder() + "/world";
    WriteWorld(t.world, t.folder, /*text_model=*/true);
    MapBuilderOptions map_options;
    map_options.num_words = 64;
    map_options.kmeans_iterations = 4;
    map_options.num_threads = 1;
    t.map = BuildMap(t.folder + "/map/sparse", t.folder + "/map/database.db", map_options);
    return t;
  }();
  return tiny;
}

std::string ScratchFile(const std::string& name, const std::string& bytes) {
  const std::string path = ProcessFolder() + "/" + name;
  std::ofstream(path, std::ios::binary | std::ios::trunc).write(bytes.data(), bytes.size());
  return path;
}

std::string ScratchFolder(const std::string& name) {
  const std::string path = ProcessFolder() + "/" + name;
  fs::remove_all(path);
  fs::create_directories(path);
  return path;
}

}  // namespace rigloc::fuzz
