#include "server/metrics.h"

#include <grpcpp/support/status.h>
#include <prometheus/collectable.h>
#include <prometheus/text_serializer.h>

#include <sstream>
#include <vector>

namespace rigloc {
namespace {

using prometheus::ClientMetric;
using prometheus::MetricFamily;
using prometheus::MetricType;

// Seconds, 0.5 ms .. 10 s: a VIO update takes well under a millisecond, a localization a few
// to hundreds of milliseconds, a stuck one the watchdog's budget.
const prometheus::Histogram::BucketBoundaries& LatencyBuckets() {
  static const prometheus::Histogram::BucketBoundaries buckets = {
      0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10};
  return buckets;
}

const char* StatusCodeName(int code) {
  switch (code) {
    case grpc::StatusCode::OK: return "OK";
    case grpc::StatusCode::CANCELLED: return "CANCELLED";
    case grpc::StatusCode::UNKNOWN: return "UNKNOWN";
    case grpc::StatusCode::INVALID_ARGUMENT: return "INVALID_ARGUMENT";
    case grpc::StatusCode::DEADLINE_EXCEEDED: return "DEADLINE_EXCEEDED";
    case grpc::StatusCode::NOT_FOUND: return "NOT_FOUND";
    case grpc::StatusCode::ALREADY_EXISTS: return "ALREADY_EXISTS";
    case grpc::StatusCode::PERMISSION_DENIED: return "PERMISSION_DENIED";
    case grpc::StatusCode::RESOURCE_EXHAUSTED: return "RESOURCE_EXHAUSTED";
    case grpc::StatusCode::FAILED_PRECONDITION: return "FAILED_PRECONDITION";
    case grpc::StatusCode::ABORTED: return "ABORTED";
    case grpc::StatusCode::OUT_OF_RANGE: return "OUT_OF_RANGE";
    case grpc::StatusCode::UNIMPLEMENTED: return "UNIMPLEMENTED";
    case grpc::StatusCode::INTERNAL: return "INTERNAL";
    case grpc::StatusCode::UNAVAILABLE: return "UNAVAILABLE";
    case grpc::StatusCode::DATA_LOSS: return "DATA_LOSS";
    case grpc::StatusCode::UNAUTHENTICATED: return "UNAUTHENTICATED";
    default: return "UNKNOWN";
  }
}

// Builds families from a snapshot.
class FamilyBuilder {
 public:
  void Add(const std::string& name, const std::string& help, MetricType type, double value,
           std::vector<ClientMetric::Label> labels = {}) {
    if (families_.empty() || families_.back().name != name) {
      MetricFamily family;
      family.name = name;
      family.help = help;
      family.type = type;
      families_.push_back(std::move(family));
    }
    ClientMetric metric;
    metric.label = std::move(labels);
    if (type == MetricType::Counter) metric.counter.value = value;
    else metric.gauge.value = value;
    families_.back().metric.push_back(std::move(metric));
  }
  std::vector<MetricFamily> Take() { return std::move(families_); }

 private:
  std::vector<MetricFamily> families_;
};

}  // namespace

class ServerMetrics::StatsCollectable : public prometheus::Collectable {
 public:
  explicit StatsCollectable(std::function<v1::ServerStats()> snapshot) : snapshot_(std::move(snapshot)) {}

