// Kernel costs (Google Benchmark): word assignment, PQ distance tables and scans, minimal solvers.
// Run: build/bench/rigloc-kernels
#include <benchmark/benchmark.h>

#include <random>

#include "core/cluster/kmeans.h"
#include "core/fusion/sliding_window.h"
#include "core/pose/generalized_absolute_pose.h"
#include "core/pose/pose_ambiguity.h"
#include "core/prior/pose_prior.h"
#include "core/sim/world.h"
#include "core/pq/product_quantizer.h"
#include "core/util/parallel.h"
#include "core/util/simd.h"
#include "core/vocabulary/vocabulary.h"
#include "core/util/logging.h"

namespace rigloc {
namespace {

RowMatrixXf Clustered(size_t n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::lognormal_distribution<float> component(0, 0.9f);
  std::normal_distribution<float> noise(0, 16);
  RowMatrixXf centers(300, 128);
  for (Eigen::Index i = 0; i < centers.size(); ++i) centers.data()[i] = component(rng);
  centers = (centers.array().colwise() * (512 / centers.rowwise().norm().array())).matrix();
  RowMatrixXf data(n, 128);
  std::uniform_int_distribution<int> pick(0, 299);
  for (size_t i = 0; i < n; ++i)
    for (int k = 0; k < 128; ++k)
      data(i, k) = std::clamp(std::round(centers(pick(rng), k) + noise(rng)), 0.f, 255.f);  // uint8, as SIFT
  return data;
}

const Vocabulary& TestVocabulary(int words) {
  static std::map<int, Vocabulary> cache;
  auto it = cache.find(words);
  if (it == cache.end()) {
    VocabularyOptions options;
    options.num_words = words;
    options.kmeans_iterations = 5;
    options.num_threads = 2;
    it = cache.emplace(words, Vocabulary::Train(Clustered(20 * words, 1), options)).first;
  }
  return it->second;
}

// Runs the assignment in the benchmark loop and reports agreement with exact search.
void MeasureAssignment(benchmark::State& state, const Vocabulary& vocabulary) {
  const RowMatrixXf queries = Clustered(1000, 2);
  std::vector<int> words(queries.rows()), exact(queries.rows());
  AssignNearestExact(queries, vocabulary.centroids(), 1, exact.data());
  for (auto _ : state) vocabulary.Assign(queries.data(), queries.rows(), words.data());
  size_t same = 0;
  for (size_t i = 0; i < words.size(); ++i) same += words[i] == exact[i];
  state.counters["exact_recall"] = static_cast<double>(same) / words.size();
  state.SetItemsProcessed(state.iterations() * queries.rows());
}

void BM_AssignWordFlann(benchmark::State& state) {
  const Vocabulary& base = TestVocabulary(static_cast<int>(state.range(0)));
  const Vocabulary vocabulary(base.centroids(), static_cast<int>(state.range(1)), 16);
  MeasureAssignment(state, vocabulary);
}
BENCHMARK(BM_AssignWordFlann)->Args({2048, 16})->Args({2048, 32})->Args({16384, 32});

void BM_AssignWordExact(benchmark::State& state) {
  const Vocabulary& vocabulary = TestVocabulary(static_cast<int>(state.range(0)));
  const RowMatrixXf queries = Clustered(1000, 2);
  std::vector<int> words(queries.rows());
  for (auto _ : state) AssignNearestExact(queries, vocabulary.centroids(), 1, words.data());
  state.SetItemsProcessed(state.iterations() * queries.rows());
}
BENCHMARK(BM_AssignWordExact)->Arg(2048);

void BM_AssignWordTwoLevel(benchmark::State& state) {
  const Vocabulary& base = TestVocabulary(static_cast<int>(state.range(0)));
  const Vocabulary vocabulary(base.centroids(), 32, 16, WordAssignment::kTwoLevel,
                              static_cast<int>(state.range(1)));
  MeasureAssignment(state, vocabulary);
}
BENCHMARK(BM_AssignWordTwoLevel)->Args({2048, 2})->Args({2048, 3})->Args({2048, 5})->Args({16384, 3});

void BM_AssignWordTwoLevelInt16(benchmark::State& state) {
  const Vocabulary& base = TestVocabulary(static_cast<int>(state.range(0)));
  const Vocabulary vocabulary(base.centroids(), 32, 16, WordAssignment::kTwoLevelInt16,
                              static_cast<int>(state.range(1)));
  MeasureAssignment(state, vocabulary);
}
BENCHMARK(BM_AssignWordTwoLevelInt16)->Args({2048, 3})->Args({2048, 4})->Args({16384, 3})->Args({16384, 4});

// A frame's word assignment as PrepareFrame runs it (core/matching/prepared_frame.cc): n
// descriptors in chunks of >= 256, at most 4 per thread, on PooledParallelFor with `threads`;
// ->Threads(2): two such calls at once, as a server's two workers make them.
void BM_PooledAssign(benchmark::State& state) {
  const Vocabulary& base = TestVocabulary(16384);
  static const Vocabulary vocabulary(base.centroids(), 32, 16, WordAssignment::kTwoLevelInt16, 3);
  const size_t n = static_cast<size_t>(state.range(0));
  const int threads = static_cast<int>(state.range(1));
  const RowMatrixXf queries = Clustered(n, 4 + state.thread_index());
  std::vector<int> words(n);
  const size_t chunks = std::min<size_t>(n / 256, 4 * threads);
  for (auto _ : state)
    PooledParallelFor(n, threads, chunks, [&](size_t begin, size_t end) {
      vocabulary.Assign(queries.row(begin).data(), end - begin, words.data() + begin);
    });
  state.SetItemsProcessed(state.iterations() * n);
}
BENCHMARK(BM_PooledAssign)->ArgNames({"n", "threads"})->Args({1000, 1})->Args({1000, 2})
    ->Args({6000, 1})->Args({6000, 2})->UseRealTime()->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_PooledAssign)->ArgNames({"n", "threads"})->Args({6000, 2})->Threads(2)->UseRealTime()
    ->Unit(benchmark::kMicrosecond);

void BM_PqTableAndScan(benchmark::State& state) {
  const RowMatrixXf data = Clustered(5000, 3);
  const ProductQuantizer pq = ProductQuantizer::Train(data, 16, 1, 2);
  const size_t list = static_cast<size_t>(state.range(0));
  std::vector<uint8_t> codes(list * 16);
  for (size_t i = 0; i < list; ++i) pq.Encode(data.row(i).data(), codes.data() + 16 * i);
  std::vector<float> table(16 * 256);
  size_t q = 0;
  for (auto _ : state) {
    pq.ComputeDistanceTable(data.row(4000 + (q++ % 1000)).data(), table.data());
    float best = 1e30f;
    for (size_t i = 0; i < list; ++i) best = std::min(best, pq.AsymmetricDistance(table.data(), codes.data() + 16 * i));
    benchmark::DoNotOptimize(best);
  }
}
BENCHMARK(BM_PqTableAndScan)->Arg(20)->Arg(200);

void BM_MinimalSolver(benchmark::State& state) {
  const bool central = state.range(0) == 1;
  std::vector<Rigid3d> cams_from_rig = {Rigid3d()};
  if (!central) {
    cams_from_rig.push_back(Rigid3d(Eigen::Quaterniond(Eigen::AngleAxisd(1.5, Eigen::Vector3d::UnitY())), {0.5, 0, 0}));
    cams_from_rig.push_back(Rigid3d(Eigen::Quaterniond(Eigen::AngleAxisd(-1.5, Eigen::Vector3d::UnitY())), {-0.5, 0, 0}));
  }
  RigCorrespondence c[3];
  for (int k = 0; k < 3; ++k) {
    c[k].camera = central ? 0 : k;
    const double x[3] = {-2.0, 1.5, 0.5}, y[3] = {1.0, -0.5, 2.0};
    c[k].point_in_world = Eigen::Vector3d(x[k], y[k], 10 + 3 * k);
    const Eigen::Vector3d in_cam = cams_from_rig[c[k].camera] * c[k].point_in_world;
    c[k].ray_in_cam = in_cam.normalized();
  }
  const RigCorrespondence* sample[3] = {&c[0], &c[1], &c[2]};
  for (auto _ : state) benchmark::DoNotOptimize(SolveMinimal(cams_from_rig, sample, central));
}
BENCHMARK(BM_MinimalSolver)->Arg(1)->Arg(0)->ArgNames({"central"});

// N inlier rays of a 3-camera rig (0.05 deg noise) at a known pose.
struct RigRaysProblem {
  std::vector<Rigid3d> cams_from_rig;
  Rigid3d rig_from_world;
  std::vector<RigCorrespondence> correspondences;
};

RigRaysProblem MakeRigRaysProblem(size_t n) {
  RigRaysProblem problem;
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-1, 1), depth(3, 40);
  std::normal_distribution<double> noise(0, 0.05 * M_PI / 180);
  for (int c = 0; c < 3; ++c)
    problem.cams_from_rig.push_back(
        Rigid3d(Eigen::Quaterniond(Eigen::AngleAxisd(2 * M_PI * c / 3, Eigen::Vector3d::UnitY())),
                Eigen::Vector3d(0.3 * c, 0, 0)));
  problem.rig_from_world = Rigid3d(Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ())),
                                   Eigen::Vector3d(2, -1, 5));
  problem.correspondences.resize(n);
  for (size_t i = 0; i < n; ++i) {
    RigCorrespondence& c = problem.correspondences[i];
    c.camera = static_cast<uint32_t>(i % 3);
    const Eigen::Vector3d ray = Eigen::Vector3d(0.5 * u(rng), 0.5 * u(rng), 1).normalized();
    c.point_in_world =
        (problem.cams_from_rig[c.camera] * problem.rig_from_world).Inverse() * (depth(rng) * ray);
    c.ray_in_cam = (ray + Eigen::Vector3d(noise(rng), noise(rng), noise(rng))).normalized();
  }
  return problem;
}

