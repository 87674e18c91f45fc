// rigloc-scale-bench (issue 18, docs/BENCHMARKS.md "City scale"): synthetic cities of growing
// size, each simulated and built as a tile directory (and cached), then the same kind of query
// traversal localized against each with the server's localizer (TiledLocalizer, rig mode) with
// and without GPS priors. One row per city: points, tiles, build time and peak memory, file size,
// load time and memory, latency and localized share with and without the prior, comparisons.
// The simulation and the build run as child processes (build/tools/rigloc/rigloc) so that their
// peak memory is their own.
#include <spdlog/spdlog.h>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <sstream>

#include "bench/json_rows.h"
#include "core/io/binary_io.h"
#include "core/io/query_format.h"
#include "core/io/tum.h"
#include "core/localizer/tiled_localizer.h"
#include "core/map/tiles.h"
#include "core/util/allocator.h"
#include "core/util/error.h"
#include "core/util/flags.h"
#include "core/util/logging.h"
#include "core/util/process.h"
#include "core/util/progress.h"
#include "core/util/statistics.h"
#include "core/util/timer.h"

namespace rigloc {
namespace {
namespace fs = std::filesystem;

struct ChildRun {
  double seconds = 0;
  double peak_rss_mb = 0;
};

// Runs argv (its output to `log`); throws InputError naming the command if it fails.
ChildRun RunChild(const std::vector<std::string>& argv, const std::string& log) {
  const ProcessResult result = RunProcess(argv, log);
  RIGLOC_CHECK_INPUT(result.ok(), argv[0], " ", argv.size() > 1 ? argv[1] : "", " failed (exit ", result.exit_code,
                     "; see ", log, "):", LastLines(log, 3));
  return {result.seconds, result.peak_rss_mb};
}

double ResidentMb() {
  std::ifstream status("/proc/self/status");
  std::string line;
  while (std::getline(status, line))
    if (line.rfind("VmRSS:", 0) == 0) return std::stod(line.substr(6)) / 1024;
  return 0;
}

struct City {
  std::string name;  // e.g. "4x4"
  int blocks = 0;
};

// Recorded next to a built city, so that a cache is reused only for the same command.
std::string Stamp(const City& city, const Flags& flags) {
  std::ostringstream out;
  out << "v1 " << city.name << ' ' << flags.GetDouble("block-size") << ' ' << flags.GetDouble("facade-density")
      << ' ' << flags.GetDouble("map-spacing") << ' ' << flags.GetDouble("query-length") << ' '
      << flags.GetDouble("tile-size") << ' ' << flags.GetDouble("tile-margin") << ' ' << flags.GetInt("words");
  return out.str();
}

int Run(int argc, char** argv) {
  Flags flags(
      "rigloc-scale-bench [--cities 4x4,8x8] [--work-dir DIR] [--json FILE]\n"
      "Cities of growing size as tile directories: build cost, load, and localization with and "
      "without GPS priors, one row per city (docs/BENCHMARKS.md, \"City scale\").");
  flags.AddString("cities", "4x4,8x8", "comma-separated city sizes in blocks (even counts), NXxNY");
  flags.AddString("work-dir", "out/scale", "cache of the cities and their tiles");
  flags.AddDouble("block-size", 150, "metres per block");
  flags.AddDouble("facade-density", 0.6, "points per m^2 of facade (rigloc sim --facade-density)");
  flags.AddDouble("map-spacing", 2, "metres between mapping frames");
  flags.AddDouble("query-length", 2000, "metres of each query traversal");
  flags.AddDouble("tile-size", 500, "tile size, metres");
  flags.AddDouble("tile-margin", 60, "tile margin, metres");
  flags.AddInt("words", 0, "vocabulary size per tile (0: sized to the tile)");
  flags.AddInt("frames", 0, "query frames per city (0: all)");
  flags.AddString("json", "", "also write the rows to this file as JSON (docs/BENCHMARKS.md)");
  if (!flags.Parse(std::vector<std::string>(argv + 1, argv + argc))) {
    std::cout << flags.Help();
    return 0;
  }
  std::vector<City> cities;
  {
    std::stringstream stream(flags.GetString("cities"));
    for (std::string name; std::getline(stream, name, ',');) {
      int nx = 0, ny = 0;
      char end = 0;
      RIGLOC_CHECK_INPUT(std::sscanf(name.c_str(), "%dx%d%c", &nx, &ny, &end) == 2 && nx == ny && nx >= 2 && nx % 2 == 0,
                         "flag --cities: '", name, "' is not NxN with N even and >= 2");
      cities.push_back({name, nx});
    }
  }
  RIGLOC_CHECK_INPUT(!cities.empty(), "flag --cities is empty");
  RIGLOC_CHECK_INPUT(flags.GetInt("frames") >= 0, "flag --frames must be >= 0");
  const std::string rigloc = (fs::canonical("/proc/self/exe").parent_path().parent_path() / "tools/rigloc/rigloc").string();
  RIGLOC_CHECK_INPUT(fs::exists(rigloc), rigloc, ": not found (rigloc-scale-bench runs from the build tree)");

  JsonRows json;
  std::printf("%-7s %9s %5s %8s %9s %8s %7s %9s | %9s %8s %7s %9s | %9s %8s %7s %9s\n", "city", "points", "tiles",
              "build_s", "build_MB", "file_MB", "load_s", "rss_MB", "prior_ms", "p99_ms", "loc%", "cmp",
              "nopri_ms", "p99_ms", "loc%", "cmp");
  for (const City& city : cities) {
    const std::string dir = flags.GetString("work-dir") + "/" + city.name;
    fs::create_directories(dir);
    const std::string stamp = Stamp(city, flags);
    ChildRun sim, build;
    const std::string stamp_path = dir + "/stamp.txt";
    const bool cached = fs::exists(stamp_path) && ReadFileBytes(stamp_path) == stamp + "\n" && fs::exists(dir + "/build.txt");
    if (!cached) {
      fs::remove_all(dir);
      fs::create_directories(dir);
      spdlog::info("city {}: simulating (log {}/sim.log)", city.name, dir);
      char density[32], spacing[32], length[32], block[32];
      std::snprintf(density, sizeof density, "%g", flags.GetDouble("facade-density"));
      std::snprintf(spacing, sizeof spacing, "%g", flags.GetDouble("map-spacing"));
      std::snprintf(length, sizeof length, "%g", flags.GetDouble("query-length"));
      std::snprintf(block, sizeof block, "%g", flags.GetDouble("block-size"));
      sim = RunChild({rigloc, "sim", "--out", dir + "/world", "--city", city.name, "--block-size", block,
                      "--facade-density", density, "--map-spacing", spacing, "--query-length", length,
                      "--conditions", "sunny"},
                     dir + "/sim.log");
      spdlog::info("city {}: simulated in {:.0f} s (peak {:.0f} MB); building tiles (log {}/build.log)", city.name,
                   sim.seconds, sim.peak_rss_mb, dir);
      char tile[32], margin[32];
      std::snprintf(tile, sizeof tile, "%g", flags.GetDouble("tile-size"));
      std::snprintf(margin, sizeof margin, "%g", flags.GetDouble("tile-margin"));
      build = RunChild({rigloc, "map", "build", "--model", dir + "/world/map/sparse", "--database",
                        dir + "/world/map/database.db", "--geo-origin", dir + "/world/map/geo_origin.txt", "--out",
                        dir + "/tiles", "--tile-size", tile, "--tile-margin", margin, "--words",
                        std::to_string(flags.GetInt("words"))},
                       dir + "/build.log");
      WriteFileAtomically(dir + "/build.txt", std::to_string(sim.seconds) + " " + std::to_string(sim.peak_rss_mb) +
                                                  " " + std::to_string(build.seconds) + " " +
                                                  std::to_string(build.peak_rss_mb) + "\n");
      WriteFileAtomically(stamp_path, stamp + "\n");
    } else {
      std::istringstream recorded(ReadFileBytes(dir + "/build.txt"));
      recorded >> sim.seconds >> sim.peak_rss_mb >> build.seconds >> build.peak_rss_mb;
      spdlog::info("city {}: cached in {}", city.name, dir);
    }
    const TileIndex index = ReadTileIndex(dir + "/tiles/" + kTileIndexName);
    uint64_t file_bytes = 0, points = 0;
    for (const TileEntry& tile : index.tiles) file_bytes += tile.bytes;
    // Load as the server does (ServedMap::Load of a tile directory), with its memory.
    LocalizerOptions options;
    const double rss_before = ResidentMb();
    const Timer load_timer;
    const TiledLocalizer tiles(dir + "/tiles", options, 2);
    const double load_s = load_timer.ElapsedMs() / 1000;
    const double rss_mb = ResidentMb() - rss_before;
    points = tiles.num_points();
    tiles.WarmUp();
    const QueryTraversal traversal = ReadQueryTraversal(dir + "/world/queries/sunny");
    const std::vector<StampedPose> truth = ReadTumFile(dir + "/world/queries/sunny/groundtruth.txt");
    RIGLOC_CHECK_INPUT(truth.size() == traversal.frames.size(), dir, ": ground truth and frames differ in count");
    size_t frames = traversal.frames.size();
    if (flags.GetInt("frames") > 0) frames = std::min<size_t>(frames, static_cast<size_t>(flags.GetInt("frames")));
    struct Pass {
      std::vector<double> ms;
      size_t localized = 0;
      double comparisons = 0;
    } passes[2];
    Progress progress("city " + city.name + ": localizing", 2 * frames);
    for (int with_prior = 1; with_prior >= 0; --with_prior) {
      Pass& pass = passes[with_prior];
      for (size_t f = 0; f < frames; ++f) {
        const PosePrior prior = PriorFromGps(traversal.gps[f]);
        const TiledResult result =
            tiles.Localize(traversal.rig, traversal.frames[f], LocalizationMode::kRig, with_prior ? &prior : nullptr);
        pass.ms.push_back(result.result.stats.time_total_ms);
        pass.comparisons += result.result.stats.descriptor_comparisons;
        if (result.result.success()) {
          const Rigid3d error = truth[f].world_from_rig.Inverse() * result.result.world_from_rig();
          const double rotation_deg = Eigen::AngleAxisd(error.rotation).angle() * 180 / M_PI;
          const Eigen::Vector3d d = result.result.world_from_rig().translation - truth[f].world_from_rig.translation;
          if (rotation_deg < 10 && d.head<2>().norm() < 5) ++pass.localized;
        }
        progress.Update((1 - with_prior) * frames + f + 1);
      }
    }
    progress.Done();
    auto pct = [&](const Pass& pass) { return 100.0 * pass.localized / std::max<size_t>(1, frames); };
    std::printf("%-7s %9llu %5zu %8.0f %9.0f %8.1f %7.2f %9.0f | %9.2f %8.2f %7.1f %9.0f | %9.2f %8.2f %7.1f %9.0f\n",
                city.name.c_str(), static_cast<unsigned long long>(points), index.tiles.size(),
                sim.seconds + build.seconds, std::max(sim.peak_rss_mb, build.peak_rss_mb), file_bytes / 1e6, load_s,
                rss_mb, Percentile(passes[1].ms, 0.5), Percentile(passes[1].ms, 0.99), pct(passes[1]),
                passes[1].comparisons / frames, Percentile(passes[0].ms, 0.5), Percentile(passes[0].ms, 0.99),
                pct(passes[0]), passes[0].comparisons / frames);
    std::fflush(stdout);
    json.Row("scale");
    json.Add("city", city.name);
    json.Add("points", static_cast<size_t>(points));
    json.Add("tiles", index.tiles.size());
    json.Add("frames", frames);
    json.Add("sim_s", sim.seconds);
    json.Add("sim_peak_rss_mb", sim.peak_rss_mb);
    json.Add("build_s", sim.seconds + build.seconds);
    json.Add("build_peak_rss_mb", std::max(sim.peak_rss_mb, build.peak_rss_mb));
    json.Add("file_mb", file_bytes / 1e6);
    json.Add("load_s", load_s);
    json.Add("server_rss_mb", rss_mb);
    json.Add("prior_median_ms", Percentile(passes[1].ms, 0.5));
    json.Add("prior_p99_ms", Percentile(passes[1].ms, 0.99));
    json.Add("prior_localized_pct", pct(passes[1]));
    json.Add("prior_comparisons", passes[1].comparisons / frames);
    json.Add("noprior_median_ms", Percentile(passes[0].ms, 0.5));
    json.Add("noprior_p99_ms", Percentile(passes[0].ms, 0.99));
    json.Add("noprior_localized_pct", pct(passes[0]));
    json.Add("noprior_comparisons", passes[0].comparisons / frames);
  }
  if (!flags.GetString("json").empty()) json.Write(flags.GetString("json"));
  return 0;
}

}  // namespace
}  // namespace rigloc

int main(int argc, char** argv) {
  rigloc::KeepFreedMemoryForReuse();
  rigloc::LogToStderr();
  return rigloc::RunReportingInputErrors("rigloc-scale-bench", [&] { return rigloc::Run(argc, argv); });
}