  std::vector<MetricFamily> Collect() const override {
    const v1::ServerStats s = snapshot_();
    const v1::SessionStats& t = s.session_totals();
    FamilyBuilder b;
    const auto gauge = MetricType::Gauge;
    const auto counter = MetricType::Counter;
    b.Add("rigloc_uptime_seconds", "Seconds since the server started.", gauge, s.uptime_s());
    b.Add("rigloc_map_info", "The map being served (value 1), by id and generation.", gauge, 1,
          {{"map_id", s.map_id()}, {"generation", std::to_string(s.map_generation())}});
    b.Add("rigloc_map_generation", "Generation of the map being served (1 at the start, +1 per reload).",
          gauge, static_cast<double>(s.map_generation()));
    b.Add("rigloc_map_reloads_failed_total", "Map reloads refused (the old map kept serving).",
          counter, static_cast<double>(s.map_reloads_failed()));
    b.Add("rigloc_draining", "1 while the server drains for shutdown.", gauge, s.draining() ? 1 : 0);
    b.Add("rigloc_saturated", "1 while Localize calls are refused for lack of room (health NOT_SERVING).",
          gauge, s.saturated() ? 1 : 0);
    b.Add("rigloc_localize_inflight", "Unary Localize calls queued for a worker or running.", gauge,
          static_cast<double>(s.localize_inflight()));
    b.Add("rigloc_localize_inflight_bytes", "Request bytes of the Localize calls in flight.", gauge,
          static_cast<double>(s.localize_inflight_bytes()));
    b.Add("rigloc_admissions_refused_total",
          "Calls refused for lack of room (RESOURCE_EXHAUSTED), by what was full.", counter,
          static_cast<double>(s.localize_refused()), {{"what", "localize_queue_or_bytes"}});
    b.Add("rigloc_admissions_refused_total", "", counter, static_cast<double>(s.sessions_refused()),
          {{"what", "session_open"}});
    b.Add("rigloc_calls_unauthenticated_total", "Calls without or with an unknown credential.",
          counter, static_cast<double>(s.calls_unauthenticated()));
    b.Add("rigloc_calls_permission_denied_total", "Calls with a credential lacking the right.",
          counter, static_cast<double>(s.calls_permission_denied()));
    b.Add("rigloc_localizations_overdue_total", "Localizations that ran past the watchdog's budget.",
          counter, static_cast<double>(s.localizations_overdue()));
    b.Add("rigloc_sessions_live", "Sessions held, attached or detached.", gauge,
          static_cast<double>(s.sessions_live()));
    const std::pair<const char*, uint64_t> events[] = {
        {"opened", s.sessions_opened()},   {"resumed", s.sessions_resumed()},
        {"closed", s.sessions_closed()},   {"expired", s.sessions_expired()},
        {"refused", s.sessions_refused()}, {"evicted", s.sessions_evicted()},
        {"drained", s.sessions_drained()}, {"map_changed", s.sessions_map_changed()},
        {"moved", s.sessions_moved()},     {"region_left", s.sessions_region_left()}};
    for (const auto& [event, value] : events)
      b.Add("rigloc_session_events_total", "Session opens and ends, by kind.", counter,
            static_cast<double>(value), {{"event", event}});
    const std::pair<const char*, uint64_t> frames[] = {{"received", t.frames_received()},
                                                       {"localized", t.frames_localized()},
                                                       {"dropped", t.frames_dropped()},
                                                       {"succeeded", t.localizations_succeeded()}};
    for (const auto& [outcome, value] : frames)
      b.Add("rigloc_session_frames_total",
            "Session frames: received, localized, dropped (replaced while waiting), succeeded.",
            counter, static_cast<double>(value), {{"outcome", outcome}});
    const std::pair<const char*, uint64_t> fusion[] = {{"accepted", t.fusion_accepted()},
                                                       {"gated", t.fusion_gated()},
                                                       {"deferred_released", t.deferred_released()}};
    for (const auto& [decision, value] : fusion)
      b.Add("rigloc_fusion_decisions_total", "What the fusion did with successful localizations.",
            counter, static_cast<double>(value), {{"decision", decision}});
    const std::pair<const char*, uint64_t> messages[] = {{"vio", t.vio_motions()},
                                                         {"gps", t.gps_fixes()},
                                                         {"error", t.errors()},
                                                         {"refused", t.refused()}};
    for (const auto& [kind, value] : messages)
      b.Add("rigloc_session_messages_total",
            "Session VIO motions and GPS fixes taken, messages answered with SessionError, "
            "messages of a stream that no longer owned the session.",
            counter, static_cast<double>(value), {{"kind", kind}});
    b.Add("rigloc_session_responses_dropped_total", "Fused poses dropped because a client did not read.",
          counter, static_cast<double>(t.responses_dropped()));
    if (s.session_store().configured()) {
      const v1::SessionStoreStats& st = s.session_store();
      b.Add("rigloc_session_store_up", "1 while the session store (Redis) answers; 0: degraded, sessions in memory only.",
            gauge, st.up() ? 1 : 0);
      const std::pair<const char*, uint64_t> writes[] = {
          {"written", st.writes()}, {"failed", st.writes_failed()}, {"refused", st.writes_refused()},
          {"released", st.releases()}};
      for (const auto& [result, value] : writes)
        b.Add("rigloc_session_store_writes_total",
              "Session snapshots written, failed (Redis away; retried), refused (another replica owns "
              "the vehicle), and released (deleted).",
              counter, static_cast<double>(value), {{"result", result}});
      b.Add("rigloc_session_store_written_bytes_total", "Bytes of session snapshots written.", counter,
            static_cast<double>(st.write_bytes()));
      b.Add("rigloc_session_store_queued", "Session snapshots waiting for the writer.", gauge,
            static_cast<double>(st.queued()));
      const std::pair<const char*, uint64_t> opens[] = {
          {"looked_up", st.loads()}, {"found", st.loads_found()}, {"resumed", st.resumed()},
          {"refused", st.snapshots_refused()}};
      for (const auto& [outcome, value] : opens)
        b.Add("rigloc_session_store_opens_total",
              "Opens that looked for a stored session, found one, resumed from it, or refused it.", counter,
              static_cast<double>(value), {{"outcome", outcome}});
    }
    return b.Take();
  }

