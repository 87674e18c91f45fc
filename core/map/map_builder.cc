#include "core/map/map_builder.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <tuple>
#include <numeric>
#include <random>
#include <unordered_map>

#include "core/io/binary_io.h"
#include "core/io/colmap_database.h"
#include "core/map/map_file.h"
#include "core/map/map_index.h"
#include "core/util/timer.h"
#include "core/io/colmap_model.h"
#include "core/util/crc32.h"
#include "core/util/error.h"
#include "core/util/parallel.h"
#include "core/util/progress.h"
#include "core/types/features.h"

namespace rigloc {

int WordsForMap(size_t num_points, size_t num_descriptors) {
  const double wanted = std::max(1.0, static_cast<double>(num_points) / kPointsPerWord);
  int words = 1 << static_cast<int>(std::lround(std::log2(wanted)));
  words = std::clamp(words, 16, 1 << 20);
  while (words > 2 && static_cast<size_t>(words) > num_descriptors) words /= 2;
  return words;
}

bool MapBuilderOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& name, long long value, const std::string& rule) {
    *error = name + " = " + std::to_string(value) + ". Violated constraint: " + rule;
    return false;
  };
  if (num_words != 0 && num_words < 2)
    return fail("num_words", num_words, "0 (sized to the map) or num_words >= 2");
  if (kmeans_iterations < 1) return fail("kmeans_iterations", kmeans_iterations, ">= 1");
  if (max_descriptors_per_point < 1)
    return fail("max_descriptors_per_point", max_descriptors_per_point, ">= 1");
  if (pq_subspaces < 1 || kDescriptorDim % pq_subspaces != 0)
    return fail("pq_subspaces", pq_subspaces, "divides 128");
  if (flann_checks < 1) return fail("flann_checks", flann_checks, ">= 1");
  if (coarse_candidates < 1) return fail("coarse_candidates", coarse_candidates, ">= 1");
  if (flann_branching < 2) return fail("flann_branching", flann_branching, ">= 2");
  if (num_threads < 1) return fail("num_threads", num_threads, ">= 1");
  if (stored_neighbors < 0) return fail("stored_neighbors", stored_neighbors, ">= 0");
  if (max_training_descriptors < static_cast<size_t>(std::max(num_words, 16)))
    return fail("max_training_descriptors", static_cast<long long>(max_training_descriptors),
                ">= num_words");
  return true;
}

