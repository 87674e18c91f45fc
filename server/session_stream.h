// The transport of one rigloc.v1.Localization/Session call: a gRPC callback reactor over raw
// bytes (so that a malformed message is answered INVALID_ARGUMENT with a message, not dropped)
// that reads requests one at a time and hands them to the SessionRegistry / Session, and a sink
// that writes the session's responses one at a time from a bounded queue.
//
// The reactor is an explicit state machine (docs/ARCHITECTURE.md, "Session transport"):
//   reading   -- a read is in flight; a request is dispatched when it completes;
//   finishing -- Finish was requested (client half-close, CloseSession, a protocol error, the
//                session ended, a failed write): queued responses are still written unless a
//                write failed; requests still arriving are read and discarded until the client
//                half-closes, at most kFinishGraceSeconds after the queue is written, then
//                Finish is called; a client that does not read (a write still in flight
//                kStalledWriteSeconds after the finish became due) has its call cancelled;
//   done      -- OnDone ran: the sink drops whatever is sent to it after.
// Finish is called exactly once on every path, whatever order a failing read and a failing
// write complete in, never while a write is in flight and never while a read is being started.
// Waiting for the half-close matters behind a proxy: a gRPC server that finishes while the
// request stream is open resets it (RST_STREAM NO_ERROR); HAProxy logs the stream as aborted
// by the server (termination state SD) and resets the client's stream with CANCEL, which now
// and then reached the client before the status (a CI run's session that closed normally
// failed "Received RST_STREAM with error code 8"; every region handover ended that way).
// When the queue is full, the oldest fused pose still queued (never the one being written) is
// dropped: a newer one supersedes it.
#pragma once

#include <atomic>

#include <grpcpp/alarm.h>
#include <grpcpp/grpcpp.h>

#include <cstddef>
#include <deque>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "rigloc/v1/rigloc.grpc.pb.h"
#include "server/credentials.h"
#include "server/session_registry.h"

namespace rigloc {

// Ordered writes with one in flight, over an abstract writer (the reactor, or a test double).
class StreamWriter {
 public:
  virtual ~StreamWriter() = default;
  virtual void StartWrite(const grpc::ByteBuffer* message) = 0;
  virtual void Finish(const grpc::Status& status) = 0;
  // Calls SessionSink::GraceOver after kFinishGraceSeconds (once per stream).
  virtual void StartFinishGrace() = 0;
  // Calls SessionSink::WriteStalled after kStalledWriteSeconds (once per stream).
  virtual void StartStallTimer() = 0;
  // Cancels the call: the write in flight completes failed (WriteDone(false)).
  virtual void Cancel() = 0;
};

// How long a stream whose finish is due waits for the client's half-close.
inline constexpr double kFinishGraceSeconds = 2.0;
// How long a stream whose finish is due waits for the client to take the responses still
// queued (a hard bound on that drain, not a per-write timeout): a write still in flight then
// (the client stopped reading, or reads too slowly) has the call cancelled, CANCELLED. Without
// it, a client that stopped reading kept its stream and queued responses until its connection
// closed.
inline constexpr double kStalledWriteSeconds = 10.0;

class SessionSink final : public ResponseSink {
 public:
  SessionSink(StreamWriter* writer, size_t max_queued);

  // ResponseSink: serialized at once, queued, written in order.
  void Send(v1::SessionResponse response) override;
  void End() override { RequestFinish(grpc::Status::OK); }
  size_t dropped() const override;

  // Finish after the queued responses (the first request wins; later ones are ignored).
  void RequestFinish(const grpc::Status& status);
  // The reactor's OnWriteDone.
  void WriteDone(bool ok);
  // The reactor's OnDone: nothing is written or finished after this.
  void Detach();
  bool finish_requested() const;

