// The session store (docs/ARCHITECTURE.md, "Session store"): sessions' snapshots
// (server/session_snapshot.h) in Redis, so that a vehicle whose replica died or drained resumes
// on another, and the ownership lease that lets only one replica write a vehicle's state.
//
// Keys, for vehicle V under the prefix (default "rigloc:"):
//   gen:V    the fencing generation, INCR'd by every Acquire (kept a day after the last one);
//   lease:V  "GENERATION REPLICA" with the TTL (who owns V, for people and logs);
//   snap:V   the latest snapshot, with the TTL (the idle timeout);
//   obs:V:ID the observations of one window node of it (written once, TTL refreshed by every
//            snapshot that names it; a released session's expire with the TTL).
// Acquire takes the lease over unconditionally (the vehicle decides where it is connected, as
// an in-process take-over does); a write or release under any generation but gen:V's is refused
// inside Redis (a Lua script, atomic), so a replica that lost a vehicle can never overwrite the
// new owner's state; the refusal reaches the old owner through the lease-lost callback.
//
// Who owns what: writes go through one writer thread that owns its Redis connection and a queue
// of the latest snapshot per vehicle (a newer one replaces an unwritten older one), so a
// session never waits for Redis and the queue is bounded by the sessions held. Acquire and Load
// (at an open) use a second connection, guarded by `read_mutex_`. Either connection failing
// turns the store degraded (sessions go on in memory, opens start fresh): each reconnects at
// most every `retry_s`, and the queue is written when Redis is back. The writer PINGs Redis
// after a second without work, so that up() follows Redis even when nothing is written.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <set>
#include <thread>
#include <vector>

#include "rigloc/v1/rigloc.pb.h"

struct redisContext;

namespace rigloc {

struct SessionStoreOptions {
  std::string address;     // "redis://HOST:PORT" or "HOST:PORT" (TCP)
  std::string replica_id;  // this server's name in leases and logs
  double ttl_s = 30;       // snapshots and leases (the sessions' idle timeout)
  double timeout_s = 0.25; // connect and command timeout
  double retry_s = 0.5;    // reconnect attempts at most this often while Redis is away
  std::string key_prefix = "rigloc:";
  // Sent with AUTH on every connection when not empty (Redis's requirepass). The connection
  // itself is plaintext (Debian's hiredis 0.14 has no TLS): Redis belongs on a trusted network.
  std::string password;

  // Throws InputError naming the bad field.
  void Check() const;
};

// "redis://HOST:PORT" or "HOST:PORT" -> host, port. Throws InputError for anything else.
std::pair<std::string, int> ParseRedisAddress(const std::string& address);

class SessionStore {
 public:
  // Throws InputError for bad options. Redis need not be up (the store starts degraded and
  // connects when it can).
  explicit SessionStore(SessionStoreOptions options);
  // Writes what is queued (for up to 2 s), then stops the writer.
  ~SessionStore();

  // Takes vehicle's lease: the new fencing generation. nullopt (and *error) when Redis is away.
  std::optional<uint64_t> Acquire(const std::string& vehicle, std::string* error);
  // The vehicle's stored snapshot. nullopt when there is none (*error empty) or Redis is away
  // (*error says so).
  std::optional<std::string> Load(const std::string& vehicle, std::string* error);
  // The blobs of the vehicle's window nodes `ids`; nullopt (and *error) when one is missing or
  // Redis is away.
  std::optional<std::map<std::string, std::string>> LoadNodes(const std::string& vehicle,
                                                              const std::vector<std::string>& ids,
                                                              std::string* error);
  // Queues the vehicle's snapshot, written under `generation`, with the node blobs not yet
  // written (`new_nodes`) and the ids of all nodes it names. Never waits for Redis.
  void Save(const std::string& vehicle, uint64_t generation, std::string bytes,
            std::vector<std::pair<std::string, std::string>> new_nodes = {},
            std::vector<std::string> node_ids = {});
  // Whether a write of the vehicle found node blobs it named missing (Redis lost them): the next
  // snapshot must carry all its nodes. Clears the flag.
  bool TakeResendAll(const std::string& vehicle);
  // Queues the deletion of the vehicle's snapshot and lease (if `generation` still owns them).
  void Release(const std::string& vehicle, uint64_t generation);
  // Waits until the queue is written or `deadline`; true when it was.
  bool Flush(std::chrono::steady_clock::time_point deadline);
  // Waits until the vehicle's queued write (if any) is written, or `deadline`, writing it next;
  // true when it was. A session handed to another replica (drain, region) calls it before it
  // tells the client, so that the next replica loads the latest snapshot.
  bool FlushVehicle(const std::string& vehicle, std::chrono::steady_clock::time_point deadline);

