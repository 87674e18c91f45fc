// A Localize request as the server receives it (serialized rigloc.v1.LocalizeRequest): the
// service's own conversion and checks (LocalizeInputFromProto), then localization of whatever
// they accept against the tiny world's map, in the requested mode.
#include "core/localizer/localizer.h"
#include "core/util/error.h"
#include "proto/convert.h"
#include "proto/service_convert.h"
#include "tests/fuzz/fuzz_support.h"

namespace {

const rigloc::Localizer& TinyLocalizer() {
  static const rigloc::Localizer localizer(rigloc::fuzz::GetTinyWorld().map, rigloc::LocalizerOptions());
  return localizer;
}

}  // namespace

std::vector<std::string> RiglocFuzzSeeds() {
  const auto& tiny = rigloc::fuzz::GetTinyWorld();
  std::vector<std::string> seeds;
  for (const auto& query : tiny.world.queries) {
    for (size_t f = 0; f < std::min<size_t>(2, query.traversal.frames.size()); ++f) {
      rigloc::v1::LocalizeRequest request;
      rigloc::ToProto(query.traversal.rig, request.mutable_rig());
      rigloc::ToProto(query.traversal.frames[f], request.mutable_frame());
      if (f == 1 && f < query.traversal.gps.size())
        rigloc::ToProto(query.traversal.gps[f], request.mutable_prior());
      seeds.push_back(request.SerializeAsString());
    }
  }
  return seeds;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  rigloc::v1::LocalizeRequest request;
  if (!request.ParseFromArray(data, static_cast<int>(size))) return 0;
  try {
    const rigloc::LocalizeInput input = rigloc::LocalizeInputFromProto(
        request, std::nullopt, rigloc::LocalizationMode::kRig, 20000);
    const rigloc::LocalizationResult result = TinyLocalizer().Localize(
        input.rig, input.frame, input.mode, input.prior ? &*input.prior : nullptr);
    rigloc::v1::LocalizeResponse response;
    rigloc::ToProto(result, input.frame.timestamp, input.return_inliers, &response);
  } catch (const rigloc::InputError&) {
  }
  return 0;
}
