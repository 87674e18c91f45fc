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

// The packed kernels in use (AVX-512 VNNI, AVX2 or portable) against plain integer sums, for
// row counts that leave partial blocks and query counts that leave partial groups of four.
TEST(SimdTest, PackedIntegerDistancesAreExact) {
  std::mt19937_64 rng(test::TestSeed());
  std::uniform_int_distribution<int> value(-2040, 2040), norm(0, 1 << 28);
  std::printf("packed kernel: %s\n", PackedKernelName());
  for (size_t n : {size_t(1), size_t(15), size_t(16), size_t(17), size_t(45), size_t(64)}) {
    for (size_t m : {size_t(1), size_t(3), size_t(4), size_t(7)}) {
      std::vector<int16_t> queries(128 * m), rows(128 * n);
      for (auto& v : queries) v = static_cast<int16_t>(value(rng));
      for (auto& v : rows) v = static_cast<int16_t>(value(rng));
      const std::vector<int16_t> packed = PackRowsI16(rows.data(), n);
      const size_t blocks = PackedBlocks(n), stride = blocks * kPackedBlockRows + 3;
      ASSERT_EQ(packed.size(), blocks * kPackedBlockRows * 128);
      std::vector<int32_t> norms(blocks * kPackedBlockRows);
      for (auto& v : norms) v = norm(rng);
      std::vector<const int16_t*> pointers(m);
      for (size_t q = 0; q < m; ++q) pointers[q] = queries.data() + 128 * (m - 1 - q);
      std::vector<int32_t> out(m * stride, -7);
      PackedDistancesI16(pointers.data(), m, packed.data(), norms.data(), blocks, out.data(), stride);
      for (size_t q = 0; q < m; ++q) {
        for (size_t j = 0; j < blocks * kPackedBlockRows; ++j) {
          int32_t dot = 0;
          if (j < n)
            for (int k = 0; k < 128; ++k) dot += static_cast<int32_t>(pointers[q][k]) * rows[128 * j + k];
          ASSERT_EQ(out[q * stride + j], norms[j] - 2 * dot) << "row " << j << " of " << n << ", query " << q;
        }
        EXPECT_EQ(out[q * stride + stride - 1], -7) << "wrote past the rows";
      }
    }
  }
}

TEST(SimdTest, ArgMinIsTheFirstSmallest) {
  for (size_t n : {size_t(1), size_t(7), size_t(8), size_t(9), size_t(33), size_t(45)}) {
    for (size_t at = 0; at < n; at += 3) {
      std::vector<int32_t> values(n, 1000);
      values[at] = -5;
      if (at + 2 < n) values[at + 2] = -5;  // a later equal does not win
      EXPECT_EQ(ArgMinI32(values.data(), n), at) << "n " << n;
    }
  }
}

TEST(SimdTest, SmallestKOrdersByValueThenIndex) {
  std::mt19937_64 rng(test::TestSeed());
  for (int range : {20, 1 << 20})  // many ties, few ties
  for (size_t n : {size_t(1), size_t(5), size_t(8), size_t(31), size_t(32), size_t(47), size_t(181)}) {
    for (size_t k : {size_t(1), size_t(3), size_t(4)}) {
      if (k > n) continue;
      std::uniform_int_distribution<int> value(-range, range);
      std::vector<int32_t> values(n);
      for (auto& v : values) v = value(rng);
      std::vector<int> order(n);
      for (size_t i = 0; i < n; ++i) order[i] = static_cast<int>(i);
      std::stable_sort(order.begin(), order.end(), [&](int a, int b) { return values[a] < values[b]; });
      std::vector<int> got(k);
      SmallestKI32(values.data(), n, k, got.data());
      EXPECT_EQ(got, std::vector<int>(order.begin(), order.begin() + k)) << "n " << n << " k " << k;
    }
  }
}

TEST(SimdTest, QuantizeRoundsClampsAndZeroesNan) {
  std::vector<float> values = {0.f, 0.0624f, 0.0625f, 0.1875f, -3.f, 254.99f, 255.f, 300.f,
                               std::nanf(""), 17.3f, 128.f, 1.5f, 2.5f, 99.9375f, 3.f, 4.f, 7.f, 200.06f};
  std::vector<int16_t> out(values.size());
  QuantizeI16(values.data(), values.size(), 8.f, out.data());
  const std::vector<int16_t> expected = {0, 0, 0, 2, 0, 2040, 2040, 2040, 0, 138, 1024, 12, 20, 800, 24, 32, 56, 1600};
  EXPECT_EQ(out, expected);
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
  // The batched search gives every descriptor the same word alone as in any batch.
  for (Eigen::Index i = 0; i < queries.rows(); i += 97)
    EXPECT_EQ(int_vocabulary.Assign(queries.row(i).data()), with_int[i]) << "descriptor " << i;
  std::vector<int> in_pieces(queries.rows());
  for (Eigen::Index begin = 0; begin < queries.rows(); begin += 1000)
    int_vocabulary.Assign(queries.row(begin).data(), std::min<Eigen::Index>(1000, queries.rows() - begin),
                          in_pieces.data() + begin);
  EXPECT_EQ(in_pieces, with_int);
  // A centroid is its own word.
  for (int w = 0; w < 512; w += 37) EXPECT_EQ(int_vocabulary.Assign(float_vocabulary.centroids().row(w).data()), w);
}

}  // namespace
}  // namespace rigloc
