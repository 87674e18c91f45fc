// Runs a fuzz target without libFuzzer (the replay tests in CTest, any compiler): its seeds, every
// prefix of each seed (or 512 evenly spaced ones), and deterministic mutations of them (bit flips,
// byte overwrites with 0 / 0xFF / random values, insertions and deletions, up to 8 per input);
// then any files given on the command line (crash reproducers). An exception other than the
// InputError the target accepts is a failure.
//
//   replay [--mutations N] [--seed S] [--write-seeds DIR] [FILE...]
#include <cstdio>
#include <cstring>
#include <exception>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "tests/fuzz/fuzz_support.h"

namespace {

bool Run(const std::string& input, const char* what, size_t index) {
  try {
    LLVMFuzzerTestOneInput(reinterpret_cast<const uint8_t*>(input.data()), input.size());
    return true;
  } catch (const std::exception& error) {
    std::fprintf(stderr, "FAIL: %s %zu (%zu bytes): %s\n", what, index, input.size(), error.what());
  } catch (...) {
    std::fprintf(stderr, "FAIL: %s %zu (%zu bytes): a non-standard exception\n", what, index,
                 input.size());
  }
  const std::string path = "replay-failure-" + std::to_string(index) + ".bin";
  std::ofstream(path, std::ios::binary).write(input.data(), input.size());
  std::fprintf(stderr, "      input written to %s\n", path.c_str());
  return false;
}

std::string Mutate(std::string input, std::mt19937_64& rng) {
  std::uniform_int_distribution<int> count(1, 8), kind(0, 5), byte(0, 255);
  for (int k = count(rng); k > 0; --k) {
    if (input.empty()) {
      input.push_back(static_cast<char>(byte(rng)));
      continue;
    }
    const size_t at = std::uniform_int_distribution<size_t>(0, input.size() - 1)(rng);
    switch (kind(rng)) {
      case 0: input[at] = static_cast<char>(input[at] ^ (1 << (byte(rng) % 8))); break;
      case 1: input[at] = 0; break;
      case 2: input[at] = static_cast<char>(0xFF); break;
      case 3: input[at] = static_cast<char>(byte(rng)); break;
      case 4: input.insert(input.begin() + at, static_cast<char>(byte(rng))); break;
      default: input.erase(input.begin() + at); break;
    }
  }
  return input;
}

}  // namespace

int main(int argc, char** argv) {
  size_t mutations = 3000;
  uint64_t seed = 1;
  std::string write_seeds;
  std::vector<std::string> files;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if ((arg == "--mutations" || arg == "--seed" || arg == "--write-seeds") && i + 1 < argc) {
      const std::string value = argv[++i];
      try {
        if (arg == "--mutations") mutations = std::stoull(value);
        else if (arg == "--seed") seed = std::stoull(value);
        else write_seeds = value;
      } catch (const std::exception&) {
        std::fprintf(stderr, "replay: %s needs a number, got '%s'\n", arg.c_str(), value.c_str());
        return 2;
      }
    } else if (arg.rfind("--", 0) == 0) {
      std::fprintf(stderr, "replay: unknown flag %s\nusage: %s [--mutations N] [--seed S] "
                           "[--write-seeds DIR] [FILE...]\n", arg.c_str(), argv[0]);
      return 2;
    } else {
      files.push_back(arg);
    }
  }
  const std::vector<std::string> seeds = RiglocFuzzSeeds();
  if (!write_seeds.empty()) {
    std::filesystem::create_directories(write_seeds);
    for (size_t k = 0; k < seeds.size(); ++k)
      std::ofstream(write_seeds + "/seed-" + std::to_string(k), std::ios::binary)
          .write(seeds[k].data(), seeds[k].size());
    std::printf("wrote %zu seeds to %s\n", seeds.size(), write_seeds.c_str());
    return 0;
  }
  bool ok = true;
  size_t runs = 0;
  for (size_t k = 0; k < seeds.size(); ++k) ok &= Run(seeds[k], "seed", k), ++runs;
  for (size_t k = 0; k < seeds.size(); ++k) {
    const std::string& s = seeds[k];
    const size_t step = std::max<size_t>(1, s.size() / 512);
    for (size_t length = 0; length < s.size(); length += step)
      ok &= Run(s.substr(0, length), "prefix", length), ++runs;
  }
  std::mt19937_64 rng(seed);
  for (size_t m = 0; m < mutations && !seeds.empty(); ++m)
    ok &= Run(Mutate(seeds[m % seeds.size()], rng), "mutation", m), ++runs;
  for (size_t k = 0; k < files.size(); ++k) {
    std::ifstream in(files[k], std::ios::binary);
    if (!in) {
      std::fprintf(stderr, "replay: cannot read %s\n", files[k].c_str());
      return 2;
    }
    ok &= Run(std::string(std::istreambuf_iterator<char>(in), {}), files[k].c_str(), k), ++runs;
  }
  std::printf("%zu inputs (%zu seeds, their prefixes, %zu mutations, %zu files): %s\n", runs,
              seeds.size(), mutations, files.size(), ok ? "all accepted or cleanly rejected" : "FAILURES");
  return ok ? 0 : 1;
}