// Pose refinement on N inlier rays of that rig, from a pose 1 deg and 0.2 m off, as the
// localizer runs it after RANSAC.
void BM_RefineRigPose(benchmark::State& state) {
  const size_t n = static_cast<size_t>(state.range(0));
  const RigRaysProblem problem = MakeRigRaysProblem(n);
  const Rigid3d start(Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 180, Eigen::Vector3d::UnitX())) *
                          problem.rig_from_world.rotation,
                      problem.rig_from_world.translation + Eigen::Vector3d(0.2, 0, 0));
  const std::vector<char> mask(n, 1);
  for (auto _ : state)
    benchmark::DoNotOptimize(RefineRigPose(problem.cams_from_rig, problem.correspondences, mask, start, 0.005));
}
BENCHMARK(BM_RefineRigPose)->Arg(50)->Arg(200)->Arg(1000)->Unit(benchmark::kMicrosecond);

// The ambiguity probe (core/pose/pose_ambiguity.h) on N inliers of the same rig and noise, at
// a refined pose (the localizer's final check) and at a hypothesis to refine first (rig mode's
// early acceptance).
void BM_AmbiguityProbe(benchmark::State& state) {
  const size_t n = static_cast<size_t>(state.range(0));
  const bool refine_estimate = state.range(1) != 0;
  const RigRaysProblem problem = MakeRigRaysProblem(n);
  const std::vector<char> mask(n, 1);
  const AmbiguityOptions options;
  for (auto _ : state)
    benchmark::DoNotOptimize(ProbePoseAmbiguity(problem.cams_from_rig, problem.correspondences, mask,
                                                problem.rig_from_world, 0.005, refine_estimate, options));
}
BENCHMARK(BM_AmbiguityProbe)->ArgNames({"n", "refine"})->Args({50, 0})->Args({200, 0})->Args({200, 1})
    ->Args({1000, 0})->Unit(benchmark::kMicrosecond);

