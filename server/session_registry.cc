#include "server/session_registry.h"

#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <cerrno>
#include <algorithm>
#include <cstring>
#include <sstream>
#include <vector>

#include <grpcpp/grpcpp.h>
#include <spdlog/spdlog.h>

#include "proto/convert.h"
#include "proto/service_convert.h"

namespace rigloc {
namespace {

using Clock = std::chrono::steady_clock;

std::function<void()> LowerPriority(int nice) {
  if (nice <= 0) return nullptr;
  return [nice] {
    // Per thread on Linux: setpriority on the thread id; threads started from here inherit it.
    if (setpriority(PRIO_PROCESS, static_cast<id_t>(::syscall(SYS_gettid)), nice) != 0)
      spdlog::warn("session worker: could not lower its priority (nice {}): {}", nice,
                   std::strerror(errno));
  };
}

// Adds the counters of `from` to `to` (the latency fields are not counters).
void AddCounters(const v1::SessionStats& from, v1::SessionStats* to) {
  to->set_frames_received(to->frames_received() + from.frames_received());
  to->set_frames_localized(to->frames_localized() + from.frames_localized());
  to->set_frames_dropped(to->frames_dropped() + from.frames_dropped());
  to->set_localizations_succeeded(to->localizations_succeeded() + from.localizations_succeeded());
  to->set_fusion_accepted(to->fusion_accepted() + from.fusion_accepted());
  to->set_fusion_gated(to->fusion_gated() + from.fusion_gated());
  to->set_vio_motions(to->vio_motions() + from.vio_motions());
  to->set_gps_fixes(to->gps_fixes() + from.gps_fixes());
  to->set_errors(to->errors() + from.errors());
  to->set_responses_dropped(to->responses_dropped() + from.responses_dropped());
  to->set_refused(to->refused() + from.refused());
  to->set_deferred_released(to->deferred_released() + from.deferred_released());
}

}  // namespace

std::string PeerAddress(const std::string& peer) {
  const size_t colon = peer.rfind(':');
  const size_t scheme = peer.find(':');
  if (colon == std::string::npos || colon == scheme) return peer;
  return peer.substr(0, colon);
}

SessionRegistry::SessionRegistry(const MapStore& maps, SessionOptions options,
                                 ServerMetrics* metrics, SessionStore* store)
    : maps_(maps),
      options_([&] {
        std::string error;
        RIGLOC_CHECK_INPUT(options.IsValid(&error), "session options: ", error);
        return options;
      }()),
      pool_("session worker", options_.threads, /*max_queued=*/1 << 20,
            LowerPriority(options_.worker_nice)),
      context_{&maps_, &options_, &pool_, &watchdog_, metrics, store,
               [this](const v1::SessionStats& stats) { CountEnded(stats, &region_left_); }},
      refusal_log_(std::chrono::seconds(5)) {
  if (store)
    store->SetLeaseLostCallback([this](const std::string& id, uint64_t generation, const std::string& owner) {
      OnLeaseLost(id, generation, owner);
    });
  reaper_ = std::thread([this] { Reap(); });
}

SessionRegistry::~SessionRegistry() {
  // Waits for a callback in progress; none comes after.
  if (context_.store) context_.store->SetLeaseLostCallback(nullptr);
  {
    std::lock_guard<std::mutex> lock(reaper_mutex_);
    stop_ = true;
  }
  reaper_wake_.notify_all();
  reaper_.join();
  std::map<std::string, std::shared_ptr<Session>> sessions;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    sessions.swap(sessions_);
  }
  for (auto& [id, session] : sessions) session->End(v1::CLOSE_CODE_DRAINING, "the server stopped");
  pool_.Stop();
}