namespace {

// The build's stages, in order (BuildMap). Each takes what the previous ones made.

// Stage 1: the model's images, in id order, into the map; their features from the database by
// name. Returns the features per map image; `image_index` maps COLMAP image ids to map images.
std::vector<FeatureSet> ReadImagesAndFeatures(const ColmapModel& model, const std::string& model_folder,
                                              const std::string& database_path, Map* map,
                                              std::unordered_map<uint32_t, uint32_t>* image_index) {
  const ColmapDatabase database = ColmapDatabase::OpenReadOnly(database_path);
  std::unordered_map<std::string, uint32_t> database_ids;
  for (const auto& image : database.ReadImages()) database_ids[image.name] = image.image_id;
  std::vector<FeatureSet> features;
  Progress progress("reading features", model.images.size());
  for (const auto& [image_id, image] : model.images) {
    const auto it = database_ids.find(image.name);
    RIGLOC_CHECK_INPUT(it != database_ids.end(), database_path, ": image '", image.name,
                       "' of the model ", model_folder, " is not in the database");
    FeatureSet image_features = database.ReadFeatures(it->second);
    RIGLOC_CHECK_INPUT(image_features.size() >= image.points2D.size(), database_path,
                       ": image '", image.name, "' has ", image_features.size(),
                       " keypoints but the model lists ", image.points2D.size());
    (*image_index)[image_id] = static_cast<uint32_t>(map->images.size());
    map->images.push_back({image_id, image.name, image.cam_from_world});
    features.push_back(std::move(image_features));
    progress.Update(map->images.size());
  }
  progress.Done();
  return features;
}

struct Observation {
  uint32_t image;
  uint32_t keypoint;
};

// Stage 2: the points with their co-visibility (the images that saw each) into the map, and per
// point the observations whose descriptors it keeps (at most max_descriptors_per_point, spread
// evenly over the track).
std::vector<std::vector<Observation>> AddPointsAndChooseObservations(
    const ColmapModel& model, const std::unordered_map<uint32_t, uint32_t>& image_index,
    int max_descriptors_per_point, Map* map) {
  std::vector<std::vector<Observation>> chosen;
  map->point_image_offsets.push_back(0);
  for (const auto& [point_id, point] : model.points3D) {
    if (point.track.empty()) continue;
    std::vector<uint32_t> images;
    std::vector<Observation> observations;
    for (const auto& element : point.track) {
      const uint32_t index = image_index.at(element.image_id);
      images.push_back(index);
      observations.push_back({index, element.point2D_idx});
    }
    std::sort(images.begin(), images.end());
    images.erase(std::unique(images.begin(), images.end()), images.end());
    map->point_images.insert(map->point_images.end(), images.begin(), images.end());
    map->point_image_offsets.push_back(static_cast<uint32_t>(map->point_images.size()));
    if (observations.size() > static_cast<size_t>(max_descriptors_per_point)) {
      std::vector<Observation> spread;
      const double step = static_cast<double>(observations.size()) / max_descriptors_per_point;
      for (int i = 0; i < max_descriptors_per_point; ++i)
        spread.push_back(observations[static_cast<size_t>(i * step)]);
      observations = std::move(spread);
    }
    chosen.push_back(std::move(observations));
    map->points_in_world.push_back(point.xyz);
    map->point_ids.push_back(point_id);
  }
  return chosen;
}

// Stage 3: the chosen descriptors as float rows, point by point in the order chosen.
RowMatrixXf GatherDescriptors(const std::vector<std::vector<Observation>>& chosen,
                              const std::vector<FeatureSet>& features) {
  size_t num_descriptors = 0;
  for (const auto& observations : chosen) num_descriptors += observations.size();
  RowMatrixXf descriptors(num_descriptors, kDescriptorDim);
  size_t row = 0;
  for (const auto& observations : chosen)
    for (const auto& obs : observations) {
      const uint8_t* d = features[obs.image].descriptors.data() + obs.keypoint * size_t{kDescriptorDim};
      for (int k = 0; k < kDescriptorDim; ++k) descriptors(row, k) = d[k];
      ++row;
    }
  return descriptors;
}

// A random subset of at most `limit` rows, drawn with `rng`.
RowMatrixXf SampleRows(const RowMatrixXf& rows, size_t limit, std::mt19937_64& rng) {
  std::vector<size_t> order(rows.rows());
  std::iota(order.begin(), order.end(), 0);
  std::shuffle(order.begin(), order.end(), rng);
  const size_t n = std::min<size_t>(rows.rows(), limit);
  RowMatrixXf sample(n, rows.cols());
  for (size_t i = 0; i < n; ++i) sample.row(i) = rows.row(order[i]);
  return sample;
}

// Stage 4: the vocabulary, trained on a sample of the descriptors.
Vocabulary TrainMapVocabulary(const RowMatrixXf& descriptors, int num_words,
                              const MapBuilderOptions& options, std::mt19937_64& rng) {
  const RowMatrixXf training = SampleRows(descriptors, options.max_training_descriptors, rng);
  spdlog::info("training vocabulary: {} words on {} descriptors", num_words, training.rows());
  VocabularyOptions vocabulary_options;
  vocabulary_options.num_words = num_words;
  vocabulary_options.kmeans_iterations = options.kmeans_iterations;
  vocabulary_options.seed = options.seed;
  vocabulary_options.num_threads = options.num_threads;
  vocabulary_options.flann_checks = options.flann_checks;
  vocabulary_options.flann_branching = options.flann_branching;
  vocabulary_options.assignment = options.assignment;
  vocabulary_options.coarse_candidates = options.coarse_candidates;
  return Vocabulary::Train(training, vocabulary_options);
}

// Stage 5: every descriptor's word.
std::vector<int> AssignWords(const Vocabulary& vocabulary, const RowMatrixXf& descriptors, int num_threads) {
  const size_t num_descriptors = descriptors.rows();
  std::vector<int> words(num_descriptors);
  Progress progress("assigning descriptors to words", num_descriptors);
  constexpr size_t kChunk = 4096;
  const size_t chunks = (num_descriptors + kChunk - 1) / kChunk;
  std::atomic<size_t> done{0};
  ParallelFor(chunks, num_threads, [&](size_t begin, size_t end) {
    for (size_t c = begin; c < end; ++c) {
      const size_t row = c * kChunk;
      const size_t n = std::min(kChunk, num_descriptors - row);
      vocabulary.Assign(descriptors.row(row).data(), n, words.data() + row);
      done += n;
      if (begin == 0) progress.Update(done.load());  // Progress is not thread-safe
    }
  });
  progress.Done();
  return words;
}

struct Entry {
  uint32_t word;
  uint32_t point;
};

// Stage 6: one entry per (word, point), its mean descriptor's residual to the word's centroid
// (the row of `residuals` with the entry's index).
std::vector<Entry> MeanEntries(const std::vector<std::vector<Observation>>& chosen,
                               const RowMatrixXf& descriptors, const std::vector<int>& words,
                               const Vocabulary& vocabulary, RowMatrixXf* residuals) {
  using Row = Eigen::Matrix<float, 1, kDescriptorDim>;
  std::vector<Entry> entries;
  std::vector<Row> rows;
  size_t row = 0;
  for (size_t p = 0; p < chosen.size(); ++p) {
    std::map<int, std::pair<Row, int>> sums;
    for (size_t i = 0; i < chosen[p].size(); ++i, ++row) {
      auto& [sum, count] = sums.try_emplace(words[row], Row::Zero(), 0).first->second;
      sum += descriptors.row(row);
      ++count;
    }
    for (const auto& [word, sum_count] : sums) {
      entries.push_back({static_cast<uint32_t>(word), static_cast<uint32_t>(p)});
      rows.push_back(sum_count.first / static_cast<float>(sum_count.second) - vocabulary.centroids().row(word));
    }
  }
  residuals->resize(rows.size(), kDescriptorDim);
  for (size_t i = 0; i < rows.size(); ++i) residuals->row(i) = rows[i];
  return entries;
}

// Stage 8: the inverted file, sorted by (word, point), with the entries' PQ codes.
void BuildInvertedFile(const std::vector<Entry>& entries, const RowMatrixXf& residuals,
                       int num_threads, Map* map) {
  std::vector<size_t> order(entries.size());
  std::iota(order.begin(), order.end(), 0);
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    return std::tie(entries[a].word, entries[a].point) < std::tie(entries[b].word, entries[b].point);
  });
  const size_t code_size = map->pq.code_size();
  map->word_offsets.assign(map->vocabulary.num_words() + 1, 0);
  map->entry_points.resize(entries.size());
  map->entry_codes.resize(entries.size() * code_size);
  ParallelFor(entries.size(), num_threads, [&](size_t begin, size_t end) {
    for (size_t i = begin; i < end; ++i) {
      map->entry_points[i] = entries[order[i]].point;
      map->pq.Encode(residuals.row(order[i]).data(), map->entry_codes.data() + i * code_size);
    }
  });
  for (const auto& entry : entries) ++map->word_offsets[entry.word + 1];
  std::partial_sum(map->word_offsets.begin(), map->word_offsets.end(), map->word_offsets.begin());
}

