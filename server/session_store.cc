#include "server/session_store.h"

#include <hiredis/hiredis.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <sstream>

#include "core/util/error.h"
#include "core/util/statistics.h"
#include "core/util/strings.h"

namespace rigloc {
namespace {

using Clock = std::chrono::steady_clock;

// Generations come from INCR on gen:V; a missing counter (a new vehicle, or a Redis that lost
// its data) starts from Redis's clock in microseconds, so that a generation handed out before a
// restart is never handed out again (numbers stay below 2^53: exact in Lua). Strings are built
// with string.format('%.0f'), as Lua's own number formatting keeps only 14 digits.
//
// KEYS: gen, lease. ARGV: replica, ttl ms. The new generation.
constexpr const char* kAcquire = R"(
if redis.call('EXISTS', KEYS[1]) == 0 then
  local now = redis.call('TIME')
  redis.call('SET', KEYS[1], now[1] .. string.format('%06d', tonumber(now[2])))
end
local generation = redis.call('INCR', KEYS[1])
redis.call('PEXPIRE', KEYS[1], 86400000)
redis.call('SET', KEYS[2], string.format('%.0f', generation) .. ' ' .. ARGV[1], 'PX', ARGV[2])
return generation)";

// KEYS: gen, lease, snap, then the N new node keys, then the node keys named before. ARGV:
// generation, replica, ttl ms, snapshot bytes, N, the N node blobs. 1 when written (2: some
// node named before was missing: Redis lost it, the next snapshot resends all); else who owns
// the vehicle now (the lease's value). A missing counter (Redis lost its data) is taken back by
// the first writer.
constexpr const char* kSave = R"(
local current = redis.call('GET', KEYS[1])
if not current then
  redis.call('SET', KEYS[1], ARGV[1])
  current = ARGV[1]
end
if tonumber(current) ~= tonumber(ARGV[1]) then return redis.call('GET', KEYS[2]) or ('generation ' .. current) end
local n = tonumber(ARGV[5])
for i = 1, n do redis.call('SET', KEYS[3 + i], ARGV[5 + i], 'PX', ARGV[3]) end
local missing = 0
for i = 4 + n, #KEYS do
  if redis.call('PEXPIRE', KEYS[i], ARGV[3]) == 0 then missing = missing + 1 end
end
redis.call('SET', KEYS[3], ARGV[4], 'PX', ARGV[3])
redis.call('SET', KEYS[2], ARGV[1] .. ' ' .. ARGV[2], 'PX', ARGV[3])
redis.call('PEXPIRE', KEYS[1], 86400000)
if missing > 0 then return 2 end
return 1)";

// KEYS: gen, lease, snap. ARGV: generation. 1 when released (or nothing to release); else who
// owns the vehicle now.
constexpr const char* kRelease = R"(
local current = redis.call('GET', KEYS[1])
if current and tonumber(current) ~= tonumber(ARGV[1]) then return redis.call('GET', KEYS[2]) or ('generation ' .. current) end
redis.call('DEL', KEYS[2], KEYS[3])
return 1)";

timeval ToTimeval(double seconds) {
  timeval tv;
  tv.tv_sec = static_cast<long>(seconds);
  tv.tv_usec = static_cast<long>((seconds - static_cast<double>(tv.tv_sec)) * 1e6);
  return tv;
}

struct ReplyDeleter {
  void operator()(redisReply* reply) const { freeReplyObject(reply); }
};
using Reply = std::unique_ptr<redisReply, ReplyDeleter>;

// A command with binary-safe arguments. Null on a connection error (the context is then unusable).
Reply Command(redisContext* context, const std::vector<std::string>& arguments) {
  std::vector<const char*> argv;
  std::vector<size_t> lengths;
  for (const std::string& argument : arguments) {
    argv.push_back(argument.data());
    lengths.push_back(argument.size());
  }
  return Reply(static_cast<redisReply*>(
      redisCommandArgv(context, static_cast<int>(argv.size()), argv.data(), lengths.data())));
}

// Appends to a window of the last 10000 values (halved when full).
void KeepRecent(std::vector<double>* values, double value) {
  if (values->size() >= 10000) values->erase(values->begin(), values->begin() + 5000);
  values->push_back(value);
}

// An error reply that makes every command fail: the store is as good as away.
bool RefusesEveryCommand(const redisReply* reply) {
  if (!reply || reply->type != REDIS_REPLY_ERROR) return false;
  const std::string text(reply->str, reply->len);
  return text.rfind("NOAUTH", 0) == 0 || text.rfind("WRONGPASS", 0) == 0 || text.rfind("NOPERM", 0) == 0;
}

