#include "tests/test_world.h"

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <mutex>

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include "core/io/colmap_model.h"
#include "core/io/tum.h"
#include "core/map/map_builder.h"
#include "core/map/map_file.h"
#include "tests/test_support.h"

namespace rigloc::test {
namespace fs = std::filesystem;

SimOptions SmallWorldOptions() {
  SimOptions options;
  options.seed = 7;
  options.loop_length = 300;
  options.corner_radius = 25;
  options.map_frame_spacing = 2.0;
  options.query_frame_spacing = 15;
  options.num_threads = 2;
  return options;
}

namespace {

MapBuilderOptions SmallWorldMapOptions() {
  MapBuilderOptions options;
  options.num_words = 512;
  options.kmeans_iterations = 8;
  options.num_threads = 2;
  const SimOptions sim = SmallWorldOptions();
  options.geodetic_origin = Geodetic{sim.origin_latitude_deg * M_PI / 180,
                                     sim.origin_longitude_deg * M_PI / 180, sim.origin_altitude_m};
  return options;
}

// Simulates, writes and maps the small world into `folder`.
void BuildSmallWorld(const std::string& folder, SmallWorld* small) {
  small->folder = folder;
  small->world = SimulateWorld(SmallWorldOptions());
  WriteWorld(small->world, folder, /*text_model=*/false);
  small->map = BuildMap(folder + "/map/sparse", folder + "/map/database.db", SmallWorldMapOptions());
  small->map_path = folder + "/map.rlm";
  WriteMapFile(small->map_path, small->map);
}

// Reads a small world written by BuildSmallWorld (the simulated points and database images are
// not kept in files; no test uses them).
void LoadSmallWorld(const std::string& folder, SmallWorld* small) {
  small->folder = folder;
  small->world.options = SmallWorldOptions();
  small->world.model = ReadColmapModel(folder + "/map/sparse");
  for (const std::string& name : small->world.options.conditions) {
    QuerySet query;
    query.condition = ConditionByName(name);
    const std::string dir = folder + "/queries/" + name;
    query.traversal = ReadQueryTraversal(dir);
    query.ground_truth = ReadTumFile(dir + "/groundtruth.txt");
    query.ground_truth_vio = ReadTumFile(dir + "/groundtruth_vio.txt");
    small->world.queries.push_back(std::move(query));
  }
  small->world.rig = small->world.queries.front().traversal.rig;
  small->map_path = folder + "/map.rlm";
  small->map = ReadMapFile(small->map_path);
}

}  // namespace

std::string CachedFolder(const std::string& name, const std::function<void(const std::string&)>& build) {
  // Under CTest (RIGLOC_BIN_DIR set) in the build's test_cache folder, shared by the test
  // processes and emptied whenever a core library is rebuilt: the first process builds it
  // there, the others read it. RIGLOC_TEST_CACHE: another build's cache (the ThreadSanitizer
  // build reads the release build's data rather than making it again, slowly, under TSan).
  const char* bin_dir = std::getenv("RIGLOC_BIN_DIR");
  if (!bin_dir || !*bin_dir) {
    const std::string folder = MakeTempDir(name);
    build(folder);
    return folder;
  }
  const char* cache_dir = std::getenv("RIGLOC_TEST_CACHE");
  const std::string cache =
      cache_dir && *cache_dir ? std::string(cache_dir) : std::string(bin_dir) + "/test_cache";
  fs::create_directories(cache);
  const std::string folder = cache + "/" + name;
  const int lock = ::open((cache + "/" + name + ".lock").c_str(), O_CREAT | O_RDWR, 0644);
  if (lock < 0 || ::flock(lock, LOCK_EX) != 0) std::abort();
  if (!fs::exists(folder + "/complete")) {
    // Built in place (a map records its source paths) under the lock; the marker comes last,
    // so a half-built folder is rebuilt.
    fs::remove_all(folder);
    fs::create_directories(folder);
    build(folder);
    std::ofstream(folder + "/complete") << "ok\n";
  }
  ::flock(lock, LOCK_UN);
  ::close(lock);
  return folder;
}

const SmallWorld& GetSmallWorld() {
  static std::once_flag once;
  static SmallWorld small;
  std::call_once(once, [] {
    const std::string folder = CachedFolder("small_world", [](const std::string& dir) {
      SmallWorld built;
      BuildSmallWorld(dir, &built);
    });
    LoadSmallWorld(folder, &small);
  });
  return small;
}

}  // namespace rigloc::test
