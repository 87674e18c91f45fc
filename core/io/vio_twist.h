// The rig's twist at an instant from VIO motions (issue 22, exposure timing): the mean over a
// window of whole motions around it, so that the VIO's white noise averages out (one 30 Hz
// motion's 5 mm noise is 0.15 m/s of velocity; over 0.4 s, 0.04 m/s), expressed in the rig's
// frame at the instant (a turning rig's window chord points along its heading at the window's
// middle, turned into the rig's frame there).
#pragma once

#include <algorithm>
#include <cmath>
#include <iterator>
#include <optional>

#include "core/types/frame.h"

namespace rigloc {

namespace internal {

// start_from_tau over the motions [first, last] (contiguous), tau inside them; a motion cut
// by tau contributes its fraction (slerp, linear translation).
template <typename Iterator>
Rigid3d ComposeUntil(Iterator first, Iterator last, double tau) {
  Rigid3d start_from_tau;
  for (Iterator it = first; it != last; ++it) {
    const double duration = it->timestamp_curr - it->timestamp_prev;
    if (tau >= it->timestamp_curr) {
      start_from_tau = start_from_tau * it->prev_rig_from_curr_rig;
      continue;
    }
    const double f = duration > 0 ? std::max(0.0, (tau - it->timestamp_prev) / duration) : 0.0;
    const Rigid3d part(Eigen::Quaterniond::Identity().slerp(f, it->prev_rig_from_curr_rig.rotation),
                       f * it->prev_rig_from_curr_rig.translation);
    return start_from_tau * part;
  }
  return start_from_tau;
}

}  // namespace internal

// `motions`: VIO motions in time order (a vector or deque of VioMotion). nullopt when no motion
// without a gap lies within `half_window` seconds of `t`, or they span less than 10 ms.
template <typename Motions>
std::optional<RigTwist> VioTwistAt(const Motions& motions, double t, double half_window = 0.2) {
  // The first motion ending within the window (motions are in time order: a binary search, so
  // that a traversal's frames cost O(log n) each, not a scan of its VIO).
  auto first = std::partition_point(motions.begin(), motions.end(),
                                    [&](const VioMotion& m) { return m.timestamp_curr < t - half_window; });
  if (first == motions.end() || first->timestamp_prev > t + half_window) return std::nullopt;
  auto last = first;
  double variance_t = 0, variance_r = 0;
  while (last != motions.end() && last->timestamp_prev <= t + half_window &&
         (last == first || std::abs(last->timestamp_prev - std::prev(last)->timestamp_curr) <= 1e-6)) {
    variance_t += last->sigma_translation * last->sigma_translation;
    variance_r += last->sigma_rotation * last->sigma_rotation;
    ++last;
  }
  const double t0 = first->timestamp_prev, t1 = std::prev(last)->timestamp_curr;
  const double dt = t1 - t0;
  if (!(dt >= 0.01)) return std::nullopt;
  const Rigid3d start_from_end = internal::ComposeUntil(first, last, t1);
  const Rigid3d start_from_mid = internal::ComposeUntil(first, last, 0.5 * (t0 + t1));
  // The chord's mean velocity is the rig's at the window's middle, here in the start's frame;
  // under a constant twist the velocity in the rig's own frame is the same at every instant.
  const RigTwist mean = TwistOfMotion(start_from_end, dt);
  RigTwist twist;
  twist.angular_velocity = mean.angular_velocity;
  twist.velocity = start_from_mid.rotation.conjugate() * mean.velocity;
  twist.sigma_velocity = std::sqrt(variance_t) / dt;
  twist.sigma_angular_velocity = std::sqrt(variance_r) / dt;
  if (!twist.velocity.allFinite() || !twist.angular_velocity.allFinite()) return std::nullopt;
  return twist;
}

}  // namespace rigloc