SessionRegistry::OpenResult SessionRegistry::Refuse(OpenResult result, int code,
                                                    std::string message, const std::string& peer) {
  result.error_code = code;
  result.error = std::move(message);
  {
    std::lock_guard<std::mutex> lock(mutex_);
    ++refused_;
  }
  uint64_t suppressed = 0;
  if (refusal_log_.Allow(&suppressed))
    spdlog::warn("session from {} refused: {} ({} similar refusals not logged in the last 5 s)",
                 EscapeForLog(peer), EscapeForLog(result.error), suppressed);
  return result;
}

std::map<std::string, std::shared_ptr<Session>>::iterator SessionRegistry::OldestDetached(
    const std::string& peer, const std::vector<std::shared_ptr<Session>>& excluded) {
  const auto now = Clock::now();
  auto oldest = sessions_.end();
  double oldest_seconds = -1;
  for (auto it = sessions_.begin(); it != sessions_.end(); ++it) {
    if (!peer.empty() && it->second->peer() != peer) continue;
    if (std::find(excluded.begin(), excluded.end(), it->second) != excluded.end()) continue;
    const double seconds = it->second->detached_seconds(now);
    if (seconds > oldest_seconds) {
      oldest_seconds = seconds;
      oldest = it;
    }
  }
  return oldest;
}

namespace {

// An OpenSession request, converted and checked field by field before any session is touched.
struct OpenRequest {
  std::optional<RigCalibration> rig;
  std::string rig_bytes;  // the rig as sent, to compare with a held session's
  LocalizationMode mode = LocalizationMode::kRig;
  bool return_inliers = true;
  std::optional<double> ratio;
};
OpenRequest ParseOpen(const v1::OpenSession& request, LocalizationMode default_mode) {
  OpenRequest open;
  CheckVehicleId(request.vehicle_id(), "open.vehicle_id");
  if (request.has_rig()) {
    open.rig = FromProto(request.rig(), "open.rig");
    request.rig().SerializeToString(&open.rig_bytes);
  }
  open.mode = ModeFromProto(request.options().mode(), default_mode, "open.options.mode");
  open.return_inliers = !request.options().has_return_inliers() || request.options().return_inliers();
  open.ratio = RatioFromProto(request.options(), "open.options.ratio");
  return open;
}

}  // namespace

std::optional<std::string> SessionRegistry::AdmitLocked(const std::string& peer,
                                                        std::vector<std::shared_ptr<Session>>* evicted) {
  // Detached sessions give up their slots before a new vehicle is refused; the victims are
  // chosen first and evicted only if the open then succeeds.
  size_t of_peer = 0;
  for (const auto& [other_id, other] : sessions_) of_peer += other->peer() == peer;
  size_t total = sessions_.size();
  while (of_peer >= options_.max_sessions_per_peer || total >= options_.max_sessions) {
    const bool peer_full = of_peer >= options_.max_sessions_per_peer;
    auto victim = OldestDetached(peer_full ? peer : std::string(), *evicted);
    if (victim == sessions_.end())
      return peer_full ? "client " + peer + " holds its maximum of " +
                             std::to_string(options_.max_sessions_per_peer) +
                             " sessions (--max-sessions-per-peer); close one or retry after the idle timeout"
                       : "the server holds its maximum of " + std::to_string(options_.max_sessions) +
                             " sessions; retry later or on another replica";
    if (victim->second->peer() == peer) --of_peer;
    --total;
    evicted->push_back(victim->second);
  }
  return std::nullopt;
}

// What the session store holds for a vehicle at its open: the new lease and the stored
// snapshot, if it can be resumed (else a note saying why not).
struct SessionRegistry::StoredSession {
  std::optional<uint64_t> generation;
  std::optional<SessionSnapshot> snapshot;
  std::string note;
};