// A sliding-window solve as a session runs it: 10 nodes 1 s apart on a 10 m/s straight, each
// with 200 rays over 3 cameras, VIO links between them; with and without the newest node's
// marginal covariance (SlidingWindowOptions::compute_covariance).
void BM_WindowSolve(benchmark::State& state) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(-1, 1), depth(5, 40);
  std::normal_distribution<double> noise(0, 0.7 / 300);
  RigCalibration rig;
  for (int c = 0; c < 3; ++c) {
    RigCamera camera;
    camera.name = "cam" + std::to_string(c);
    camera.camera.model = CameraModelId::kPinhole;
    camera.camera.width = 640;
    camera.camera.height = 480;
    camera.camera.params = {300, 300, 320, 240};
    camera.cam_from_rig = Rigid3d(Eigen::Quaterniond(Eigen::AngleAxisd(2 * M_PI * c / 3, Eigen::Vector3d::UnitY())),
                                  Eigen::Vector3d(0.3 * c, 0, 0));
    rig.cameras.push_back(camera);
  }
  SlidingWindowOptions options;
  options.compute_covariance = state.range(0) != 0;
  SlidingWindow window(rig, options);
  for (int k = 0; k < 10; ++k) {
    const Rigid3d world_from_rig(Eigen::Quaterniond::Identity(), Eigen::Vector3d(10.0 * k, 0, 0));
    std::vector<RayObservation> rays;
    for (int i = 0; i < 200; ++i) {
      RayObservation o;
      o.camera = static_cast<uint32_t>(i % 3);
      const Eigen::Vector3d ray = Eigen::Vector3d(0.5 * u(rng), 0.5 * u(rng), 1).normalized();
      o.point_in_world = world_from_rig * rig.cameras[o.camera].cam_from_rig.Inverse() * (depth(rng) * ray);
      o.ray_in_cam = (ray + Eigen::Vector3d(noise(rng), noise(rng), 0)).normalized();
      rays.push_back(o);
    }
    IntegratedMotion motion;
    motion.start_from_end = Rigid3d(Eigen::Quaterniond::Identity(), Eigen::Vector3d(10, 0, 0));
    motion.sigma_translation = 0.03;
    motion.sigma_rotation = 1e-3;
    motion.distance = 10;
    window.AddNode(k, world_from_rig.Inverse(), std::move(rays), motion);
  }
  for (auto _ : state) benchmark::DoNotOptimize(window.Optimize());
}
BENCHMARK(BM_WindowSolve)->Arg(0)->Arg(1)->ArgNames({"covariance"})->Unit(benchmark::kMicrosecond);