  // Called on the writer thread when a write or release of `vehicle` under `generation` was
  // refused: another replica (`owner`, "GENERATION REPLICA") took the vehicle over.
  using LeaseLost = std::function<void(const std::string& vehicle, uint64_t generation, const std::string& owner)>;
  void SetLeaseLostCallback(LeaseLost callback);

  bool up() const { return up_.load(); }
  const SessionStoreOptions& options() const { return options_; }
  // The store's fields of ServerStats (session_store).
  void AddStats(v1::SessionStoreStats* out) const;
  // Counts an open that resumed from the store, and a stored snapshot that was refused.
  void CountResumed() { ++resumed_; }
  void CountRefusedSnapshot() { ++snapshots_refused_; }
  // A session's strand took `ms` to encode a snapshot.
  void CountEncode(double ms);

 private:
  struct Connection {
    redisContext* context = nullptr;
    std::chrono::steady_clock::time_point last_attempt{};
    std::string last_error;  // of the last failed attempt
  };
  // Connects `connection` if needed (at most every retry_s); false when Redis is away.
  bool Connect(Connection* connection, std::string* error);
  void Disconnect(Connection* connection);
  void MarkUp(bool up, const std::string& why);
  // After a command on the reader's connection (under read_mutex_): true when `reply` (a
  // redisReply*, null on a connection error) is `expected`; else *error says what failed.
  bool ReaderAnswered(const void* reply, bool expected, const char* what, std::string* error);
  void Write();  // the writer thread
  void Ping();   // the writer thread, when idle
  struct Pending {
    uint64_t generation = 0;
    std::string bytes;  // empty: a release
    bool release = false;
    std::map<std::string, std::string> new_nodes;  // merged from replaced entries
    std::vector<std::string> node_ids;
  };
  // One write or release on the writer's connection. False when Redis is away (retry later).
  bool WriteOne(const std::string& vehicle, const Pending& pending);
  std::string Key(const char* kind, const std::string& vehicle) const;

  const SessionStoreOptions options_;
  std::string host_;
  int port_ = 0;
  std::atomic<bool> up_{false};

  std::mutex read_mutex_;  // guards reader_
  Connection reader_;

  // Guards on_lease_lost_ and is held while it runs (so that resetting it waits for a call).
  std::mutex callback_mutex_;
  LeaseLost on_lease_lost_;
  mutable std::mutex mutex_;  // guards queue_, order_, in_flight_, stop_, state_changed_, write_ms_, encode_ms_
  std::condition_variable wake_, written_;
  std::map<std::string, Pending> queue_;
  std::deque<std::string> order_;  // vehicles in queue_, oldest first
  bool in_flight_ = false;
  std::string in_flight_vehicle_;  // whose write is in flight
  bool stop_ = false;
  std::vector<double> write_ms_, encode_ms_;  // the last 10000 of each
  std::set<std::string> resend_all_;          // vehicles whose next snapshot needs all nodes
  std::chrono::steady_clock::time_point state_changed_ = std::chrono::steady_clock::now();
  Connection writer_;  // the writer thread's

  std::atomic<uint64_t> writes_{0}, write_bytes_{0}, writes_failed_{0}, writes_refused_{0},
      releases_{0}, loads_{0}, loads_found_{0}, resumed_{0}, snapshots_refused_{0},
      errors_{0};
  std::atomic<double> last_write_ms_{0};
  std::thread writer_thread_;
};

}  // namespace rigloc