SessionRegistry::StoredSession SessionRegistry::LookUpStore(const std::string& id, const std::string& rig_bytes) {
  StoredSession stored;
  SessionStore* store = context_.store;
  if (!store) return stored;
  std::string error;
  stored.generation = store->Acquire(id, &error);
  if (!stored.generation) {
    stored.note = "the session store is unreachable (" + error + "); the session is kept in this server's memory only";
    return stored;
  }
  // The session this server holds is current when nobody took the lease since it did.
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = sessions_.find(id);
    if (it != sessions_.end() && !it->second->closed() && it->second->lease_generation() + 1 == *stored.generation)
      return stored;
  }
  const std::optional<std::string> bytes = store->Load(id, &error);
  if (!bytes) {
    if (!error.empty()) stored.note = "the session store could not be read (" + error + "); the session starts fresh";
    return stored;
  }
  try {
    const std::vector<std::string> ids = SnapshotNodeIds(*bytes);
    const auto nodes = store->LoadNodes(id, ids, &error);
    RIGLOC_CHECK_INPUT(nodes.has_value(), "session snapshot: ", error);
    SessionSnapshot snapshot = DecodeSessionSnapshot(*bytes, *nodes);
    RIGLOC_CHECK_INPUT(snapshot.vehicle_id == id, "session snapshot: of vehicle '", snapshot.vehicle_id,
                       "', not '", id, "'");
    RIGLOC_CHECK_INPUT(snapshot.map_frame == maps_.Current()->frame(),
                       "session snapshot: written on a map in another frame (", snapshot.map_frame, ")");
    RIGLOC_CHECK_INPUT(rig_bytes.empty() || rig_bytes == snapshot.rig_bytes,
                       "session snapshot: open.rig differs from the stored session's rig");
    stored.snapshot = std::move(snapshot);
  } catch (const InputError& refused) {
    store->CountRefusedSnapshot();
    stored.note = std::string("the stored session was not resumed: ") + refused.what() + "; the session starts fresh";
    const LogFields fields(id);
    spdlog::warn("session '{}': {}", EscapeForLog(id), EscapeForLog(stored.note));
  }
  return stored;
}

void SessionRegistry::OnLeaseLost(const std::string& id, uint64_t generation, const std::string& owner) {
  std::shared_ptr<Session> session;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = sessions_.find(id);
    if (it == sessions_.end() || it->second->lease_generation() != generation) return;
    // Ended already (a drain or a region handover whose last write came after the next
    // replica's open): counted when it ended; the reaper forgets it.
    if (it->second->closed()) return;
    session = it->second;
    sessions_.erase(it);
    ++moved_;
  }
  CountEnded(session->Stats(), nullptr);
  const std::string reason = "vehicle '" + id + "' was taken over on another replica (lease " + owner +
                             "); this server's session ended";
  session->End(v1::CLOSE_CODE_MOVED, reason);
  const LogFields fields(id);
  spdlog::info("session '{}': {}", EscapeForLog(id), EscapeForLog(reason));
}

