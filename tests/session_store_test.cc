// Session snapshots (server/session_snapshot.h) and the session store against a real
// redis-server (server/session_store.h): the round trip is bit for bit, bad snapshots are
// refused by name, the lease has exactly one owner and fences the others, and a store that goes
// away degrades and recovers.
#include <gtest/gtest.h>
#include <hiredis/hiredis.h>
#include <spdlog/spdlog.h>

#include <atomic>
#include <cstring>
#include <random>
#include <thread>

#include "core/fusion/pose_fusion.h"
#include "server/session_snapshot.h"
#include "server/session_store.h"
#include "tests/redis_process.h"
#include "tests/test_rigs.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {

using test::ExpectInputError;

using test::TwoCameraRig;

// A rig driving a circle of 60 m at 8 m/s.
Rigid3d Truth(double t) {
  const double angle = 8.0 / 60 * t;
  return Rigid3d(YawRotation(angle + M_PI / 2), Eigen::Vector3d(60 * std::cos(angle), 60 * std::sin(angle), 1.5));
}

// The inputs of a session: VIO at 20 Hz (2 % scale error, noise), localizations at 2 Hz (some
// ahead of the VIO, so deferred; one in ten off by 4 m, so gated), a GPS fix at the start.
struct Inputs {
  std::vector<VioMotion> vio;
  struct Fix {
    double t;
    std::vector<RayObservation> observations;
    Rigid3d rig_from_world;
    Matrix6d covariance;
    NodeExposure exposure;  // every third: a long exposure (its delay estimated by the window)
  };
  std::map<size_t, Fix> localizations;  // after VIO motion k
};

Inputs MakeInputs(const RigCalibration& rig, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> normal(0, 1);
  std::uniform_real_distribution<double> uniform(-1, 1);
  Inputs inputs;
  const double rate = 20;
  for (int k = 1; k <= 40 * rate; ++k) {
    const double t0 = (k - 1) / rate, t1 = k / rate;
    const Rigid3d truth = Truth(t0).Inverse() * Truth(t1);
    VioMotion motion;
    motion.timestamp_prev = t0;
    motion.timestamp_curr = t1;
    motion.prev_rig_from_curr_rig =
        Rigid3d(truth.rotation * Eigen::Quaterniond(Eigen::AngleAxisd(3e-4 * normal(rng), Eigen::Vector3d::UnitZ())),
                1.02 * truth.translation + 0.004 * Eigen::Vector3d(normal(rng), normal(rng), normal(rng)));
    motion.sigma_translation = 0.004;
    motion.sigma_rotation = 3e-4;
    inputs.vio.push_back(motion);
    if (k % 10 != 0) continue;
    const int n = k / 10;
    Inputs::Fix fix;
    fix.t = t1 + (n % 4 == 1 ? 0.02 : 0.0);  // every fourth a little ahead of the VIO
    Rigid3d world_from_rig = Truth(fix.t);
    if (n % 10 == 7) world_from_rig.translation += Eigen::Vector3d(4, 0, 0);  // wrong
    for (uint32_t c = 0; c < rig.cameras.size(); ++c) {
      const Rigid3d world_from_cam = world_from_rig * rig.cameras[c].cam_from_rig.Inverse();
      for (int j = 0; j < 30; ++j) {
        const Eigen::Vector3d in_cam(8 * uniform(rng), 4 * uniform(rng), 10 + 20 * (uniform(rng) + 1));
        RayObservation observation;
        observation.camera = c;
        observation.point_in_world = world_from_cam * in_cam;
        observation.ray_in_cam = (in_cam.normalized() + 0.7 / 320 * Eigen::Vector3d(normal(rng), normal(rng), 0)).normalized();
        fix.observations.push_back(observation);
      }
    }
    fix.rig_from_world = world_from_rig.Inverse();
    fix.covariance = Matrix6d::Identity() * 1e-4;
    if (n % 3 == 2) {
      fix.exposure.delay_sigma_s = 0.02;
      fix.exposure.delay_mean_s = 0.03;
      fix.exposure.twist.velocity = Eigen::Vector3d(10, 0.1, 0);
      fix.exposure.twist.angular_velocity = Eigen::Vector3d(0, 0, 0.05);
      fix.exposure.twist.sigma_velocity = 0.04;
    }
    inputs.localizations[k - 1] = fix;
  }
  return inputs;
}