std::string Milliseconds(double seconds) { return std::to_string(static_cast<long long>(std::ceil(seconds * 1000))); }

}  // namespace

std::pair<std::string, int> ParseRedisAddress(const std::string& address) {
  std::string rest = address;
  const std::string scheme = "redis://";
  if (rest.compare(0, scheme.size(), scheme) == 0) rest = rest.substr(scheme.size());
  const size_t colon = rest.rfind(':');
  RIGLOC_CHECK_INPUT(colon != std::string::npos && colon > 0 && colon + 1 < rest.size(),
                     "--session-store '", address, "': expected redis://HOST:PORT or HOST:PORT");
  const std::string host = rest.substr(0, colon);
  const std::string port_text = rest.substr(colon + 1);
  RIGLOC_CHECK_INPUT(port_text.find_first_not_of("0123456789") == std::string::npos && port_text.size() <= 5,
                     "--session-store '", address, "': the port '", port_text, "' is not a number");
  const int port = std::stoi(port_text);
  RIGLOC_CHECK_INPUT(port >= 1 && port <= 65535, "--session-store '", address, "': port ", port,
                     " is outside 1..65535");
  RIGLOC_CHECK_INPUT(host.find_first_of("/@ ") == std::string::npos, "--session-store '", address,
                     "': the host '", host, "' is not a host name or address (no user, path or spaces)");
  return {host, port};
}

void SessionStoreOptions::Check() const {
  ParseRedisAddress(address);
  RIGLOC_CHECK_INPUT(!replica_id.empty() && replica_id.size() <= 128 &&
                         replica_id.find_first_of(" \t\r\n") == std::string::npos,
                     "--replica-id '", replica_id, "': 1 to 128 characters without spaces");
  RIGLOC_CHECK_INPUT(replica_id.find("$(") == std::string::npos && replica_id.find("${") == std::string::npos,
                     "--replica-id '", replica_id,
                     "' is a variable nobody expanded (leave the flag out: the default is the host name, "
                     "which is the pod's name on Kubernetes)");
  RIGLOC_CHECK_INPUT(ttl_s > 0 && std::isfinite(ttl_s), "session store: ttl_s = ", ttl_s, " must be > 0");
  RIGLOC_CHECK_INPUT(timeout_s > 0 && timeout_s <= 10, "--session-store-timeout = ", timeout_s,
                     " s: expected 0 < timeout <= 10");
  RIGLOC_CHECK_INPUT(retry_s > 0 && std::isfinite(retry_s), "session store: retry_s = ", retry_s, " must be > 0");
}

SessionStore::SessionStore(SessionStoreOptions options) : options_(std::move(options)) {
  options_.Check();
  std::tie(host_, port_) = ParseRedisAddress(options_.address);
  std::string error;
  {
    std::lock_guard<std::mutex> lock(read_mutex_);
    if (!Connect(&reader_, &error))
      spdlog::warn("session store {}: {}; degraded (sessions stay in memory) until it answers",
                   EscapeForLog(options_.address), EscapeForLog(error));
  }
  writer_thread_ = std::thread([this] { Write(); });
}

SessionStore::~SessionStore() {
  Flush(Clock::now() + std::chrono::seconds(2));
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  wake_.notify_all();
  writer_thread_.join();
  Disconnect(&writer_);
  Disconnect(&reader_);
}

std::string SessionStore::Key(const char* kind, const std::string& vehicle) const {
  return options_.key_prefix + kind + ":" + vehicle;
}

void SessionStore::MarkUp(bool up, const std::string& why) {
  if (up_.exchange(up) == up) return;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    state_changed_ = Clock::now();
  }
  if (up) spdlog::info("session store {}: up", EscapeForLog(options_.address));
  else
    spdlog::warn("session store {}: {}; degraded: sessions go on in memory, opens start fresh",
                 EscapeForLog(options_.address), EscapeForLog(why));
}