// Stage 9: what the map was built from and with (`rigloc map info` shows it).
void RecordBuild(const std::string& model_folder, const std::string& database_path, int num_words,
                 const MapBuilderOptions& options, Map* map) {
  auto& metadata = map->metadata;
  metadata["source.model"] = model_folder;
  metadata["source.database"] = database_path;
  metadata["build.num_words"] = std::to_string(num_words);
  metadata["build.num_words_rule"] =
      options.num_words > 0 ? "given" : "a word per " + std::to_string(kPointsPerWord) + " points";
  metadata["build.pq_subspaces"] = std::to_string(options.pq_subspaces);
  metadata["build.max_descriptors_per_point"] = std::to_string(options.max_descriptors_per_point);
  metadata["build.seed"] = std::to_string(options.seed);
  metadata["build.word_assignment"] =
      options.assignment == WordAssignment::kFlann
          ? "flann (" + std::to_string(options.flann_checks) + " checks)"
          : std::string(options.assignment == WordAssignment::kTwoLevelInt16 ? "two-level16" : "two-level") +
                " (" + std::to_string(options.coarse_candidates) + " coarse cells)";
  if (options.geodetic_origin) metadata["geo.origin"] = FormatGeodeticOrigin(*options.geodetic_origin);
}

// A tiled build's one vocabulary and quantizer (issue 18): trained on track descriptors from
// images drawn at random over the whole model (so from every part of the city), at most
// ceil(limit / images) from each image, the images' features read from the database. The number
// of images drawn is limit / 40 (40 descriptors from each), at least 1000, at most all of them.
SharedCodebooks TrainSharedCodebooks(const ColmapModel& model, const std::string& database_path, int num_words,
                                     const MapBuilderOptions& options, size_t* trained_on) {
  std::mt19937_64 rng(options.seed);
  std::vector<const ColmapImage*> images;
  for (const auto& [id, image] : model.images) images.push_back(&image);
  std::shuffle(images.begin(), images.end(), rng);
  const size_t limit = options.max_training_descriptors;
  const size_t drawn = std::min(images.size(), std::max<size_t>(1000, limit / 40));
  const size_t per_image = (limit + drawn - 1) / drawn;
  images.resize(drawn);
  const ColmapDatabase database = ColmapDatabase::OpenReadOnly(database_path);
  std::unordered_map<std::string, uint32_t> database_ids;
  for (const auto& image : database.ReadImages()) database_ids[image.name] = image.image_id;
  std::vector<std::array<uint8_t, kDescriptorDim>> rows;
  Progress progress("reading the shared vocabulary's descriptors", images.size());
  for (size_t i = 0; i < images.size() && rows.size() < limit; ++i) {
    const ColmapImage& image = *images[i];
    std::vector<uint32_t> tracked;
    for (size_t k = 0; k < image.points2D.size(); ++k)
      if (image.points2D[k].point3D_id != kInvalidPoint3DId) tracked.push_back(static_cast<uint32_t>(k));
    if (tracked.empty()) continue;
    const auto it = database_ids.find(image.name);
    RIGLOC_CHECK_INPUT(it != database_ids.end(), database_path, ": image '", image.name,
                       "' of the model is not in the database");
    const FeatureSet features = database.ReadFeatures(it->second);
    RIGLOC_CHECK_INPUT(features.size() >= image.points2D.size(), database_path, ": image '", image.name,
                       "' has ", features.size(), " keypoints but the model lists ", image.points2D.size());
    std::shuffle(tracked.begin(), tracked.end(), rng);
    tracked.resize(std::min(tracked.size(), per_image));
    for (uint32_t k : tracked) {
      rows.emplace_back();
      std::copy_n(features.descriptors.data() + k * size_t{kDescriptorDim}, kDescriptorDim, rows.back().data());
    }
    progress.Update(i + 1);
  }
  progress.Done();
  RIGLOC_CHECK_INPUT(rows.size() >= static_cast<size_t>(num_words), database_path, ": ", rows.size(),
                     " track descriptors are too few for a vocabulary of ", num_words, " words (use fewer words)");
  RowMatrixXf training(rows.size(), kDescriptorDim);
  for (size_t r = 0; r < rows.size(); ++r)
    for (int k = 0; k < kDescriptorDim; ++k) training(r, k) = rows[r][k];
  *trained_on = rows.size();
  std::mt19937_64 order(options.seed);  // SampleRows keeps every row, in an order of its own
  SharedCodebooks shared{TrainMapVocabulary(training, num_words, options, order), ProductQuantizer()};
  // The quantizer on the residuals of the same descriptors to their words (a map's entries are
  // means of up to max_descriptors_per_point descriptors; these are single ones).
  const std::vector<int> words = AssignWords(shared.vocabulary, training, options.num_threads);
  for (Eigen::Index r = 0; r < training.rows(); ++r) training.row(r) -= shared.vocabulary.centroids().row(words[r]);
  RIGLOC_CHECK_INPUT(std::min<size_t>(training.rows(), options.max_pq_training) >= ProductQuantizer::kNumCentroids,
                     database_path, ": only ", training.rows(), " track descriptors, too few to train the product quantizer");
  const RowMatrixXf pq_training = SampleRows(training, options.max_pq_training, order);
  spdlog::info("training product quantizer: {} sub-spaces on {} residuals", options.pq_subspaces, pq_training.rows());
  shared.pq = ProductQuantizer::Train(pq_training, options.pq_subspaces, options.seed, options.num_threads);
  return shared;
}

}  // namespace