// A session's fusion as the server runs it: front end and window back end.
struct Fusion {
  Fusion(const RigCalibration& rig, const PoseFusionOptions& options)
      : back(rig, options.window), front(rig, options, back.snapshot()) {}
  void Run(Inputs::Fix fix, std::vector<FusionUpdate>* updates) {
    Localization localization{fix.t, fix.rig_from_world, fix.observations, fix.covariance, fix.exposure};
    Apply(front.Decide(std::move(localization)), updates);
  }
  void Apply(FusionFrontEnd::Decision decision, std::vector<FusionUpdate>* updates) {
    ApplyDecision(&back, &decision, [this](std::shared_ptr<const WindowSnapshot> s) { front.Publish(std::move(s)); });
    updates->push_back(decision.update);
  }
  FusedPose AddVio(const VioMotion& motion, std::vector<FusionUpdate>* updates) {
    const FusedPose pose = front.AddVio(motion);
    if (front.HasReleasable()) Apply(front.Decide(*front.TakeReleasable()), updates);
    return pose;
  }
  SessionSnapshot Snapshot(const std::string& vehicle) const {
    SessionSnapshot snapshot;
    snapshot.vehicle_id = vehicle;
    snapshot.rig_bytes = "rig";
    snapshot.map_frame = "frame";
    snapshot.front = front.State();
    snapshot.back = back.State();
    snapshot.stats.set_frames_received(17);
    return snapshot;
  }
  WindowBackEnd back;
  FusionFrontEnd front;
};

// A stored snapshot's bytes with its node blobs, and the blobs by id.
std::string Flat(const EncodedSnapshot& encoded) {
  std::string out = encoded.bytes;
  for (const auto& [id, blob] : encoded.nodes) out += id + blob;
  return out;
}
std::map<std::string, std::string> Blobs(const EncodedSnapshot& encoded) {
  return std::map<std::string, std::string>(encoded.nodes.begin(), encoded.nodes.end());
}
SessionSnapshot RoundTrip(const SessionSnapshot& snapshot) {
  const EncodedSnapshot encoded = EncodeSessionSnapshot(snapshot);
  return DecodeSessionSnapshot(encoded.bytes, Blobs(encoded));
}

bool SameBits(const Rigid3d& a, const Rigid3d& b) {
  return std::memcmp(a.rotation.coeffs().data(), b.rotation.coeffs().data(), 4 * sizeof(double)) == 0 &&
         std::memcmp(a.translation.data(), b.translation.data(), 3 * sizeof(double)) == 0;
}

