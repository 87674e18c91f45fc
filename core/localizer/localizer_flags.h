// The localizer's flags that rigloc-server and rigloc localize share, declared and read in one
// place: --inlier-threshold-px, --ratio, --camera-check, --guided-refinement,
// --calibration-sigma-m, --calibration-sigma-deg.
#pragma once

#include "core/localizer/localizer.h"
#include "core/util/flags.h"

namespace rigloc {

void AddLocalizerFlags(Flags* flags);
// Sets the options those flags own; the options are checked by the Localizer (IsValid).
void ApplyLocalizerFlags(const Flags& flags, LocalizerOptions* options);

}  // namespace rigloc
