// COLMAP model readers (core/io/colmap_model.h) on arbitrary files. The input is the three files
// one after the other, separated by "\n#=#\n"; its first byte chooses text (even) or binary
// (odd) and is not part of the files.
#include <filesystem>

#include "core/io/colmap_model.h"
#include "core/io/binary_io.h"
#include "core/util/error.h"
#include "tests/fuzz/fuzz_support.h"

namespace {

const char* const kSeparator = "\n#=#\n";

std::vector<std::string> Split(const std::string& bytes) {
  std::vector<std::string> parts;
  size_t begin = 0;
  while (parts.size() < 2) {
    const size_t end = bytes.find(kSeparator, begin);
    if (end == std::string::npos) break;
    parts.push_back(bytes.substr(begin, end - begin));
    begin = end + std::string(kSeparator).size();
  }
  parts.push_back(bytes.substr(begin));
  parts.resize(3);
  return parts;
}

// The tiny world's model cut to its first `images` images and the points they see.
rigloc::ColmapModel SmallModel(size_t images) {
  const rigloc::ColmapModel& full = rigloc::fuzz::GetTinyWorld().world.model;
  rigloc::ColmapModel model;
  model.cameras = full.cameras;
  for (const auto& [id, image] : full.images) {
    if (model.images.size() >= images) break;
    model.images[id] = image;
  }
  for (const auto& [id, point] : full.points3D) {
    rigloc::ColmapPoint3D kept = point;
    kept.track.clear();
    for (const auto& element : point.track)
      if (model.images.count(element.image_id)) kept.track.push_back(element);
    if (!kept.track.empty()) model.points3D[id] = kept;
  }
  for (auto& [id, image] : model.images)
    for (auto& observation : image.points2D)
      if (observation.point3D_id >= 0 && !model.points3D.count(observation.point3D_id))
        observation.point3D_id = -1;
  return model;
}

}  // namespace

std::vector<std::string> RiglocFuzzSeeds() {
  std::vector<std::string> seeds;
  const rigloc::ColmapModel model = SmallModel(2);
  for (bool binary : {false, true}) {
    const std::string folder = rigloc::fuzz::ScratchFolder("seed-model");
    const char* const ext = binary ? ".bin" : ".txt";
    binary ? rigloc::WriteColmapModelBinary(model, folder) : rigloc::WriteColmapModelText(model, folder);
    std::string seed(1, binary ? '\1' : '\0');
    for (const char* name : {"cameras", "images", "points3D"}) {
      if (seed.size() > 1) seed += kSeparator;
      seed += rigloc::ReadFileBytes(folder + "/" + name + ext);
    }
    seeds.push_back(seed);
  }
  return seeds;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const bool binary = data[0] & 1;
  const std::vector<std::string> files =
      Split(std::string(reinterpret_cast<const char*>(data) + 1, size - 1));
  static const std::string folder = rigloc::fuzz::ScratchFolder("model");  // files overwritten
  const char* const ext = binary ? ".bin" : ".txt";
  const char* const names[3] = {"cameras", "images", "points3D"};
  for (int k = 0; k < 3; ++k)
    rigloc::fuzz::ScratchFile(std::string("model/") + names[k] + ext, files[k]);
  try {
    binary ? rigloc::ReadColmapModelBinary(folder) : rigloc::ReadColmapModelText(folder);
  } catch (const rigloc::InputError&) {
  }
  return 0;
}