TEST(SessionSnapshotTest, ARestoredFusionContinuesBitForBit) {
  const RigCalibration rig = TwoCameraRig();
  const Inputs inputs = MakeInputs(rig, test::TestSeed());
  PoseFusionOptions options;
  options.window.window_size = 6;  // so that nodes are marginalized before the snapshot
  Fusion original(rig, options);
  std::vector<FusionUpdate> updates;
  PosePrior gps;
  gps.position_in_world = Truth(0).translation + Eigen::Vector3d(2, -1, 0);
  gps.heading = M_PI / 2;
  gps.position_uncertainty = 10;
  original.front.AddGps(0, gps, "gps", GpsSigmas{3, 0.05});
  const size_t half = inputs.vio.size() / 2 + 3;
  std::optional<Fusion> restored;
  std::string bytes;
  size_t compared = 0, accepted_after = 0, deferred_after = 0, gated_after = 0;
  std::vector<FusionUpdate> restored_updates;
  for (size_t k = 0; k < inputs.vio.size(); ++k) {
    const FusedPose pose = original.AddVio(inputs.vio[k], &updates);
    if (restored) {
      const size_t before = restored_updates.size();
      const FusedPose other = restored->AddVio(inputs.vio[k], &restored_updates);
      ASSERT_TRUE(SameBits(pose.world_from_rig, other.world_from_rig)) << "VIO motion " << k;
      ASSERT_EQ(pose.source, other.source);
      ASSERT_EQ(std::memcmp(pose.uncertainty.covariance.data(), other.uncertainty.covariance.data(), 36 * sizeof(double)), 0)
          << "VIO motion " << k;
      ASSERT_EQ(restored_updates.size(), updates.size()) << "VIO motion " << k;  // the same released
      if (restored_updates.size() > before) {
        EXPECT_EQ(restored_updates.back().decision, updates.back().decision);
        EXPECT_EQ(restored_updates.back().solve.final_cost, updates.back().solve.final_cost);
      }
      ++compared;
    }
    auto it = inputs.localizations.find(k);
    if (it != inputs.localizations.end()) {
      original.Run(it->second, &updates);
      if (restored) {
        restored->Run(it->second, &restored_updates);
        const FusionUpdate& a = updates.back();
        const FusionUpdate& b = restored_updates.back();
        ASSERT_EQ(a.decision, b.decision) << "localization at " << it->second.t;
        ASSERT_EQ(a.gate_distance, b.gate_distance);
        ASSERT_EQ(a.solve.final_cost, b.solve.final_cost);
        accepted_after += a.decision == FusionDecision::kAccepted;
        deferred_after += a.decision == FusionDecision::kDeferred;
        gated_after += a.decision == FusionDecision::kGated;
      }
    }
    if (k == half) {
      ASSERT_TRUE(original.front.tracking());
      ASSERT_EQ(original.back.window().size(), 6u);
      ASSERT_TRUE(original.back.window().marginal_prior().has_value());
      const EncodedSnapshot encoded = EncodeSessionSnapshot(original.Snapshot("car-7"));
      bytes = Flat(encoded);
      EXPECT_EQ(encoded.nodes.size(), 6u);
      const SessionSnapshot decoded = DecodeSessionSnapshot(encoded.bytes, Blobs(encoded));
      EXPECT_EQ(decoded.vehicle_id, "car-7");
      EXPECT_EQ(decoded.stats.frames_received(), 17u);
      restored.emplace(rig, options);
      restored->back.Restore(decoded.back);
      restored->front.Restore(decoded.front, restored->back.snapshot());
      // The restored state encodes to the same bytes.
      EXPECT_TRUE(Flat(EncodeSessionSnapshot(restored->Snapshot("car-7"))) == bytes) << "the restored state differs";
      restored_updates = updates;
    }
  }
  EXPECT_GT(compared, 300u);
  EXPECT_GT(accepted_after, 20u);
  EXPECT_GT(deferred_after, 3u);
  EXPECT_GT(gated_after, 0u);
  EXPECT_TRUE(Flat(EncodeSessionSnapshot(original.Snapshot("car-7"))) == Flat(EncodeSessionSnapshot(restored->Snapshot("car-7"))))
      << "the states differ at the end";
  const EncodedSnapshot last = EncodeSessionSnapshot(original.Snapshot("car-7"));
  std::printf("snapshot of a 6-node window with 60 rays per node: %zu bytes, and %zu bytes per node's rays\n",
              last.bytes.size(), last.nodes.back().second.size());
}