Map BuildMap(const std::string& model_folder, const std::string& database_path,
             const MapBuilderOptions& options) {
  std::string error;
  RIGLOC_CHECK_INPUT(options.IsValid(&error), "map build options: ", error);
  const ColmapModel model = ReadColmapModel(model_folder);
  spdlog::info("read COLMAP model {}: {} images, {} points", model_folder, model.images.size(),
               model.points3D.size());
  return BuildMapFromModel(model, model_folder, database_path, options);
}

Map BuildMapFromModel(const ColmapModel& model, const std::string& model_folder,
                      const std::string& database_path, const MapBuilderOptions& options,
                      const SharedCodebooks* shared) {
  const Vocabulary* vocabulary = shared ? &shared->vocabulary : nullptr;
  std::string error;
  RIGLOC_CHECK_INPUT(options.IsValid(&error), "map build options: ", error);
  RIGLOC_CHECK_INPUT(!model.points3D.empty(), model_folder,
                     ": the model has no 3D points (triangulate first)");
  Map map;
  std::unordered_map<uint32_t, uint32_t> image_index;  // COLMAP image id -> index in map.images
  std::vector<FeatureSet> features =
      ReadImagesAndFeatures(model, model_folder, database_path, &map, &image_index);
  const std::vector<std::vector<Observation>> chosen =
      AddPointsAndChooseObservations(model, image_index, options.max_descriptors_per_point, &map);
  RowMatrixXf descriptors = GatherDescriptors(chosen, features);
  features.clear();
  const size_t num_points = map.points_in_world.size(), num_descriptors = descriptors.rows();
  spdlog::info("{} points, {} track descriptors used", num_points, num_descriptors);

  const int num_words = vocabulary ? static_cast<int>(vocabulary->num_words())
                        : options.num_words > 0 ? options.num_words
                                                : WordsForMap(num_points, num_descriptors);
  if (options.num_words == 0 && !vocabulary)
    spdlog::info("vocabulary sized to the map: {} words for {} points (a word per {} points, "
                 "nearest power of two; --words sets it)", num_words, num_points, kPointsPerWord);
  RIGLOC_CHECK_INPUT(vocabulary || num_descriptors >= static_cast<size_t>(num_words), model_folder, ": ",
                     num_descriptors, " descriptors are too few for ", num_words, " words (use fewer words)");
  std::mt19937_64 rng(options.seed);  // the vocabulary's sample, then the quantizer's
  map.vocabulary = vocabulary ? *vocabulary : TrainMapVocabulary(descriptors, num_words, options, rng);
  const std::vector<int> words = AssignWords(map.vocabulary, descriptors, options.num_threads);

  RowMatrixXf residuals;
  const std::vector<Entry> entries = MeanEntries(chosen, descriptors, words, map.vocabulary, &residuals);
  descriptors.resize(0, 0);
  spdlog::info("{} (word, point) entries, {:.2f} words per point", entries.size(),
               static_cast<double>(entries.size()) / std::max<size_t>(1, num_points));

  // Stage 7: the product quantizer, trained on a sample of the residuals (or the city's).
  if (shared) {
    map.pq = shared->pq;
  } else {
    RIGLOC_CHECK_INPUT(std::min(entries.size(), options.max_pq_training) >= ProductQuantizer::kNumCentroids,
                       model_folder, ": only ", std::min(entries.size(), options.max_pq_training),
                       " (word, point) entries, too few to train the product quantizer");
    const RowMatrixXf pq_training = SampleRows(residuals, options.max_pq_training, rng);
    spdlog::info("training product quantizer: {} sub-spaces on {} residuals", options.pq_subspaces,
                 pq_training.rows());
    map.pq = ProductQuantizer::Train(pq_training, options.pq_subspaces, options.seed, options.num_threads);
  }

  BuildInvertedFile(entries, residuals, options.num_threads, &map);
  RecordBuild(model_folder, database_path, num_words, options, &map);
  if (shared) map.metadata["build.num_words_rule"] = "shared by the city's tiles";
  if (shared) map.metadata["build.pq"] = "shared by the city's tiles";
  if (options.stored_neighbors > 0) {
    // Stage 8: the co-visible neighbours, stored so that loading the map does not search them.
    const Timer timer;
    StoreNeighbors(BuildMapIndex(map, options.stored_neighbors, options.num_threads), &map);
    spdlog::info("stored {} co-visible neighbours per point ({} in all) in {:.1f} s",
                 options.stored_neighbors, map.stored_neighbors.size(), timer.ElapsedMs() / 1000);
  }
  map.CheckConsistency("built map");
  return map;
}