SessionRegistry::OpenResult SessionRegistry::Open(const v1::OpenSession& request,
                                                  const std::string& peer, StreamId stream,
                                                  std::shared_ptr<ResponseSink> sink) {
  OpenResult result;
  const std::string& id = request.vehicle_id();
  OpenRequest open;
  try {
    open = ParseOpen(request, maps_.Current()->options().mode);
  } catch (const InputError& error) {
    return Refuse(result, grpc::StatusCode::INVALID_ARGUMENT, error.what(), peer);
  }
  if (draining_)  // checked again under the lock; this one spares the store a lease
    return Refuse(result, grpc::StatusCode::UNAVAILABLE,
                  "the server is draining (shutting down); reconnect, to another replica if "
                  "there is one, and open the session again", peer);
  // The store's round trips (lease, snapshot) happen before the registry's lock is taken.
  StoredSession stored = LookUpStore(id, open.rig_bytes);
  AttachInfo info;
  info.note = stored.note;
  std::shared_ptr<Session> session;
  std::vector<std::shared_ptr<Session>> evicted;
  std::shared_ptr<Session> stale;
  {
    std::unique_lock<std::mutex> lock(mutex_);
    // A refusal: the lock is released first (Refuse logs and counts).
    auto refuse = [&](int code, const std::string& message) {
      lock.unlock();
      return Refuse(result, code, message, peer);
    };
    if (draining_)
      return refuse(grpc::StatusCode::UNAVAILABLE,
                    "the server is draining (shutting down); reconnect, to another replica if "
                    "there is one, and open the session again");
    auto it = sessions_.find(id);
    if (it != sessions_.end() && it->second->closed()) {  // ended, not yet forgotten
      sessions_.erase(it);
      it = sessions_.end();
    }
    // Held here, but another replica took the vehicle since: the store's state is newer.
    if (it != sessions_.end() && stored.generation &&
        it->second->lease_generation() + 1 != *stored.generation) {
      stale = it->second;
      sessions_.erase(it);
      it = sessions_.end();
    }
    if (it != sessions_.end()) {
      session = it->second;
      if (open.rig && open.rig_bytes != session->rig_bytes())
        return refuse(grpc::StatusCode::INVALID_ARGUMENT,
                      "open.rig differs from the rig of vehicle '" + id +
                          "''s open session; close that session first or leave open.rig empty "
                          "to resume it");
      info.resumed = true;
      info.resumed_from = "memory";
    } else {
      std::optional<RigCalibration> rig = std::move(open.rig);
      std::string rig_bytes = open.rig_bytes;
      LocalizationMode mode = open.mode;
      bool return_inliers = open.return_inliers;
      std::optional<double> ratio = open.ratio;
      if (stored.snapshot) {  // the stored session's own settings, as an in-memory resume keeps
        v1::RigCalibration stored_rig;
        try {
          RIGLOC_CHECK_INPUT(stored_rig.ParseFromString(stored.snapshot->rig_bytes),
                             "session snapshot: its rig does not parse");
          rig = FromProto(stored_rig, "session snapshot: rig");
          rig_bytes = stored.snapshot->rig_bytes;
          mode = stored.snapshot->mode;
          return_inliers = stored.snapshot->return_inliers;
          ratio = stored.snapshot->ratio;
        } catch (const InputError& error) {
          info.note = std::string("the stored session was not resumed: ") + error.what();
          stored.snapshot.reset();
          if (!open.rig) rig.reset();
        }
      }
      if (!rig) {
        std::ostringstream message;
        message << "open.rig is missing (required for a new session): vehicle '" << EscapeForLog(id)
                << "' has no session to resume (a detached one is kept " << options_.detached_timeout_s
                << " s, --session-detached-timeout)";
        if (!info.note.empty()) message << " (" << info.note << ")";
        return refuse(grpc::StatusCode::INVALID_ARGUMENT, message.str());
      }
      if (const std::optional<std::string> full = AdmitLocked(peer, &evicted))
        return refuse(grpc::StatusCode::RESOURCE_EXHAUSTED, *full);
      try {
        session = std::make_shared<Session>(id, peer, std::move(*rig), rig_bytes, mode, return_inliers, ratio,
                                            context_);
      } catch (const InputError& error) {
        return refuse(grpc::StatusCode::INVALID_ARGUMENT, error.what());
      }
      if (stored.snapshot) {
        try {
          session->Restore(*stored.snapshot);
          info.resumed = true;
          info.resumed_from = "store";
          context_.store->CountResumed();
        } catch (const InputError& error) {
          context_.store->CountRefusedSnapshot();
          info.note = std::string("the stored session was not resumed: ") + error.what() + "; the session starts fresh";
          if (!open.rig)
            return refuse(grpc::StatusCode::INVALID_ARGUMENT,
                          "open.rig is missing (required for a new session) (" + info.note + ")");
          session = std::make_shared<Session>(id, peer, std::move(*open.rig), open.rig_bytes, open.mode,
                                              open.return_inliers, open.ratio, context_);
        }
      }
      for (const auto& victim : evicted) sessions_.erase(victim->vehicle_id());
      evicted_ += evicted.size();
      sessions_[id] = session;
    }
    if (stored.generation) session->set_lease_generation(*stored.generation);
    // Under the registry's lock, so that neither the reaper nor another open ends the session
    // between its admission and its attachment.
    if (!session->Attach(stream, std::move(sink), info))
      return refuse(grpc::StatusCode::UNAVAILABLE, "the session ended while opening; open it again");
    ++(info.resumed ? resumed_ : opened_);
  }
  if (stale) {
    CountEnded(stale->Stats(), nullptr);
    stale->End(v1::CLOSE_CODE_MOVED, "vehicle '" + id + "' was taken over on another replica since; resumed from the store");
  }
  for (const auto& victim : evicted) {
    CountEnded(victim->Stats(), nullptr);
    victim->End(v1::CLOSE_CODE_EXPIRED, "evicted: detached, and its slot was needed");
    const LogFields fields(victim->vehicle_id());
    spdlog::info("session '{}' evicted (detached) to admit '{}'", EscapeForLog(victim->vehicle_id()),
                 EscapeForLog(id));
  }
  const LogFields fields(id);
  spdlog::info("session '{}' {} from {}{}", EscapeForLog(id),
               info.resumed ? "resumed (" + info.resumed_from + ")" : std::string("opened"), EscapeForLog(peer),
               info.note.empty() ? std::string() : " (" + EscapeForLog(info.note) + ")");
  result.resumed = info.resumed;
  result.session = std::move(session);
  return result;
}