TEST(SessionSnapshotTest, BadSnapshotsAreRefusedByName) {
  const RigCalibration rig = TwoCameraRig();
  const Inputs inputs = MakeInputs(rig, test::TestSeed());
  Fusion fusion(rig, PoseFusionOptions());
  std::vector<FusionUpdate> updates;
  for (size_t k = 0; k < 205; ++k) {  // VIO beyond the newest node
    fusion.AddVio(inputs.vio[k], &updates);
    if (inputs.localizations.count(k)) fusion.Run(inputs.localizations.at(k), &updates);
  }
  const EncodedSnapshot encoded = EncodeSessionSnapshot(fusion.Snapshot("car-1"));
  const std::string& bytes = encoded.bytes;
  const auto blobs = Blobs(encoded);
  ExpectInputError([&] { DecodeSessionSnapshot(bytes.substr(0, 7), blobs); }, {"shorter than its 12-byte header"});
  ExpectInputError([&] { DecodeSessionSnapshot("GIF89a" + bytes.substr(6), blobs); }, {"not a rigloc session snapshot"});
  std::string foreign = bytes;
  foreign[4] = 2;
  ExpectInputError([&] { DecodeSessionSnapshot(foreign, blobs); }, {"format version 2", "reads version 1"});
  std::string corrupted = bytes;
  corrupted[bytes.size() / 2] ^= 0x10;
  ExpectInputError([&] { DecodeSessionSnapshot(corrupted, blobs); }, {"CRC-32 mismatch", "corrupted"});
  ExpectInputError([&] { DecodeSessionSnapshot(bytes.substr(0, bytes.size() - 9), blobs); }, {"CRC-32 mismatch"});
  // A node's observations missing (expired) or corrupted.
  ASSERT_GE(encoded.nodes.size(), 2u);
  auto without = blobs;
  without.erase(encoded.nodes[1].first);
  ExpectInputError([&] { DecodeSessionSnapshot(bytes, without); }, {"window node 1", "missing"});
  auto damaged = blobs;
  damaged[encoded.nodes[0].first][3] ^= 1;
  ExpectInputError([&] { DecodeSessionSnapshot(bytes, damaged); }, {"window node 0", "CRC-32", "corrupted"});
  EXPECT_EQ(SnapshotNodeIds(bytes).size(), encoded.nodes.size());

  // A well-formed snapshot whose state does not fit: a camera the rig lacks, a VIO out of order.
  SessionSnapshot snapshot = DecodeSessionSnapshot(bytes, blobs);
  ASSERT_FALSE(snapshot.back.window.nodes.empty());
  snapshot.back.window.nodes.back().observations[0].camera = 5;
  {
    WindowBackEnd back(rig, SlidingWindowOptions());
    ExpectInputError([&] { back.Restore(RoundTrip(snapshot).back); },
                     {"camera 5 of a rig of 2"});
    EXPECT_FALSE(back.snapshot()->tracking);  // left as it was
  }
  // A node's exposure timing out of range, or its delay offset not finite.
  snapshot = DecodeSessionSnapshot(bytes, blobs);
  snapshot.back.window.nodes.back().exposure.delay_sigma_s = 5;
  ExpectInputError([&] { RoundTrip(snapshot); }, {"back.nodes.exposure", "[0, 1] s"});
  snapshot = DecodeSessionSnapshot(bytes, blobs);
  snapshot.back.window.nodes.back().delay_offset_s = std::nan("");
  {
    WindowBackEnd back(rig, SlidingWindowOptions());
    ExpectInputError([&] { back.Restore(RoundTrip(snapshot).back); }, {"window: node", "bad exposure timing"});
  }
  snapshot = DecodeSessionSnapshot(bytes, blobs);
  ASSERT_GE(snapshot.front.vio.size(), 2u);
  std::swap(snapshot.front.vio.front(), snapshot.front.vio.back());
  {
    FusionFrontEnd front(rig, PoseFusionOptions(), fusion.back.snapshot());
    ExpectInputError([&] { front.Restore(snapshot.front, fusion.back.snapshot()); },
                     {"front end: VIO", "time order"});
  }
  snapshot = DecodeSessionSnapshot(bytes, blobs);
  snapshot.front.current.world_from_rig.translation.x() = std::nan("");
  {
    FusionFrontEnd front(rig, PoseFusionOptions(), fusion.back.snapshot());
    ExpectInputError([&] { front.Restore(snapshot.front, fusion.back.snapshot()); }, {"current pose is not finite"});
  }
}

