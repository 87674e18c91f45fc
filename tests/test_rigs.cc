#include "tests/test_rigs.h"

namespace rigloc::test {

RigCalibration TwoCameraRig() {
  RigCalibration rig;
  for (int k = 0; k < 2; ++k) {
    RigCamera camera;
    camera.name = "cam" + std::to_string(k);
    camera.camera.model = CameraModelId::kPinhole;
    camera.camera.width = 640;
    camera.camera.height = 480;
    camera.camera.params = {320, 320, 320, 240};
    // Camera z along rig +x (k = 0) or -x (k = 1); camera x along -y / +y, y along -z.
    Eigen::Matrix3d cam_from_rig;
    const double s = k == 0 ? 1 : -1;
    cam_from_rig << 0, -s, 0, 0, 0, -1, s, 0, 0;
    camera.cam_from_rig = Rigid3d(Eigen::Quaterniond(cam_from_rig), Eigen::Vector3d::Zero());
    rig.cameras.push_back(camera);
  }
  return rig;
}

}  // namespace rigloc::test