bool SessionRegistry::Close(const std::shared_ptr<Session>& session, StreamId stream) {
  if (!session->Close(stream)) return false;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = sessions_.find(session->vehicle_id());
    if (it != sessions_.end() && it->second == session) sessions_.erase(it);
  }
  CountEnded(session->Stats(), &closed_);
  const LogFields fields(session->vehicle_id());
  spdlog::info("session '{}' closed", EscapeForLog(session->vehicle_id()));
  return true;
}

void SessionRegistry::CountEnded(const v1::SessionStats& stats, uint64_t* counter) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (counter) ++*counter;
  AddCounters(stats, &ended_);
}

size_t SessionRegistry::ExpireIdle(Clock::time_point now) {
  std::vector<std::pair<std::shared_ptr<Session>, std::string>> expired;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    for (auto it = sessions_.begin(); it != sessions_.end();) {
      const Session& session = *it->second;
      const double idle = session.idle_seconds(now);
      const double detached = session.detached_seconds(now);
      std::ostringstream reason;
      if (session.closed()) {
        reason << "ended";
      } else if (detached > options_.detached_timeout_s) {
        reason << "expired: detached for more than " << options_.detached_timeout_s << " s";
      } else if (idle > options_.idle_timeout_s) {
        reason << "expired: idle for more than " << options_.idle_timeout_s << " s";
      } else {
        ++it;
        continue;
      }
      expired.emplace_back(it->second, reason.str());
      it = sessions_.erase(it);
    }
  }
  for (const auto& [session, reason] : expired) {
    if (session->closed()) continue;  // ended by a drain, an eviction or a close; counted there
    CountEnded(session->Stats(), &expired_);
    session->End(v1::CLOSE_CODE_EXPIRED, reason);
    const LogFields fields(session->vehicle_id());
    spdlog::info("session '{}' {}", EscapeForLog(session->vehicle_id()), reason);
  }
  return expired.size();
}

void SessionRegistry::SetStallCallback(std::function<void(bool)> callback) {
  std::lock_guard<std::mutex> lock(callback_mutex_);
  on_stall_ = std::move(callback);
}

