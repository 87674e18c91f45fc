// The rig mode's hand-off between matching and pose estimation (Geppert et al. 2019: "matching
// run in parallel with an iterative RANSAC"): batches of matches made by `produce` are handed
// to `consume`, which returns true once it accepted a pose; then production stops.
//   RunPipelined: `produce` on the calling thread, `consume` on a second thread; each side
//     spins briefly before it sleeps (a batch takes ~10-20 us to make or to consume, about what a
//     condition variable's wake-up costs here); what waits is merged into one batch for the
//     consumer, and the producer stays at most two batches ahead (back-pressure), so it does not
//     run far past the point where a pose gets accepted.
//   RunInterleaved: both on the calling thread, one batch after the other; deterministic, and
//     polls `cancelled` between batches.
// Both append every batch produced to `produced`, in order (the consumer may not have seen the
// last ones when it accepted).
#pragma once

#include <functional>
#include <vector>

#include "core/matching/exhaustive_matcher.h"

namespace rigloc {

using ProduceBatch = std::function<bool(std::vector<Match2D3D>* batch)>;  // false: no more
using ConsumeBatch = std::function<bool(const std::vector<Match2D3D>& batch)>;  // true: accepted

void RunPipelined(const ProduceBatch& produce, const ConsumeBatch& consume,
                  std::vector<Match2D3D>* produced);
// False when `cancelled` returned true (then production stopped).
bool RunInterleaved(const ProduceBatch& produce, const ConsumeBatch& consume,
                    const std::function<bool()>& cancelled, std::vector<Match2D3D>* produced);

}  // namespace rigloc
