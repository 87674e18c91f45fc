// Word assignment: the integer kernel and the two-level search against exact assignment.
#include <gtest/gtest.h>

#include <random>

#include "core/cluster/kmeans.h"
#include "core/util/simd.h"
#include "core/vocabulary/vocabulary.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {

// SIFT-like integer descriptors around a few hundred cluster centres.
RowMatrixXf IntegerDescriptors(size_t n, std::mt19937_64& rng) {
  std::uniform_int_distribution<int> value(0, 120);
  std::normal_distribution<float> noise(0, 12);
  RowMatrixXf centres(300, 128);
  for (Eigen::Index i = 0; i < centres.size(); ++i) centres.data()[i] = static_cast<float>(value(rng));
  RowMatrixXf out(n, 128);
  std::uniform_int_distribution<int> pick(0, 299);
  for (size_t i = 0; i < n; ++i) {
    const int c = pick(rng);
    for (int k = 0; k < 128; ++k)
      out(i, k) = std::clamp(std::round(centres(c, k) + noise(rng)), 0.f, 255.f);
  }
  return out;
}

TEST(SimdTest, IntegerDotProductsAreExact) {
  std::mt19937_64 rng(test::TestSeed());
  std::uniform_int_distribution<int> value(-32000 / 256, 32000 / 256);
  for (size_t n : {size_t(1), size_t(3), size_t(4), size_t(9), size_t(64)}) {
    std::vector<int16_t> query(128), rows(128 * n);
    for (auto& v : query) v = static_cast<int16_t>(value(rng) * 2);
    for (auto& v : rows) v = static_cast<int16_t>(value(rng) * 2);
    std::vector<int32_t> out(n);
    DotProducts128I16(query.data(), rows.data(), n, out.data());
    for (size_t i = 0; i < n; ++i) {
      int32_t expected = 0;
      for (int k = 0; k < 128; ++k) expected += static_cast<int32_t>(query[k]) * rows[128 * i + k];
      EXPECT_EQ(out[i], expected) << "row " << i << " of " << n;
    }
  }
}

TEST(VocabularyTest, IntegerTwoLevelAgreesWithFloatTwoLevelAndExact) {
  std::mt19937_64 rng(test::TestSeed());
  const RowMatrixXf training = IntegerDescriptors(20000, rng);
  VocabularyOptions options;
  options.num_words = 512;
  options.kmeans_iterations = 6;
  options.assignment = WordAssignment::kTwoLevel;
  const Vocabulary float_vocabulary = Vocabulary::Train(training, options);
  const Vocabulary int_vocabulary(float_vocabulary.centroids(), 32, 16,
                                  WordAssignment::kTwoLevelInt16, options.coarse_candidates);
  const RowMatrixXf queries = IntegerDescriptors(3000, rng);
  std::vector<int> with_float(queries.rows()), with_int(queries.rows()), exact(queries.rows());
  float_vocabulary.Assign(queries.data(), queries.rows(), with_float.data());
  int_vocabulary.Assign(queries.data(), queries.rows(), with_int.data());
  AssignNearestExact(queries, float_vocabulary.centroids(), 1, exact.data());
  size_t agree = 0, int_exact = 0, float_exact = 0;
  for (Eigen::Index i = 0; i < queries.rows(); ++i) {
    agree += with_float[i] == with_int[i];
    int_exact += with_int[i] == exact[i];
    float_exact += with_float[i] == exact[i];
  }
  std::printf("int16 vs float two-level: %zu / %zu agree; exact recall int16 %zu, float %zu\n",
              agree, with_float.size(), int_exact, float_exact);
  EXPECT_GE(agree, with_float.size() * 99 / 100);
  EXPECT_GE(int_exact + with_float.size() / 100, float_exact);
  EXPECT_GE(int_exact, with_float.size() * 85 / 100);
  // A centroid is its own word.
  for (int w = 0; w < 512; w += 37) EXPECT_EQ(int_vocabulary.Assign(float_vocabulary.centroids().row(w).data()), w);
}

}  // namespace
}  // namespace rigloc
