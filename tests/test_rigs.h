// Small constructed rigs for tests that need no world: two pinhole cameras looking forward and
// backward along the rig's x axis (640 x 480, focal 320).
#pragma once

#include "core/geometry/rig.h"

namespace rigloc::test {

RigCalibration TwoCameraRig();

}  // namespace rigloc::test
