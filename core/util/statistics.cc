#include "core/util/statistics.h"

#include <algorithm>
#include <cmath>

namespace rigloc {

double Percentile(std::vector<double> values, double fraction) {
  if (values.empty()) return 0;
  std::sort(values.begin(), values.end());
  const double position = fraction * (values.size() - 1);
  const size_t lower = static_cast<size_t>(std::floor(position));
  const size_t upper = std::min(values.size() - 1, lower + 1);
  return values[lower] + (position - lower) * (values[upper] - values[lower]);
}

}  // namespace rigloc
