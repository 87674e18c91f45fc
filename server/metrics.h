// The server's metrics in Prometheus's text format (docs/API.md, "Metrics"), served over HTTP on
// --metrics-listen by MetricsHttpServer (server/metrics_http.h).
//
// Two kinds, so that nothing is counted twice: events the server observes as they happen
// (calls by RPC and status code, localizations by status, latency histograms per stage and per
// session message kind, window solve times) are prometheus-cpp counters and histograms, updated
// by the threads that observe them (the library's metrics are thread-safe); the state and
// counters the server already keeps for GetServerStats (sessions, admissions, frames, the map)
// are read from one ServerStats snapshot at each scrape.
#pragma once

#include <functional>
#include <memory>
#include <string>

#include <prometheus/counter.h>
#include <prometheus/family.h>
#include <prometheus/histogram.h>
#include <prometheus/registry.h>

#include "core/localizer/localizer.h"
#include "rigloc/v1/rigloc.pb.h"

namespace rigloc {

class ServerMetrics {
 public:
  // `snapshot` is called at every scrape (on an HTTP thread) for the state metrics.
  explicit ServerMetrics(std::function<v1::ServerStats()> snapshot);

  // rigloc_rpc_calls_total{rpc, code}: every call, by how it was answered.
  void CountCall(const char* rpc, int status_code);
  // rigloc_localizations_total{source, status} and rigloc_localization_stage_seconds{source,
  // stage} for words, matching, RANSAC, refinement and total; source is "unary" or "session".
  void ObserveLocalization(const char* source, const LocalizationResult& result);
  // rigloc_session_message_seconds{kind}: server-side time to handle a session message (for
  // frames until queued for the localizer, whose time is in the stage histogram).
  void ObserveSessionMessage(const char* kind, double seconds);
  // rigloc_window_solve_seconds: one sliding-window solve.
  void ObserveWindowSolve(double seconds);

  // The text exposition of everything (tests; what a scrape returns).
  std::string Render() const;

 private:
  class StatsCollectable;
  std::shared_ptr<prometheus::Registry> registry_;
  std::shared_ptr<StatsCollectable> stats_;
  prometheus::Family<prometheus::Counter>& calls_;
  prometheus::Family<prometheus::Counter>& localizations_;
  prometheus::Family<prometheus::Histogram>& stages_;
  prometheus::Family<prometheus::Histogram>& messages_;
  prometheus::Histogram& solve_;
};

}  // namespace rigloc