bool SessionStore::Connect(Connection* connection, std::string* error) {
  if (connection->context) return true;
  const auto now = Clock::now();
  if (connection->last_attempt != Clock::time_point{} &&
      now - connection->last_attempt < std::chrono::duration<double>(options_.retry_s)) {
    *error = "Redis at " + host_ + ":" + std::to_string(port_) + " is unreachable (retrying; last: " +
             connection->last_error + ")";
    return false;
  }
  connection->last_attempt = now;
  redisContext* context = redisConnectWithTimeout(host_.c_str(), port_, ToTimeval(options_.timeout_s));
  if (!context || context->err) {
    *error = "cannot connect to Redis at " + host_ + ":" + std::to_string(port_) + ": " +
             (context ? context->errstr : "out of memory");
    if (context) redisFree(context);
    connection->last_error = *error;
    MarkUp(false, *error);
    return false;
  }
  redisSetTimeout(context, ToTimeval(options_.timeout_s));
  if (!options_.password.empty()) {  // Redis's requirepass (AUTH before any command)
    Reply reply = Command(context, {"AUTH", options_.password});
    if (!reply || reply->type != REDIS_REPLY_STATUS) {
      *error = "Redis at " + host_ + ":" + std::to_string(port_) + ": AUTH failed: " +
               (reply ? (reply->type == REDIS_REPLY_ERROR ? reply->str : "unexpected reply") : context->errstr);
      redisFree(context);
      connection->last_error = *error;
      MarkUp(false, *error);
      return false;
    }
  }
  connection->context = context;
  MarkUp(true, "");
  return true;
}

void SessionStore::Disconnect(Connection* connection) {
  if (connection->context) redisFree(connection->context);
  connection->context = nullptr;
}

bool SessionStore::ReaderAnswered(const void* reply_pointer, bool expected, const char* what, std::string* error) {
  const auto* reply = static_cast<const redisReply*>(reply_pointer);
  if (reply && expected) {
    MarkUp(true, "");
    return true;
  }
  *error = "Redis at " + host_ + ":" + std::to_string(port_) + ": " + what + " failed: " +
           (reply ? (reply->type == REDIS_REPLY_ERROR ? reply->str : "unexpected reply") : reader_.context->errstr);
  ++errors_;
  if (!reply) {  // the connection is unusable
    Disconnect(&reader_);
    MarkUp(false, *error);
  } else if (RefusesEveryCommand(reply)) {
    MarkUp(false, *error);
  }
  return false;
}

std::optional<uint64_t> SessionStore::Acquire(const std::string& vehicle, std::string* error) {
  std::lock_guard<std::mutex> lock(read_mutex_);
  if (!Connect(&reader_, error)) return std::nullopt;
  Reply reply = Command(reader_.context, {"EVAL", kAcquire, "2", Key("gen", vehicle), Key("lease", vehicle),
                                          options_.replica_id, Milliseconds(options_.ttl_s)});
  if (!ReaderAnswered(reply.get(), reply && reply->type == REDIS_REPLY_INTEGER, "acquiring the lease", error))
    return std::nullopt;
  return static_cast<uint64_t>(reply->integer);
}

std::optional<std::string> SessionStore::Load(const std::string& vehicle, std::string* error) {
  error->clear();
  std::lock_guard<std::mutex> lock(read_mutex_);
  ++loads_;
  if (!Connect(&reader_, error)) return std::nullopt;
  Reply reply = Command(reader_.context, {"GET", Key("snap", vehicle)});
  if (!ReaderAnswered(reply.get(), reply && (reply->type == REDIS_REPLY_STRING || reply->type == REDIS_REPLY_NIL),
                      "reading the snapshot", error))
    return std::nullopt;
  if (reply->type == REDIS_REPLY_NIL) return std::nullopt;
  ++loads_found_;
  return std::string(reply->str, reply->len);
}

void SessionStore::Save(const std::string& vehicle, uint64_t generation, std::string bytes,
                        std::vector<std::pair<std::string, std::string>> new_nodes,
                        std::vector<std::string> node_ids) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto [it, inserted] = queue_.try_emplace(vehicle);
    if (inserted) order_.push_back(vehicle);
    Pending& pending = it->second;
    // An unwritten older snapshot's new nodes are still to be written, if this one names them.
    std::map<std::string, std::string> nodes;
    const std::set<std::string> named(node_ids.begin(), node_ids.end());
    if (!pending.release)
      for (auto& [id, blob] : pending.new_nodes)
        if (named.count(id)) nodes.emplace(id, std::move(blob));
    for (auto& [id, blob] : new_nodes) nodes[id] = std::move(blob);
    pending = Pending{generation, std::move(bytes), false, std::move(nodes), std::move(node_ids)};
  }
  wake_.notify_one();
}

bool SessionStore::TakeResendAll(const std::string& vehicle) {
  std::lock_guard<std::mutex> lock(mutex_);
  return resend_all_.erase(vehicle) > 0;
}