  // The read side. BeginRead: false once Finish was called (start no read); otherwise Finish
  // waits until ReadStarted, which the reactor calls right after its StartRead. ReadClosed: the
  // client half-closed or the call ended (OnReadDone(false)). GraceOver: the half-close did
  // not come in time; finish anyway.
  bool BeginRead();
  void ReadStarted();
  void ReadClosed();
  void GraceOver();
  // The stall timer, armed when the finish became due with a write in flight, is over: if a
  // write is still in flight the client has not taken its responses; cancel the call.
  void WriteStalled();

 private:
  struct Queued {
    bool fused = false;  // a fused pose, superseded by the next one
    grpc::ByteBuffer bytes;
  };
  // Starts the next write or the Finish if due; unlocks `lock` before calling the writer.
  void Advance(std::unique_lock<std::mutex>& lock);

  mutable std::mutex mutex_;  // guards everything below
  StreamWriter* writer_;      // null after Detach
  const size_t max_queued_;
  std::deque<Queued> queue_;       // not yet written
  grpc::ByteBuffer in_flight_;     // being written (queue_ may change meanwhile)
  bool writing_ = false;
  bool broken_ = false;            // a write failed: nothing more is written
  std::optional<grpc::Status> finish_status_;
  bool finished_ = false;          // Finish was called
  bool read_open_ = true;          // the client has not half-closed
  bool starting_read_ = false;     // between BeginRead and ReadStarted
  bool grace_started_ = false;     // StartFinishGrace was called
  bool grace_over_ = false;
  bool stall_started_ = false;     // StartStallTimer was called
  // StartFinishGrace, StartStallTimer or Cancel running (the reactor is in use): no Finish
  // until they returned.
  int calling_writer_ = 0;
  size_t dropped_ = 0;
};

class SessionStream final : public grpc::ServerBidiReactor<grpc::ByteBuffer, grpc::ByteBuffer>,
                            public StreamWriter {
 public:
  // `auth`: the call's authentication (not OK: the stream is finished with it, after the
  // client's half-close or the grace, its requests read and discarded meanwhile);
  // `credential`: whom it authenticated, checked against the vehicle of `open`.
  // `live`: counts the stream until its OnDone (LocalizationService::live_calls()).
  SessionStream(SessionRegistry* registry, grpc::CallbackServerContext* context, size_t max_queued,
                const grpc::Status& auth, Credential credential, std::atomic<int64_t>* live);

  void OnReadDone(bool ok) override;
  void OnWriteDone(bool ok) override { sink_->WriteDone(ok); }
  void OnDone() override;

  // StreamWriter
  void StartWrite(const grpc::ByteBuffer* message) override {
    grpc::ServerBidiReactor<grpc::ByteBuffer, grpc::ByteBuffer>::StartWrite(message);
  }
  void Finish(const grpc::Status& status) override {
    if (ServerMetrics* metrics = registry_->metrics()) metrics->CountCall("Session", status.error_code());
    grpc::ServerBidiReactor<grpc::ByteBuffer, grpc::ByteBuffer>::Finish(status);
  }
  void StartFinishGrace() override;
  void StartStallTimer() override;
  void Cancel() override { context_->TryCancel(); }

 private:
  // Handles the request just read (a request that ends the stream requests the finish).
  void Dispatch();
  // The next read, unless the stream has finished.
  void ReadNext();

  SessionRegistry* registry_;
  std::atomic<int64_t>* const live_;
  grpc::CallbackServerContext* const context_;  // valid until OnDone
  const std::string peer_;
  const StreamId id_;
  const std::shared_ptr<SessionSink> sink_;
  grpc::ByteBuffer request_bytes_;
  uint64_t requests_read_ = 0;
  uint64_t requests_discarded_ = 0;  // read after the finish was requested
  // Its callback holds the sink, not the reactor: the reactor may be gone when it runs (a
  // cancelled alarm's callback runs after ~Alarm).
  grpc::Alarm finish_grace_;
  grpc::Alarm write_stall_;  // (the same)
  const Credential credential_;
  std::shared_ptr<Session> session_;  // set by the first request (open); read-side only
};

}  // namespace rigloc