 private:
  std::function<v1::ServerStats()> snapshot_;
};

ServerMetrics::ServerMetrics(std::function<v1::ServerStats()> snapshot)
    : registry_(std::make_shared<prometheus::Registry>()),
      stats_(std::make_shared<StatsCollectable>(std::move(snapshot))),
      calls_(prometheus::BuildCounter()
                 .Name("rigloc_rpc_calls_total")
                 .Help("Calls answered, by RPC and gRPC status code.")
                 .Register(*registry_)),
      localizations_(prometheus::BuildCounter()
                         .Name("rigloc_localizations_total")
                         .Help("Localizations run, by source (unary, session) and status.")
                         .Register(*registry_)),
      stages_(prometheus::BuildHistogram()
                  .Name("rigloc_localization_stage_seconds")
                  .Help("Time per localization stage (words, matching, ransac, refinement, total).")
                  .Register(*registry_)),
      messages_(prometheus::BuildHistogram()
                    .Name("rigloc_session_message_seconds")
                    .Help("Server-side time to handle a session message, by kind.")
                    .Register(*registry_)),
      solve_(prometheus::BuildHistogram()
                 .Name("rigloc_window_solve_seconds")
                 .Help("Sliding-window solves (Ceres) of the sessions' fusion.")
                 .Register(*registry_)
                 .Add({}, LatencyBuckets())) {}

void ServerMetrics::CountCall(const char* rpc, int status_code) {
  calls_.Add({{"rpc", rpc}, {"code", StatusCodeName(status_code)}}).Increment();
}

void ServerMetrics::ObserveLocalization(const char* source, const LocalizationResult& result) {
  localizations_.Add({{"source", source}, {"status", StatusName(result.status)}}).Increment();
  const LocalizationStats& stats = result.stats;
  const std::pair<const char*, double> stages[] = {{"words", stats.time_words_ms},
                                                   {"matching", stats.time_matching_ms},
                                                   {"ransac", stats.time_ransac_ms},
                                                   {"refinement", stats.time_refine_ms},
                                                   {"total", stats.time_total_ms}};
  for (const auto& [stage, ms] : stages)
    stages_.Add({{"source", source}, {"stage", stage}}, LatencyBuckets()).Observe(ms / 1000);
}

void ServerMetrics::ObserveSessionMessage(const char* kind, double seconds) {
  messages_.Add({{"kind", kind}}, LatencyBuckets()).Observe(seconds);
}

void ServerMetrics::ObserveWindowSolve(double seconds) { solve_.Observe(seconds); }

std::string ServerMetrics::Render() const {
  std::vector<MetricFamily> families = stats_->Collect();
  for (MetricFamily& family : registry_->Collect()) families.push_back(std::move(family));
  std::ostringstream out;
  prometheus::TextSerializer().Serialize(out, families);
  return out.str();
}

}  // namespace rigloc