TileIndex BuildTiledMap(const std::string& model_folder, const std::string& database_path,
                        const MapBuilderOptions& options, double tile_size, double margin,
                        const std::string& out_dir) {
  std::string error;
  RIGLOC_CHECK_INPUT(options.IsValid(&error), "map build options: ", error);
  TileIndex index;
  index.tile_size = tile_size;
  index.margin = margin;
  index.geodetic_origin = options.geodetic_origin;
  index.Check("map build --tile-size/--tile-margin");
  std::vector<std::pair<TileId, ColmapModel>> tiles;
  SharedCodebooks shared;
  {
    const ColmapModel model = ReadColmapModel(model_folder);
    spdlog::info("read COLMAP model {}: {} images, {} points", model_folder, model.images.size(),
                 model.points3D.size());
    RIGLOC_CHECK_INPUT(!model.points3D.empty(), model_folder, ": the model has no 3D points (triangulate first)");
    size_t uncovered = 0;
    tiles = CutIntoTiles(model, tile_size, margin, kMinTilePoints, &uncovered);
    if (uncovered > 0)
      spdlog::warn("{} of {} points are in no tile (their squares hold fewer than {} points and are "
                   "beyond the other tiles' margins)", uncovered, model.points3D.size(), kMinTilePoints);
    // One vocabulary for every tile, sized to the largest tile (a frame is matched against one
    // or two tiles, so it is a tile's lists that must stay short), trained once.
    if (options.shared_tile_codebooks) {
      size_t largest = 0;
      for (const auto& [id, tile_model] : tiles) largest = std::max(largest, tile_model.points3D.size());
      const int num_words =
          options.num_words > 0 ? options.num_words : WordsForMap(largest, options.max_training_descriptors);
      const Timer timer;
      size_t trained_on = 0;
      shared = TrainSharedCodebooks(model, database_path, num_words, options, &trained_on);
      spdlog::info("shared vocabulary and quantizer: {} words ({}) on {} descriptors, {:.1f} s", num_words,
                   options.num_words > 0 ? "given" : "sized to the largest tile, " + std::to_string(largest) + " points",
                   trained_on, timer.ElapsedMs() / 1000);
    }
  }
  std::filesystem::create_directories(out_dir);
  for (size_t k = 0; k < tiles.size(); ++k) {
    auto& [id, tile_model] = tiles[k];
    spdlog::info("tile {} ({} of {}): {} points, {} images", id.Name(), k + 1, tiles.size(),
                 tile_model.points3D.size(), tile_model.images.size());
    const Timer timer;
    Map map = BuildMapFromModel(tile_model, model_folder + " (tile " + id.Name() + ")", database_path, options,
                                options.shared_tile_codebooks ? &shared : nullptr);
    map.metadata["tile.id"] = id.Name();
    char square[160];
    std::snprintf(square, sizeof(square), "%.17g %.17g %.17g %.17g", index.SquareMin(id).x(),
                  index.SquareMin(id).y(), tile_size, margin);
    map.metadata["tile.square"] = square;  // min x, min y, size, margin
    const std::string bytes = SerializeMap(map);
    TileEntry entry;
    entry.id = id;
    entry.file = "tile_" + id.Name() + ".rlm";
    entry.num_points = map.num_points();
    entry.bytes = bytes.size();
    entry.crc32 = Crc32(0, bytes.data(), bytes.size());
    WriteFileAtomically((std::filesystem::path(out_dir) / entry.file).string(), bytes);
    index.tiles.push_back(entry);
    tile_model = ColmapModel();  // this tile's share of the model is no longer needed
    spdlog::info("tile {} written: {} points, {:.1f} MB, {:.1f} s", id.Name(), entry.num_points,
                 entry.bytes / 1e6, timer.ElapsedMs() / 1000);
  }
  WriteTileIndex((std::filesystem::path(out_dir) / kTileIndexName).string(), index);
  return index;
}

}  // namespace rigloc
