// Small statistics of measured values (latencies, errors), for the server's stats, the clients'
// reports and the evaluation.
#pragma once

#include <vector>

namespace rigloc {

// Linear interpolation between the closest ranks; `fraction` in [0, 1]; 0 for no values.
double Percentile(std::vector<double> values, double fraction);

}  // namespace rigloc