std::optional<std::map<std::string, std::string>> SessionStore::LoadNodes(const std::string& vehicle,
                                                                         const std::vector<std::string>& ids,
                                                                         std::string* error) {
  std::map<std::string, std::string> blobs;
  if (ids.empty()) return blobs;
  std::lock_guard<std::mutex> lock(read_mutex_);
  if (!Connect(&reader_, error)) return std::nullopt;
  std::vector<std::string> command = {"MGET"};
  for (const std::string& id : ids) command.push_back(Key("obs", vehicle) + ":" + id);
  Reply reply = Command(reader_.context, command);
  if (!ReaderAnswered(reply.get(), reply && reply->type == REDIS_REPLY_ARRAY && reply->elements == ids.size(),
                      "reading the window's observations", error))
    return std::nullopt;
  for (size_t k = 0; k < ids.size(); ++k) {
    const redisReply* element = reply->element[k];
    if (element->type != REDIS_REPLY_STRING) {
      *error = "the observations of window node " + ids[k] + " are missing from the store (expired or lost)";
      return std::nullopt;
    }
    blobs.emplace(ids[k], std::string(element->str, element->len));
  }
  return blobs;
}

void SessionStore::Release(const std::string& vehicle, uint64_t generation) {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto [it, inserted] = queue_.try_emplace(vehicle);
    if (inserted) order_.push_back(vehicle);
    it->second = Pending{generation, {}, true, {}, {}};
  }
  wake_.notify_one();
}

bool SessionStore::Flush(Clock::time_point deadline) {
  std::unique_lock<std::mutex> lock(mutex_);
  return written_.wait_until(lock, deadline, [this] { return queue_.empty() && !in_flight_; });
}

bool SessionStore::FlushVehicle(const std::string& vehicle, Clock::time_point deadline) {
  std::unique_lock<std::mutex> lock(mutex_);
  const auto queued = std::find(order_.begin(), order_.end(), vehicle);
  if (queued != order_.end() && queued != order_.begin()) {  // next, ahead of the other vehicles
    order_.erase(queued);
    order_.push_front(vehicle);
    wake_.notify_one();
  }
  return written_.wait_until(lock, deadline, [&] {
    return queue_.find(vehicle) == queue_.end() && !(in_flight_ && in_flight_vehicle_ == vehicle);
  });
}

void SessionStore::SetLeaseLostCallback(LeaseLost callback) {
  std::lock_guard<std::mutex> lock(callback_mutex_);
  on_lease_lost_ = std::move(callback);
}

bool SessionStore::WriteOne(const std::string& vehicle, const Pending& pending) {
  std::string error;
  if (!Connect(&writer_, &error)) return false;
  const auto start = Clock::now();
  std::vector<std::string> save = {"EVAL", kSave, "", Key("gen", vehicle), Key("lease", vehicle), Key("snap", vehicle)};
  if (!pending.release) {
    const std::string nodes = Key("obs", vehicle) + ":";
    for (const auto& [id, blob] : pending.new_nodes) save.push_back(nodes + id);
    for (const std::string& id : pending.node_ids)
      if (!pending.new_nodes.count(id)) save.push_back(nodes + id);
    save[2] = std::to_string(save.size() - 3);
    for (const std::string& value : {std::to_string(pending.generation), options_.replica_id,
                                     Milliseconds(options_.ttl_s), pending.bytes,
                                     std::to_string(pending.new_nodes.size())})
      save.push_back(value);
    for (const auto& [id, blob] : pending.new_nodes) save.push_back(blob);
  }
  Reply reply = pending.release
                    ? Command(writer_.context, {"EVAL", kRelease, "3", Key("gen", vehicle), Key("lease", vehicle),
                                                Key("snap", vehicle), std::to_string(pending.generation)})
                    : Command(writer_.context, save);
  if (!reply) {
    error = "Redis at " + host_ + ":" + std::to_string(port_) + ": writing failed: " + writer_.context->errstr;
    Disconnect(&writer_);
    MarkUp(false, error);
    return false;
  }
  if (!RefusesEveryCommand(reply.get())) MarkUp(true, "");
  if (reply->type == REDIS_REPLY_INTEGER && (reply->integer == 1 || reply->integer == 2)) {
    if (pending.release) {
      ++releases_;
    } else {
      ++writes_;
      size_t bytes = pending.bytes.size();
      for (const auto& [id, blob] : pending.new_nodes) bytes += blob.size();
      write_bytes_ += bytes;
      if (reply->integer == 2) {
        std::lock_guard<std::mutex> lock(mutex_);
        resend_all_.insert(vehicle);
      }
      last_write_ms_ = std::chrono::duration<double, std::milli>(Clock::now() - start).count();
      std::lock_guard<std::mutex> lock(mutex_);
      KeepRecent(&write_ms_, last_write_ms_);
    }
    return true;
  }
  if (reply->type == REDIS_REPLY_STRING) {  // fenced: another generation owns the vehicle
    ++writes_refused_;
    const std::string owner(reply->str, reply->len);
    std::lock_guard<std::mutex> lock(callback_mutex_);
    if (on_lease_lost_) on_lease_lost_(vehicle, pending.generation, owner);
    return true;
  }
  ++errors_;
  if (RefusesEveryCommand(reply.get())) MarkUp(false, std::string("Redis refuses the store's commands: ") + reply->str);
  spdlog::error("session store: unexpected answer to a {} of '{}': {}", pending.release ? "release" : "write",
                EscapeForLog(vehicle), reply->type == REDIS_REPLY_ERROR ? EscapeForLog(reply->str) : "?");
  return true;  // not retried: the same script would fail again
}

