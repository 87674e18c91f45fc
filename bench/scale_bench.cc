// rigloc-scale-bench (issue 18, docs/BENCHMARKS.md "City scale"): synthetic cities of growing
// size, each simulated and built as a tile directory (and cached), then the same kind of query
// traversal localized against each with the server's localizer (TiledLocalizer, rig mode) with
// and without GPS priors. One row per city: points, tiles, build time and peak memory, file size,
// load time and memory, latency and localized share with and without the prior, comparisons.
// The simulation and the build run as child processes (build/tools/rigloc/rigloc) so that their
// peak memory is their own.
#include <spdlog/spdlog.h>

#include <fcntl.h>
#include <malloc.h>
#include <unistd.h>

#include <cstdio>
#include <functional>
#include <map>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <sstream>

#include "bench/json_rows.h"
#include "core/eval/chart.h"
#include "core/io/binary_io.h"
#include "core/io/query_format.h"
#include "core/io/tum.h"
#include "core/localizer/tiled_localizer.h"
#include "core/map/map_file.h"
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

// Recorded next to a simulated city and next to its tiles, so that a cache is reused only for
// the same command (a changed build reuses the simulation).
std::string SimStamp(const City& city, const Flags& flags) {
  std::ostringstream out;
  out << "sim v1 " << city.name << ' ' << flags.GetDouble("block-size") << ' ' << flags.GetDouble("facade-density")
      << ' ' << flags.GetDouble("map-spacing") << ' ' << flags.GetDouble("query-length");
  return out.str();
}
std::string BuildStamp(const Flags& flags) {
  std::ostringstream out;
  out << "tiles v2 (one vocabulary) " << flags.GetDouble("tile-size") << ' ' << flags.GetDouble("tile-margin") << ' '
      << flags.GetInt("words");
  return out.str();
}

// The step's figures, cached in `record` next to `stamp_path`: run() when the stamp differs.
ChildRun Cached(const std::string& stamp_path, const std::string& stamp, const std::string& record,
                const std::function<ChildRun()>& run) {
  if (fs::exists(stamp_path) && ReadFileBytes(stamp_path) == stamp + "\n" && fs::exists(record)) {
    ChildRun cached;
    std::istringstream in(ReadFileBytes(record));
    in >> cached.seconds >> cached.peak_rss_mb;
    return cached;
  }
  const ChildRun done = run();
  WriteFileAtomically(record, std::to_string(done.seconds) + " " + std::to_string(done.peak_rss_mb) + "\n");
  WriteFileAtomically(stamp_path, stamp + "\n");
  return done;
}

// Drops the tile files' pages from the page cache (a cold start without root).
void EvictTiles(const std::string& dir, const TileIndex& index) {
  for (const TileEntry& tile : index.tiles) {
    const int fd = ::open((dir + "/" + tile.file).c_str(), O_RDONLY);
    if (fd < 0) continue;
    ::fdatasync(fd);
    ::posix_fadvise(fd, 0, 0, POSIX_FADV_DONTNEED);
    ::close(fd);
  }
}