// ---- The store, against a real redis-server --------------------------------------------------

SessionStoreOptions StoreOptions(const test::RedisProcess& redis, const std::string& replica) {
  SessionStoreOptions options;
  options.address = redis.address();
  options.replica_id = replica;
  options.ttl_s = 30;
  options.retry_s = 0.1;
  return options;
}

TEST(SessionStoreTest, BadOptionsAreNamed) {
  EXPECT_EQ(ParseRedisAddress("redis://10.0.0.5:6380"), std::make_pair(std::string("10.0.0.5"), 6380));
  EXPECT_EQ(ParseRedisAddress("store:6379"), std::make_pair(std::string("store"), 6379));
  ExpectInputError([] { ParseRedisAddress("redis://host"); }, {"expected redis://HOST:PORT"});
  ExpectInputError([] { ParseRedisAddress("redis://host:http"); }, {"port 'http' is not a number"});
  ExpectInputError([] { ParseRedisAddress("host:70000"); }, {"outside 1..65535"});
  ExpectInputError([] { ParseRedisAddress("redis://user@host:6379"); }, {"not a host name"});
  SessionStoreOptions options;
  options.address = "127.0.0.1:6379";
  options.replica_id = "a b";
  ExpectInputError([&] { options.Check(); }, {"--replica-id 'a b'"});
  options.replica_id = "a";
  options.timeout_s = 0;
  ExpectInputError([&] { options.Check(); }, {"--session-store-timeout"});
}

