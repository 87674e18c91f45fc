#include "core/fusion/vio_buffer.h"

#include <algorithm>
#include <cmath>

#include "core/util/error.h"

namespace rigloc {

Rigid3d FractionOfMotion(const Rigid3d& prev_from_curr, double f) {
  return Rigid3d(Eigen::Quaterniond::Identity().slerp(f, prev_from_curr.rotation),
                 f * prev_from_curr.translation);
}

void VioBuffer::Check(const VioMotion& motion, const std::string& what) const {
  RIGLOC_CHECK_INPUT(std::isfinite(motion.timestamp_prev) && std::isfinite(motion.timestamp_curr),
                     what, ": timestamps must be finite");
  RIGLOC_CHECK_INPUT(motion.timestamp_curr > motion.timestamp_prev, what, ": timestamp_curr = ",
                     motion.timestamp_curr, " must be after timestamp_prev = ",
                     motion.timestamp_prev);
  RIGLOC_CHECK_INPUT(IsFiniteTransform(motion.prev_rig_from_curr_rig), what,
                     ": prev_rig_from_curr_rig is not a finite rigid transform");
  // Bounded: a sigma of 1e300 (or a rotation sigma of 1e6 rad) made the propagated covariance
  // non-finite, and the session's fused poses lost their covariance and its gate its distance
  // (NaN) until the window restarted. Beyond these a motion says nothing anyway.
  RIGLOC_CHECK_INPUT(std::isfinite(motion.sigma_translation) && motion.sigma_translation >= 0 &&
                         motion.sigma_translation <= kMaxVioSigmaTranslation,
                     what, ": sigma_translation_m = ", motion.sigma_translation, " must be within [0, ",
                     kMaxVioSigmaTranslation, "] m");
  RIGLOC_CHECK_INPUT(std::isfinite(motion.sigma_rotation) && motion.sigma_rotation >= 0 &&
                         motion.sigma_rotation <= kMaxVioSigmaRotation,
                     what, ": sigma_rotation_rad = ", motion.sigma_rotation, " must be within [0, pi]");
  if (!motions_.empty()) {
    const double latest = motions_.back().timestamp_curr;
    RIGLOC_CHECK_INPUT(motion.timestamp_prev >= latest - 1e-6, what, ": timestamp_prev = ",
                       motion.timestamp_prev, " is before the end of the previous motion (",
                       latest, "); VIO motions must arrive in time order");
  }
}

void VioBuffer::Add(const VioMotion& motion, const std::string& what) {
  Check(motion, what);
  VioMotion stored = motion;
  stored.prev_rig_from_curr_rig.rotation.normalize();
  motions_.push_back(stored);
}

void VioBuffer::Restore(const std::deque<VioMotion>& motions, const std::string& what) {
  motions_.clear();
  for (const VioMotion& motion : motions) {
    Check(motion, what);
    motions_.push_back(motion);  // as held (already normalized), so the state is bit for bit
  }
}

std::optional<IntegratedMotion> VioBuffer::Integrate(double t0, double t1, double tolerance) const {
  if (!(t1 >= t0) || motions_.empty()) return std::nullopt;
  IntegratedMotion result;
  if (t1 - t0 <= tolerance) {
    // Inside the covered span an empty interval is the identity.
    if (t0 < motions_.front().timestamp_prev - tolerance || t0 > latest_time() + tolerance)
      return std::nullopt;
    return result;
  }
  // First motion that ends after t0.
  auto it = std::upper_bound(motions_.begin(), motions_.end(), t0 + tolerance,
                             [](double t, const VioMotion& m) { return t < m.timestamp_curr; });
  if (it == motions_.end() || it->timestamp_prev > t0 + tolerance) return std::nullopt;
  double covered_until = t0;
  double variance_t = 0, variance_r = 0;
  for (; it != motions_.end() && covered_until < t1 - tolerance; ++it) {
    if (it->timestamp_prev > covered_until + tolerance) return std::nullopt;  // a gap
    const double duration = it->timestamp_curr - it->timestamp_prev;
    const double a = std::max(0.0, (covered_until - it->timestamp_prev) / duration);
    const double b = std::min(1.0, (t1 - it->timestamp_prev) / duration);
    if (b <= a) continue;
    // The part [a, b] of the motion: fraction(a)^-1 * fraction(b).
    const Rigid3d part = a <= 0 && b >= 1
                             ? it->prev_rig_from_curr_rig
                             : FractionOfMotion(it->prev_rig_from_curr_rig, a).Inverse() *
                                   FractionOfMotion(it->prev_rig_from_curr_rig, b);
    result.start_from_end = result.start_from_end * part;
    result.distance += part.translation.norm();
    variance_t += (b - a) * it->sigma_translation * it->sigma_translation;
    variance_r += (b - a) * it->sigma_rotation * it->sigma_rotation;
    covered_until = it->timestamp_prev + b * duration;
  }
  if (covered_until < t1 - tolerance) return std::nullopt;
  result.sigma_translation = std::sqrt(variance_t);
  result.sigma_rotation = std::sqrt(variance_r);
  return result;
}

void VioBuffer::DropBefore(double t) {
  while (!motions_.empty() && motions_.front().timestamp_curr < t) motions_.pop_front();
}

}  // namespace rigloc