void SessionRegistry::CheckWatchdog(Clock::time_point now) {
  const auto overdue = watchdog_.OverdueAt(now, options_.localization_budget_s);
  bool changed = false;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    const bool stalled = !overdue.empty();
    if (stalled && !stalled_) overdue_ += overdue.size();
    changed = stalled != stalled_;
    stalled_ = stalled;
  }
  for (const auto& task : overdue)
    if (changed) spdlog::error("watchdog: {} has run for {:.1f} s (budget {} s); health NOT_SERVING",
                               EscapeForLog(task.what), task.seconds, options_.localization_budget_s);
  if (changed && overdue.empty()) spdlog::warn("watchdog: no localization is overdue any more");
  // Called under callback_mutex_, so that SetStallCallback waits for a call in progress.
  std::lock_guard<std::mutex> lock(callback_mutex_);
  if (changed && on_stall_) on_stall_(!overdue.empty());
}

void SessionRegistry::StartDrain() {
  std::vector<std::shared_ptr<Session>> sessions;
  {
    // Under the lock, so that no open admits a session that this drain does not see.
    std::lock_guard<std::mutex> lock(mutex_);
    if (draining_) return;
    draining_ = true;
    for (const auto& [id, session] : sessions_) sessions.push_back(session);
  }
  spdlog::info("draining {} sessions", sessions.size());
  for (const auto& session : sessions)
    session->EndAfterPendingWork(
        v1::CLOSE_CODE_DRAINING,
        "the server is draining (shutting down): reconnect and open the session again",
        [this](const v1::SessionStats& stats) { CountEnded(stats, &drained_); });
}

size_t SessionRegistry::EndAllForMapChange(const std::string& reason) {
  std::vector<std::shared_ptr<Session>> sessions;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    for (const auto& [id, session] : sessions_) sessions.push_back(session);
  }
  for (const auto& session : sessions)
    session->EndAfterPendingWork(v1::CLOSE_CODE_MAP_CHANGED, reason,
                                 [this](const v1::SessionStats& stats) { CountEnded(stats, &map_changed_); });
  return sessions.size();
}

bool SessionRegistry::WaitDrained(Clock::time_point deadline) const {
  while (true) {
    bool all_ended = true;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      for (const auto& [id, session] : sessions_) all_ended = all_ended && session->closed();
    }
    if (all_ended && pool_.queued() == 0 && pool_.running() == 0) return true;
    if (Clock::now() >= deadline) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
}

size_t SessionRegistry::num_sessions() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return sessions_.size();
}

void SessionRegistry::AddServerStats(v1::ServerStats* out) const {
  v1::SessionStats totals;
  std::vector<std::shared_ptr<Session>> live;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    for (const auto& [id, session] : sessions_) live.push_back(session);
  }
  // Session locks one at a time, never under mutex_. A snapshot: a session that ends during
  // the call may be counted both live and ended.
  for (const auto& session : live)
    if (!session->closed()) AddCounters(session->Stats(), &totals);
  std::lock_guard<std::mutex> lock(mutex_);
  AddCounters(ended_, &totals);
  out->set_sessions_live(live.size());
  out->set_sessions_opened(opened_);
  out->set_sessions_resumed(resumed_);
  out->set_sessions_closed(closed_);
  out->set_sessions_expired(expired_);
  out->set_sessions_refused(refused_);
  out->set_sessions_evicted(evicted_);
  out->set_sessions_drained(drained_);
  out->set_sessions_map_changed(map_changed_);
  out->set_sessions_moved(moved_);
  out->set_sessions_region_left(region_left_);
  out->set_draining(draining_);
  out->set_localizations_overdue(overdue_);
  *out->mutable_session_totals() = totals;
}

void SessionRegistry::Reap() {
  std::unique_lock<std::mutex> lock(reaper_mutex_);
  while (!stop_) {
    reaper_wake_.wait_for(lock, std::chrono::milliseconds(500));
    if (stop_) break;
    lock.unlock();
    const auto now = Clock::now();
    ExpireIdle(now);
    CheckWatchdog(now);
    lock.lock();
  }
}

}  // namespace rigloc