TEST(SessionStoreTest, TwoReplicasRaceForAVehicleAndExactlyOneOwnsIt) {
  spdlog::default_logger_raw();
  test::RedisProcess redis;
  ASSERT_TRUE(redis.running());
  SessionStore a(StoreOptions(redis, "replica-a")), b(StoreOptions(redis, "replica-b"));
  std::atomic<int> lost_a{0}, lost_b{0};
  std::string owner_seen_by_a;
  a.SetLeaseLostCallback([&](const std::string& vehicle, uint64_t, const std::string& owner) {
    if (vehicle == "car-1") owner_seen_by_a = owner;
    ++lost_a;
  });
  b.SetLeaseLostCallback([&](const std::string&, uint64_t, const std::string&) { ++lost_b; });
  for (int round = 0; round < 20; ++round) {
    const std::string vehicle = round == 0 ? "car-1" : "car-r" + std::to_string(round);
    std::optional<uint64_t> generation_a, generation_b;
    std::string error_a, error_b;
    std::thread racer([&] { generation_b = b.Acquire(vehicle, &error_b); });
    generation_a = a.Acquire(vehicle, &error_a);
    racer.join();
    ASSERT_TRUE(generation_a && generation_b) << error_a << error_b;
    ASSERT_NE(*generation_a, *generation_b);
    // Both write; only the later generation's write stands, the other is refused.
    a.Save(vehicle, *generation_a, "from a");
    b.Save(vehicle, *generation_b, "from b");
    ASSERT_TRUE(a.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
    ASSERT_TRUE(b.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
    std::string error;
    const auto stored = a.Load(vehicle, &error);
    ASSERT_TRUE(stored) << error;
    EXPECT_EQ(*stored, *generation_a > *generation_b ? "from a" : "from b") << "round " << round;
    if (round == 0 && *generation_b > *generation_a) {
      EXPECT_NE(owner_seen_by_a.find("replica-b"), std::string::npos) << owner_seen_by_a;
    }
  }
  v1::SessionStoreStats stats_a, stats_b;
  a.AddStats(&stats_a);
  b.AddStats(&stats_b);
  EXPECT_EQ(stats_a.writes() + stats_b.writes(), 20u);
  EXPECT_EQ(stats_a.writes_refused() + stats_b.writes_refused(), 20u);
  EXPECT_EQ(static_cast<uint64_t>(lost_a + lost_b), 20u);

  // A stale owner: B takes car-1 over; A's later writes and its release are refused, B's stand.
  std::string error;
  const auto taken = b.Acquire("car-1", &error);
  ASSERT_TRUE(taken) << error;
  b.Save("car-1", *taken, "b's state");
  ASSERT_TRUE(b.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
  const int lost_before = lost_a;
  a.Save("car-1", *taken - 1, "stale");
  ASSERT_TRUE(a.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
  a.Release("car-1", *taken - 1);
  ASSERT_TRUE(a.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
  EXPECT_EQ(lost_a, lost_before + 2);
  EXPECT_EQ(*a.Load("car-1", &error), "b's state");
  // The owner's release deletes it.
  b.Release("car-1", *taken);
  ASSERT_TRUE(b.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
  EXPECT_FALSE(a.Load("car-1", &error));
  EXPECT_TRUE(error.empty()) << error;
}

// A session handed to another replica (drain, region) waits for its own last write: it goes
// ahead of a deep queue of other vehicles' snapshots, so the next replica loads it; with Redis
// away the wait ends at its deadline.
TEST(SessionStoreTest, AHandedOverVehicleIsWrittenFirst) {
  spdlog::default_logger_raw();
  test::RedisProcess redis;
  ASSERT_TRUE(redis.running());
  SessionStore store(StoreOptions(redis, "replica-a")), next(StoreOptions(redis, "replica-b"));
  std::string error;
  const std::string big(200000, 's');  // a deep queue: 300 vehicles' 200 KB snapshots
  std::vector<uint64_t> generations;
  for (int i = 0; i < 300; ++i) {
    const auto generation = store.Acquire("car-" + std::to_string(i), &error);
    ASSERT_TRUE(generation) << error;
    generations.push_back(*generation);
  }
  const auto handed = store.Acquire("car-handed", &error);
  ASSERT_TRUE(handed) << error;
  for (int i = 0; i < 300; ++i) store.Save("car-" + std::to_string(i), generations[i], big);
  store.Save("car-handed", *handed, "the last state");
  ASSERT_TRUE(store.FlushVehicle("car-handed", std::chrono::steady_clock::now() + std::chrono::seconds(5)));
  v1::SessionStoreStats stats;
  store.AddStats(&stats);
  EXPECT_GT(stats.queued(), 0u) << "the queue was written before the handed-over vehicle";
  const auto loaded = next.Load("car-handed", &error);
  ASSERT_TRUE(loaded) << error;
  EXPECT_EQ(*loaded, "the last state");
  ASSERT_TRUE(store.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(30)));
  // Nothing queued for a vehicle: at once.
  EXPECT_TRUE(store.FlushVehicle("car-none", std::chrono::steady_clock::now()));
  redis.Kill();
  store.Save("car-handed", *handed, "later");
  const auto start = std::chrono::steady_clock::now();
  EXPECT_FALSE(store.FlushVehicle("car-handed", start + std::chrono::milliseconds(300)));
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 2.0);
}

TEST(SessionStoreTest, RedisGoingAwayDegradesAndItsReturnRecovers) {
  spdlog::default_logger_raw();
  test::RedisProcess redis;
  ASSERT_TRUE(redis.running());
  SessionStore store(StoreOptions(redis, "replica-a"));
  std::string error;
  const auto generation = store.Acquire("car-1", &error);
  ASSERT_TRUE(generation) << error;
  EXPECT_TRUE(store.up());
  redis.Kill();
  // Idle, the writer's PING finds it gone within about a second.
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (store.up() && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  EXPECT_FALSE(store.up());
  // Opens fail fast, saying why; writes wait in the queue.
  const auto start = std::chrono::steady_clock::now();
  EXPECT_FALSE(store.Acquire("car-2", &error));
  EXPECT_NE(error.find("Redis at 127.0.0.1:" + std::to_string(redis.port())), std::string::npos) << error;
  EXPECT_FALSE(store.Load("car-2", &error));
  EXPECT_FALSE(error.empty());
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 1.0);
  store.Save("car-1", *generation, "written while away");
  EXPECT_FALSE(store.Flush(std::chrono::steady_clock::now() + std::chrono::milliseconds(300)));
  v1::SessionStoreStats stats;
  store.AddStats(&stats);
  EXPECT_FALSE(stats.up());
  EXPECT_EQ(stats.queued(), 1u);
  EXPECT_GT(stats.writes_failed(), 0u);
  // Redis is back, empty (no persistence): the store reconnects and writes what waited, taking
  // the lost generation counter back; a later open gets a newer generation.
  ASSERT_TRUE(redis.Start());
  ASSERT_TRUE(store.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
  EXPECT_TRUE(store.up());
  const auto stored = store.Load("car-1", &error);
  ASSERT_TRUE(stored) << error;
  EXPECT_EQ(*stored, "written while away");
  const auto regained = store.Acquire("car-1", &error);
  ASSERT_TRUE(regained) << error;
  EXPECT_GT(*regained, *generation);
}

// A Redis that requires a password (requirepass): the right one works; a wrong or missing one
// leaves the store degraded with Redis's reason.
TEST(SessionStoreTest, ARedisWithAPasswordNeedsIt) {
  spdlog::default_logger_raw();
  test::RedisProcess redis("s3cret pass");
  ASSERT_TRUE(redis.running());
  SessionStoreOptions options = StoreOptions(redis, "replica-a");
  options.password = "s3cret pass";
  {
    SessionStore store(options);
    std::string error;
    EXPECT_TRUE(store.Acquire("car-1", &error)) << error;
    EXPECT_TRUE(store.up());
  }
  options.password = "wrong";
  {
    SessionStore store(options);
    std::string error;
    EXPECT_FALSE(store.Acquire("car-1", &error));
    EXPECT_NE(error.find("AUTH failed"), std::string::npos) << error;
    EXPECT_FALSE(store.up());
  }
  options.password.clear();
  {
    SessionStore store(options);
    std::string error;
    EXPECT_FALSE(store.Acquire("car-1", &error));
    EXPECT_NE(error.find("NOAUTH"), std::string::npos) << error;
    EXPECT_FALSE(store.up());
  }
}

// Node blobs are written once and named by later snapshots; a snapshot naming one the store
// lost (Redis restarted empty) is written, and the session is told to resend all its nodes.
TEST(SessionStoreTest, NodeObservationsAreWrittenOnceAndResentWhenLost) {
  spdlog::default_logger_raw();
  test::RedisProcess redis;
  ASSERT_TRUE(redis.running());
  SessionStore store(StoreOptions(redis, "replica-a"));
  std::string error;
  const auto generation = store.Acquire("car-1", &error);
  ASSERT_TRUE(generation) << error;
  store.Save("car-1", *generation, "snapshot 1", {{"n1", "rays 1"}}, {"n1"});
  store.Save("car-1", *generation, "snapshot 2", {{"n2", "rays 2"}}, {"n1", "n2"});  // replaces 1 unwritten
  ASSERT_TRUE(store.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
  const auto nodes = store.LoadNodes("car-1", {"n1", "n2"}, &error);
  ASSERT_TRUE(nodes) << error;
  EXPECT_EQ(nodes->at("n1"), "rays 1");
  EXPECT_EQ(nodes->at("n2"), "rays 2");
  EXPECT_FALSE(store.TakeResendAll("car-1"));
  EXPECT_FALSE(store.LoadNodes("car-1", {"n1", "n9"}, &error));
  EXPECT_NE(error.find("n9 are missing"), std::string::npos) << error;
  // Redis loses everything; the next snapshot names n1 and n2 without carrying them.
  redis.Kill();
  ASSERT_TRUE(redis.Start());
  store.Save("car-1", *generation, "snapshot 3", {{"n3", "rays 3"}}, {"n1", "n2", "n3"});
  ASSERT_TRUE(store.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
  EXPECT_TRUE(store.TakeResendAll("car-1"));
  EXPECT_FALSE(store.TakeResendAll("car-1"));
}

}  // namespace
}  // namespace rigloc