// To serving (the constructor, as rigloc-server --tile-loading background does it) and until
// every tile is read.
struct StartTimes {
  double serving_s = 0, all_read_s = 0;
};
StartTimes TimeStart(const std::string& dir, const LocalizerOptions& options) {
  StartTimes times;
  const Timer timer;
  const TiledLocalizer tiles(dir, options, 2, {}, TileLoading::kInBackground);
  times.serving_s = timer.ElapsedMs() / 1000;
  RIGLOC_CHECK_INPUT(tiles.LoadAll(), dir, ": a tile cannot be read: ", tiles.tile_errors().front());
  times.all_read_s = timer.ElapsedMs() / 1000;
  return times;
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
  flags.AddString("plot", "", "draw latency and comparisons against the points to PATH.png and PATH.svg");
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
  if (!flags.GetString("plot").empty()) {
    const fs::path folder = fs::absolute(flags.GetString("plot")).parent_path();
    RIGLOC_CHECK_INPUT(fs::is_directory(folder), "flag --plot: folder ", folder.string(), " does not exist");
  }
  ChartPanel latency{"ms per frame", true, 0.5, 1000, {{"median, GPS prior", {}}, {"p99, GPS prior", {}},
                                                            {"median, no prior", {}}, {"p99, no prior", {}}}};
  ChartPanel compared{"descriptor comparisons per frame", true, 100, 1e7,
                      {{"GPS prior", {}}, {"no prior", {}}}};
  RIGLOC_CHECK_INPUT(flags.GetInt("frames") >= 0, "flag --frames must be >= 0");
  const std::string rigloc = (fs::canonical("/proc/self/exe").parent_path().parent_path() / "tools/rigloc/rigloc").string();
  RIGLOC_CHECK_INPUT(fs::exists(rigloc), rigloc, ": not found (rigloc-scale-bench runs from the build tree)");

  JsonRows json;
  struct Parts {
    std::string city;
    double points;
    std::map<std::string, double> file, held;
  };
  std::vector<Parts> parts;
  std::printf("%-7s %9s %5s %8s %9s %8s %7s %9s | %9s %8s %7s %9s | %9s %8s %7s %9s | %7s %7s %7s %7s %8s\n", "city", "points", "tiles",
              "build_s", "build_MB", "file_MB", "load_s", "rss_MB", "prior_ms", "p99_ms", "loc%", "cmp",
              "nopri_ms", "p99_ms", "loc%", "cmp", "start_c", "start_w", "read_c", "read_w", "frame1_ms");
  for (const City& city : cities) {
    const std::string dir = flags.GetString("work-dir") + "/" + city.name;
    fs::create_directories(dir);
    char density[32], spacing[32], length[32], block[32], tile[32], margin[32];
    std::snprintf(density, sizeof density, "%g", flags.GetDouble("facade-density"));
    std::snprintf(spacing, sizeof spacing, "%g", flags.GetDouble("map-spacing"));
    std::snprintf(length, sizeof length, "%g", flags.GetDouble("query-length"));
    std::snprintf(block, sizeof block, "%g", flags.GetDouble("block-size"));
    std::snprintf(tile, sizeof tile, "%g", flags.GetDouble("tile-size"));
    std::snprintf(margin, sizeof margin, "%g", flags.GetDouble("tile-margin"));
    const ChildRun sim = Cached(dir + "/sim_stamp.txt", SimStamp(city, flags), dir + "/sim.txt", [&] {
      fs::remove_all(dir + "/world");
      spdlog::info("city {}: simulating (log {}/sim.log)", city.name, dir);
      const ChildRun run = RunChild({rigloc, "sim", "--out", dir + "/world", "--city", city.name, "--block-size", block,
                                     "--facade-density", density, "--map-spacing", spacing, "--query-length", length,
                                     "--conditions", "sunny"},
                                    dir + "/sim.log");
      fs::remove(dir + "/build_stamp.txt");  // a new world: its tiles are to be built again
      return run;
    });
    const ChildRun build = Cached(dir + "/build_stamp.txt", BuildStamp(flags), dir + "/build.txt", [&] {
      fs::remove_all(dir + "/tiles");
      spdlog::info("city {}: building tiles (log {}/build.log)", city.name, dir);
      return RunChild({rigloc, "map", "build", "--model", dir + "/world/map/sparse", "--database",
                       dir + "/world/map/database.db", "--geo-origin", dir + "/world/map/geo_origin.txt", "--out",
                       dir + "/tiles", "--tile-size", tile, "--tile-margin", margin, "--words",
                       std::to_string(flags.GetInt("words"))},
                      dir + "/build.log");
    });
    spdlog::info("city {}: simulated in {:.0f} s (peak {:.0f} MB), tiles built in {:.0f} s (peak {:.0f} MB)",
                 city.name, sim.seconds, sim.peak_rss_mb, build.seconds, build.peak_rss_mb);
    const TileIndex index = ReadTileIndex(dir + "/tiles/" + kTileIndexName);
    uint64_t file_bytes = 0, points = 0;
    for (const TileEntry& tile : index.tiles) file_bytes += tile.bytes;
    // Started as rigloc-server starts it (--tile-loading background), cold (the tile files evicted
    // from the page cache) and warm; then read at start, with its memory, for the localizations.
    LocalizerOptions options;
    EvictTiles(dir + "/tiles", index);
    const StartTimes cold = TimeStart(dir + "/tiles", options);
    const StartTimes warm = TimeStart(dir + "/tiles", options);
    // A frame that needs a tile not yet read (--tile-loading demand): the first of the traversal.
    double first_frame_ms = 0;
    const QueryTraversal traversal = ReadQueryTraversal(dir + "/world/queries/sunny");
    {
      const TiledLocalizer demand(dir + "/tiles", options, 2, {}, TileLoading::kOnDemand);
      const PosePrior prior = PriorFromGps(traversal.gps.front());
      first_frame_ms = demand.Localize(traversal.rig, traversal.frames.front(), LocalizationMode::kRig, &prior)
                           .result.stats.time_total_ms;
    }
    // The memory the instances above freed back to the system first: this one's RSS is its own.
    ::malloc_trim(0);
    const double rss_before = ResidentMb();
    const TiledLocalizer tiles(dir + "/tiles", options, 2);
    const double rss_mb = ResidentMb() - rss_before;
    points = tiles.num_points();
    tiles.WarmUp();
    // The inverted lists a frame meets: entries per non-empty word, over the tiles.
    double entries = 0, lists = 0;
    int words = 0;
    for (size_t i = 0; i < tiles.num_tiles(); ++i) {
      entries += tiles.loaded_stats(i)->num_entries;
      lists += tiles.loaded_stats(i)->num_words - tiles.loaded_stats(i)->empty_words;
      words = static_cast<int>(tiles.loaded_stats(i)->num_words);
    }
    const double list_mean = entries / std::max(1.0, lists);
    // Bytes per (tile) point, per part: in the files and held in memory.
    std::map<std::string, double> file_part, held_part;
    for (size_t i = 0; i < tiles.num_tiles(); ++i) {
      const std::string path = dir + "/tiles/" + index.tiles[i].file;
      for (const auto& [tag, bytes] : MapFileSections(ReadFileBytes(path), path)) file_part[tag] += bytes;
    }
    for (const auto& [part, bytes] : tiles.HeldBytes(tiles.loaded_tiles())) held_part[part] = static_cast<double>(bytes);
    parts.push_back({city.name, static_cast<double>(points), file_part, held_part});
    const std::vector<StampedPose> truth = ReadTumFile(dir + "/world/queries/sunny/groundtruth.txt");
    RIGLOC_CHECK_INPUT(truth.size() == traversal.frames.size(), dir, ": ground truth and frames differ in count");
    size_t frames = traversal.frames.size();
    if (flags.GetInt("frames") > 0) frames = std::min<size_t>(frames, static_cast<size_t>(flags.GetInt("frames")));
    struct Pass {
      std::vector<double> ms, prior_ms, words_ms, matching_ms, pose_ms;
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
        const LocalizationStats& stats = result.result.stats;
        pass.ms.push_back(stats.time_total_ms);
        pass.prior_ms.push_back(stats.time_prior_ms);
        pass.words_ms.push_back(stats.time_words_ms);
        pass.matching_ms.push_back(stats.time_matching_ms);
        pass.pose_ms.push_back(stats.time_ransac_ms + stats.time_refine_ms);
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
    std::printf("%-7s %9llu %5zu %8.0f %9.0f %8.1f %7.3f %9.0f | %9.2f %8.2f %7.1f %9.0f | %9.2f %8.2f %7.1f %9.0f | %7.3f %7.3f %7.1f %7.1f %8.0f\n",
                city.name.c_str(), static_cast<unsigned long long>(points), index.tiles.size(),
                sim.seconds + build.seconds, std::max(sim.peak_rss_mb, build.peak_rss_mb), file_bytes / 1e6,
                warm.serving_s, rss_mb, Percentile(passes[1].ms, 0.5), Percentile(passes[1].ms, 0.99), pct(passes[1]),
                passes[1].comparisons / frames, Percentile(passes[0].ms, 0.5), Percentile(passes[0].ms, 0.99),
                pct(passes[0]), passes[0].comparisons / frames, cold.serving_s, warm.serving_s, cold.all_read_s,
                warm.all_read_s, first_frame_ms);
    std::printf("        %d words per tile, %.1f entries per non-empty word; with the prior, medians: prior filter "
                "%.2f ms, words %.2f ms, matching %.2f ms, pose %.2f ms (the kept tile's)\n",
                words, list_mean, Percentile(passes[1].prior_ms, 0.5), Percentile(passes[1].words_ms, 0.5),
                Percentile(passes[1].matching_ms, 0.5), Percentile(passes[1].pose_ms, 0.5));
    std::fflush(stdout);
    {
      const double x = static_cast<double>(points);
      latency.series[0].points.push_back({x, Percentile(passes[1].ms, 0.5)});
      latency.series[1].points.push_back({x, Percentile(passes[1].ms, 0.99)});
      latency.series[2].points.push_back({x, Percentile(passes[0].ms, 0.5)});
      latency.series[3].points.push_back({x, Percentile(passes[0].ms, 0.99)});
      compared.series[0].points.push_back({x, passes[1].comparisons / frames});
      compared.series[1].points.push_back({x, passes[0].comparisons / frames});
    }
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
    json.Add("load_s", warm.serving_s);
    json.Add("load_cold_s", cold.serving_s);
    json.Add("all_read_s", warm.all_read_s);
    json.Add("all_read_cold_s", cold.all_read_s);
    json.Add("first_frame_ms", first_frame_ms);
    json.Add("words", static_cast<size_t>(words));
    json.Add("list_mean", list_mean);
    json.Add("prior_filter_median_ms", Percentile(passes[1].prior_ms, 0.5));
    json.Add("prior_words_median_ms", Percentile(passes[1].words_ms, 0.5));
    json.Add("prior_matching_median_ms", Percentile(passes[1].matching_ms, 0.5));
    json.Add("prior_pose_median_ms", Percentile(passes[1].pose_ms, 0.5));
    json.Add("build_only_s", build.seconds);
    json.Add("build_only_peak_rss_mb", build.peak_rss_mb);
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
  // Bytes per point (points in the margins counted per tile), per part.
  std::printf("\nbytes per point: file section / held by a server (after the index is built)\n");
  for (const Parts& row : parts) {
    std::printf("%-7s", row.city.c_str());
    for (const auto& [tag, bytes] : row.file) std::printf("  %s %.1f", tag.c_str(), bytes / row.points);
    std::printf("  |");
    for (const auto& [part, bytes] : row.held) std::printf("  %s %.1f", part.c_str(), bytes / row.points);
    std::printf("\n");
    json.Row("bytes_per_point");
    json.Add("city", row.city);
    for (const auto& [tag, bytes] : row.file) json.Add("file_" + tag, bytes / row.points);
    for (const auto& [part, bytes] : row.held) json.Add("held_" + part, bytes / row.points);
  }
  if (!flags.GetString("json").empty()) json.Write(flags.GetString("json"));
  if (!flags.GetString("plot").empty()) {
    PlotChart(flags.GetString("plot"), "rigloc-scale-bench: cities " + flags.GetString("cities") +
                                           ", sunny traversal, rig mode, tiles of " +
                                           std::to_string(static_cast<int>(flags.GetDouble("tile-size"))) + " m",
              "map points (per tile, margins counted; log axis)", /*log_x=*/true, {latency, compared});
    std::printf("wrote %s.png and .svg\n", flags.GetString("plot").c_str());
  }
  return 0;
}

}  // namespace
}  // namespace rigloc

int main(int argc, char** argv) {
  rigloc::KeepFreedMemoryForReuse();
  rigloc::LogToStderr();
  return rigloc::RunReportingInputErrors("rigloc-scale-bench", [&] { return rigloc::Run(argc, argv); });
}