// Pose-prior pre-selection on a large map: grid query around the prior plus the per-frame setup.
void BM_PriorPreselection(benchmark::State& state) {
  static Map map;
  static PointGrid2D grid;
  if (map.points_in_world.size() != static_cast<size_t>(state.range(0))) {
    std::mt19937_64 rng(9);
    std::uniform_real_distribution<double> u(-5000, 5000);  // a 10 km x 10 km city
    map.points_in_world.resize(state.range(0));
    for (auto& p : map.points_in_world) p = {u(rng), u(rng), 0};
    grid = PointGrid2D(map.points_in_world, 25);
  }
  const RigCalibration rig = MakeRig(SimOptions());
  PosePrior prior;
  size_t candidates = 0;
  for (auto _ : state) {
    const PriorFilter filter(map, grid, rig, prior, PriorFilterOptions());
    candidates = filter.num_candidates();
    benchmark::DoNotOptimize(candidates);
  }
  state.counters["candidates"] = static_cast<double>(candidates);
}
BENCHMARK(BM_PriorPreselection)->Arg(100000)->Arg(1000000)->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace rigloc

// The kernels chosen for this CPU (RIGLOC_SIMD caps them) head the output.
int main(int argc, char** argv) {
  rigloc::LogToStderr();
  benchmark::AddCustomContext("rigloc_packed_kernel", rigloc::PackedKernelName());
  benchmark::AddCustomContext("rigloc_float_kernel", rigloc::FloatKernelName());
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
