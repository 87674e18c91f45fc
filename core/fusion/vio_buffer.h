// A time-ordered buffer of VIO relative motions (prev_rig_from_curr_rig over [t_prev, t_curr]),
// integrated between any two instants for the fusion's relative-pose factors (Geppert et al.
// 2019, "Pose fusion with VIO", eq. 2, the Sigma_0 term).
//
// Integration composes the motions; a motion that is only partly inside the interval contributes
// the matching fraction (slerp of its rotation, linear part of its translation). Noise is
// per-axis and independent per motion, so variances add (a fraction f of a motion contributes f
// of its variance); the coupling of rotation noise into later translation is neglected.
#pragma once

#include <deque>
#include <optional>

#include "core/geometry/rigid3.h"
#include "core/io/query_format.h"

namespace rigloc {

struct IntegratedMotion {
  Rigid3d start_from_end;        // rig at the interval's start from rig at its end
  double sigma_translation = 0;  // metres, per axis
  double sigma_rotation = 0;     // radians, per axis
  double distance = 0;           // path length, metres
};

// The largest white-noise sigmas a VIO motion may state (per axis): 1 km and pi rad.
inline constexpr double kMaxVioSigmaTranslation = 1000;
inline constexpr double kMaxVioSigmaRotation = 3.14159265358979323846;

class VioBuffer {
 public:
  // Throws InputError (naming `what` and the field) for a non-finite or non-positive interval,
  // a non-finite motion, a sigma that is not finite or outside [0, kMaxVioSigma*], or a motion
  // that starts before the previous one ended (out of order).
  // A motion starting after the previous one ended leaves a gap, across which nothing integrates.
  void Add(const VioMotion& motion, const std::string& what);

  // The motion from t0 to t1 (t0 <= t1). nullopt when [t0, t1] is not covered without gaps
  // (within `tolerance` seconds).
  std::optional<IntegratedMotion> Integrate(double t0, double t1, double tolerance = 1e-6) const;

  // Forgets motions that end before t.
  void DropBefore(double t);
  void PopOldest() { motions_.pop_front(); }

  bool empty() const { return motions_.empty(); }
  double latest_time() const { return motions_.empty() ? 0 : motions_.back().timestamp_curr; }
  size_t size() const { return motions_.size(); }
  // The motions held, oldest first (a session snapshot's), and their restoration. Restore
  // re-checks each motion as Add does (throws InputError naming `what`).
  const std::deque<VioMotion>& motions() const { return motions_; }
  void Restore(const std::deque<VioMotion>& motions, const std::string& what);

 private:
  void Check(const VioMotion& motion, const std::string& what) const;
  std::deque<VioMotion> motions_;
};

// The fraction `f` in [0, 1] of a motion (slerp from identity, translation scaled).
Rigid3d FractionOfMotion(const Rigid3d& prev_from_curr, double f);

}  // namespace rigloc
