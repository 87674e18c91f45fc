#include <gtest/gtest.h>

#include <limits>
#include <random>

#include "core/pq/product_quantizer.h"
#include "core/util/error.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {

RowMatrixXf ClusteredData(size_t n, std::mt19937_64& rng) {
  std::normal_distribution<float> noise(0, 4);
  std::uniform_real_distribution<float> center(0, 100);
  RowMatrixXf centers(32, 128);
  for (Eigen::Index i = 0; i < centers.size(); ++i) centers.data()[i] = center(rng);
  RowMatrixXf data(n, 128);
  std::uniform_int_distribution<int> pick(0, 31);
  for (size_t i = 0; i < n; ++i) {
    data.row(i) = centers.row(pick(rng));
    for (int k = 0; k < 128; ++k) data(i, k) += noise(rng);
  }
  return data;
}

TEST(ProductQuantizerTest, DecodeIsCloserThanAnotherVector) {
  std::mt19937_64 rng(test::TestSeed());
  const RowMatrixXf data = ClusteredData(4000, rng);
  const ProductQuantizer pq = ProductQuantizer::Train(data, 16, 3, 2);
  EXPECT_EQ(pq.code_size(), 16);
  double error = 0, spread = 0;
  std::vector<uint8_t> code(16);
  std::vector<float> decoded(128);
  for (int i = 0; i < 500; ++i) {
    pq.Encode(data.row(i).data(), code.data());
    pq.Decode(code.data(), decoded.data());
    error += (Eigen::Map<const Eigen::RowVectorXf>(decoded.data(), 128) - data.row(i)).norm();
    spread += (data.row(i) - data.row(i + 500)).norm();
  }
  EXPECT_LT(error, 0.5 * spread) << "mean reconstruction error " << error / 500;
}

// Encode (over the transposed codebooks) picks, in every sub-space, the centroid a plain
// per-centroid search picks: the nearest, the first among equals.
TEST(ProductQuantizerTest, EncodeIsTheNearestCentroidPerSubspace) {
  std::mt19937_64 rng(test::TestSeed());
  const RowMatrixXf data = ClusteredData(3000, rng);
  for (int subspaces : {8, 16, 32}) {
    const ProductQuantizer pq = ProductQuantizer::Train(data, subspaces, 7, 2);
    const int d = pq.sub_dim();
    std::vector<uint8_t> code(subspaces);
    for (int i = 0; i < 300; ++i) {
      const float* x = data.row(i).data();
      pq.Encode(x, code.data());
      for (int m = 0; m < subspaces; ++m) {
        int best = 0;
        float best_distance = std::numeric_limits<float>::max();
        for (int k = 0; k < ProductQuantizer::kNumCentroids; ++k) {
          const float* c = pq.codebooks().data() + (static_cast<size_t>(m) * ProductQuantizer::kNumCentroids + k) * d;
          float distance = 0;
          for (int j = 0; j < d; ++j) distance += (x[m * d + j] - c[j]) * (x[m * d + j] - c[j]);
          if (distance < best_distance) {
            best_distance = distance;
            best = k;
          }
        }
        ASSERT_EQ(code[m], best) << "row " << i << ", sub-space " << m << " of " << subspaces;
      }
    }
  }
}

TEST(ProductQuantizerTest, AsymmetricDistanceEqualsDistanceToDecoded) {
  std::mt19937_64 rng(test::TestSeed());
  const RowMatrixXf data = ClusteredData(2000, rng);
  const ProductQuantizer pq = ProductQuantizer::Train(data, 8, 5, 2);
  std::vector<float> table(8 * 256), decoded(128);
  std::vector<uint8_t> code(8);
  for (int i = 0; i < 50; ++i) {
    const float* query = data.row(1000 + i).data();
    pq.ComputeDistanceTable(query, table.data());
    pq.Encode(data.row(i).data(), code.data());
    pq.Decode(code.data(), decoded.data());
    float expected = 0;
    for (int k = 0; k < 128; ++k) expected += (query[k] - decoded[k]) * (query[k] - decoded[k]);
    EXPECT_NEAR(pq.AsymmetricDistance(table.data(), code.data()), expected, 1e-3f * expected + 1e-3f);
  }
}

TEST(ProductQuantizerTest, NearestByCodeIsUsuallyTrueNearest) {
  std::mt19937_64 rng(test::TestSeed());
  const RowMatrixXf data = ClusteredData(3000, rng);
  const ProductQuantizer pq = ProductQuantizer::Train(data, 16, 7, 2);
  std::vector<uint8_t> codes(3000 * 16);
  for (int i = 0; i < 3000; ++i) pq.Encode(data.row(i).data(), codes.data() + i * 16);
  std::normal_distribution<float> noise(0, 1);
  std::vector<float> table(16 * 256);
  int hits = 0;
  for (int q = 0; q < 100; ++q) {
    Eigen::RowVectorXf query = data.row(q * 29);
    for (int k = 0; k < 128; ++k) query[k] += noise(rng);
    pq.ComputeDistanceTable(query.data(), table.data());
    int best = -1;
    float best_distance = 1e30f;
    for (int i = 0; i < 3000; ++i) {
      const float d = pq.AsymmetricDistance(table.data(), codes.data() + i * 16);
      if (d < best_distance) best_distance = d, best = i;
    }
    hits += best == q * 29;
  }
  EXPECT_GE(hits, 60);
}

TEST(ProductQuantizerTest, RejectsBadShapes) {
  RowMatrixXf data = RowMatrixXf::Random(300, 128);
  EXPECT_THROW(ProductQuantizer::Train(data, 7, 1, 1), InputError);  // 128 % 7 != 0
  RowMatrixXf few = RowMatrixXf::Random(100, 128);
  EXPECT_THROW(ProductQuantizer::Train(few, 16, 1, 1), InputError);  // < 256 samples
  EXPECT_THROW(ProductQuantizer(128, 16, std::vector<float>(10)), InputError);
}

}  // namespace
}  // namespace rigloc