void SessionStore::Ping() {
  std::string error;
  if (!Connect(&writer_, &error)) return;
  Reply reply = Command(writer_.context, {"PING"});
  if (!reply) {
    error = "Redis at " + host_ + ":" + std::to_string(port_) + ": PING failed: " + writer_.context->errstr;
    Disconnect(&writer_);
    MarkUp(false, error);
    return;
  }
  if (reply->type == REDIS_REPLY_STATUS) MarkUp(true, "");
  else MarkUp(false, "Redis at " + host_ + ":" + std::to_string(port_) + ": PING answered " +
                         (reply->type == REDIS_REPLY_ERROR ? reply->str : "unexpectedly"));
}

void SessionStore::Write() {
  std::unique_lock<std::mutex> lock(mutex_);
  while (true) {
    // Idle for a second: a PING keeps up() true to what Redis does.
    if (!wake_.wait_for(lock, std::chrono::seconds(1), [this] { return stop_ || !order_.empty(); })) {
      lock.unlock();
      Ping();
      lock.lock();
      continue;
    }
    if (order_.empty() && stop_) return;
    const std::string vehicle = order_.front();
    order_.pop_front();
    auto it = queue_.find(vehicle);
    Pending pending = std::move(it->second);
    queue_.erase(it);
    in_flight_ = true;
    in_flight_vehicle_ = vehicle;
    lock.unlock();
    const bool done = WriteOne(vehicle, pending);
    lock.lock();
    in_flight_ = false;
    if (!done) {
      ++writes_failed_;
      // Kept for when Redis is back, unless a newer one came meanwhile.
      auto [again, inserted] = queue_.try_emplace(vehicle, std::move(pending));
      if (inserted) order_.push_front(vehicle);
      if (stop_) return;
      // Wait for the next reconnect attempt (or a stop) before trying again.
      wake_.wait_for(lock, std::chrono::duration<double>(options_.retry_s), [this] { return stop_; });
      if (stop_) return;
    }
    written_.notify_all();  // Flush (all written) and FlushVehicle (this one) wait for it
  }
}

void SessionStore::CountEncode(double ms) {
  std::lock_guard<std::mutex> lock(mutex_);
  KeepRecent(&encode_ms_, ms);
}

void SessionStore::AddStats(v1::SessionStoreStats* out) const {
  out->set_configured(true);
  out->set_up(up_);
  out->set_writes(writes_);
  out->set_write_bytes(write_bytes_);
  out->set_writes_failed(writes_failed_);
  out->set_writes_refused(writes_refused_);
  out->set_releases(releases_);
  out->set_loads(loads_);
  out->set_loads_found(loads_found_);
  out->set_resumed(resumed_);
  out->set_snapshots_refused(snapshots_refused_);
  out->set_last_write_ms(last_write_ms_);
  out->set_replica_id(options_.replica_id);
  std::lock_guard<std::mutex> lock(mutex_);
  out->set_queued(queue_.size());
  if (!write_ms_.empty()) {
    out->set_write_ms_median(Percentile(write_ms_, 0.5));
    out->set_write_ms_p99(Percentile(write_ms_, 0.99));
  }
  if (!encode_ms_.empty()) {
    out->set_encode_ms_median(Percentile(encode_ms_, 0.5));
    out->set_encode_ms_p99(Percentile(encode_ms_, 0.99));
  }
  out->set_state_s(std::chrono::duration<double>(Clock::now() - state_changed_).count());
}

}  // namespace rigloc
