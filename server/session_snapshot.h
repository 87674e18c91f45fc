// A session's state as the session store keeps it (docs/FORMATS.md, "Session snapshot"): the
// fusion's front end and window back end, the session's settings and counters. Encoded as a
// 12-byte header ("RLSS", format version, CRC-32 of the payload) and the protobuf message of
// proto/rigloc/v1/session_snapshot.proto; every double as written, so that a session restored
// from it continues bit for bit as the one that wrote it.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "core/fusion/fusion_front_end.h"
#include "core/fusion/window_back_end.h"
#include "core/localizer/localizer_types.h"
#include "rigloc/v1/rigloc.pb.h"

namespace rigloc {

struct SessionSnapshot {
  std::string vehicle_id;
  std::string rig_bytes;  // serialized v1::RigCalibration
  LocalizationMode mode = LocalizationMode::kRig;
  bool return_inliers = true;
  std::optional<double> ratio;
  std::string map_frame;
  int last_tile = -1;
  std::string last_tile_map;
  v1::SessionStats stats;
  FrontEndState front;
  BackEndState back;
  uint64_t sequence = 0;
  double written_unix_s = 0;
  std::vector<std::string> node_ids;  // Decode: the ids of the nodes' observation blobs
};

constexpr uint32_t kSessionSnapshotVersion = 1;

// A snapshot as stored: the state without the window nodes' observations, and each node's
// observations as a blob of its own (they never change while the node is in the window, so a
// session writes each once; docs/FORMATS.md, "Session snapshot").
struct EncodedSnapshot {
  std::string bytes;
  std::vector<std::pair<std::string, std::string>> nodes;  // id, blob; every node, oldest first
};
EncodedSnapshot EncodeSessionSnapshot(const SessionSnapshot& snapshot);
// The node ids a stored snapshot names (to fetch their blobs). Throws InputError as Decode.
std::vector<std::string> SnapshotNodeIds(const std::string& bytes);
// Throws InputError naming what is wrong: too short, not a snapshot (magic), another format
// version, a CRC mismatch (corrupted), an unparsable payload, a field of the wrong size, a node
// whose blob is missing or corrupted. (Whether the state fits a rig is checked when a session
// is restored from it.)
SessionSnapshot DecodeSessionSnapshot(const std::string& bytes,
                                      const std::map<std::string, std::string>& node_blobs);

}  // namespace rigloc
