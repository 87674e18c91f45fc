// A vehicle session as the server's Session stream receives it: the input is a sequence of
// rigloc.v1.SessionRequest messages, each preceded by its length (a varint, as protobuf's
// length-delimited encoding). As in server/localization_service.cc, the first must be `open`;
// the rest go to Session::Handle (frames localized by the manager's worker against the
// tiny map, VIO fused, GPS priors) until `close`. The session is closed at the end if the input
// did not close it, and the manager must be idle and hold no session afterwards.
#include <google/protobuf/io/coded_stream.h>

#include <cstdio>
#include <cstdlib>

#include "core/localizer/localizer.h"
#include "proto/convert.h"
#include "server/session_registry.h"
#include "tests/fuzz/fuzz_support.h"

namespace {

class NullSink final : public rigloc::ResponseSink {
 public:
  void Send(rigloc::v1::SessionResponse) override {}
  void End() override {}
};

rigloc::SessionOptions OneWorker() {
  rigloc::SessionOptions options;
  options.threads = 1;
  return options;
}

rigloc::SessionRegistry& Manager() {
  const rigloc::Map& map = rigloc::fuzz::GetTinyWorld().map;
  static const rigloc::MapStore maps(std::make_shared<const rigloc::ServedMap>(
      std::shared_ptr<const rigloc::Map>(&map, [](const rigloc::Map*) {}), rigloc::LocalizerOptions(),
      "tiny.rlm", "tiny", rigloc::FileStamp(), 1));
  static rigloc::SessionRegistry manager(maps, OneWorker());
  return manager;
}

std::string Delimited(const std::vector<rigloc::v1::SessionRequest>& requests) {
  std::string out;
  for (const auto& request : requests) {
    const std::string bytes = request.SerializeAsString();
    uint64_t size = bytes.size();
    do {
      out.push_back(static_cast<char>((size & 0x7F) | (size > 0x7F ? 0x80 : 0)));
      size >>= 7;
    } while (size > 0);
    out += bytes;
  }
  return out;
}

}  // namespace

std::vector<std::string> RiglocFuzzSeeds() {
  const auto& query = rigloc::fuzz::GetTinyWorld().world.queries.front().traversal;
  std::vector<rigloc::v1::SessionRequest> requests(1);
  requests[0].mutable_open()->set_vehicle_id("fuzz");
  rigloc::ToProto(query.rig, requests[0].mutable_open()->mutable_rig());
  if (!query.gps.empty()) {
    rigloc::v1::SessionRequest gps;
    gps.mutable_gps()->set_timestamp(query.gps[0].timestamp);
    rigloc::ToProto(query.gps[0], gps.mutable_gps()->mutable_prior());
    requests.push_back(gps);
  }
  for (size_t f = 0; f < std::min<size_t>(2, query.frames.size()); ++f) {
    rigloc::v1::SessionRequest frame;
    rigloc::ToProto(query.frames[f], frame.mutable_frame());
    requests.push_back(frame);
    for (size_t v = 30 * f; v < std::min(query.vio.size(), 30 * f + 3); ++v) {
      rigloc::v1::SessionRequest vio;
      rigloc::ToProto(query.vio[v], vio.mutable_vio());
      requests.push_back(vio);
    }
  }
  std::vector<rigloc::v1::SessionRequest> closed = requests;
  closed.emplace_back().mutable_close();
  return {Delimited(requests), Delimited(closed)};
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  google::protobuf::io::CodedInputStream in(data, static_cast<int>(size));
  rigloc::SessionRegistry& manager = Manager();
  const rigloc::StreamId stream = manager.NewStream();
  const auto sink = std::make_shared<NullSink>();
  std::shared_ptr<rigloc::Session> session;
  uint32_t length;
  for (int messages = 0; messages < 200 && in.ReadVarint32(&length); ++messages) {
    const auto limit = in.PushLimit(static_cast<int>(length));
    rigloc::v1::SessionRequest request;
    const bool parsed = request.ParseFromCodedStream(&in) && in.ConsumedEntireMessage();
    in.PopLimit(limit);
    if (!parsed) break;
    if (!session) {
      if (request.message_case() != rigloc::v1::SessionRequest::kOpen) break;
      session = manager.Open(request.open(), "fuzz", stream, sink).session;
      if (!session) break;
    } else if (request.message_case() == rigloc::v1::SessionRequest::kClose) {
      break;
    } else {
      session->Handle(stream, request);
    }
  }
  manager.WaitIdle();  // the frames localized before the session closes
  if (session) manager.Close(session, stream);
  if (manager.num_sessions() != 0) {
    std::fprintf(stderr, "fuzz_session: %zu sessions left after close\n", manager.num_sessions());
    std::abort();
  }
  return 0;
}
