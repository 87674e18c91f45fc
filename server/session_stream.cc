#include "server/session_stream.h"

#include <grpcpp/support/proto_buffer_reader.h>
#include <grpcpp/support/proto_buffer_writer.h>
#include <spdlog/spdlog.h>

#include <algorithm>

#include "core/util/strings.h"

namespace rigloc {

SessionSink::SessionSink(StreamWriter* writer, size_t max_queued)
    : writer_(writer), max_queued_(std::max<size_t>(max_queued, 1)) {}

void SessionSink::Send(v1::SessionResponse response) {
  Queued item;
  item.fused = response.message_case() == v1::SessionResponse::kFused;
  bool own_buffer = false;
  if (!grpc::SerializationTraits<v1::SessionResponse>::Serialize(response, &item.bytes, &own_buffer)
           .ok())
    return;  // not expected: the message was built here
  std::unique_lock<std::mutex> lock(mutex_);
  if (!writer_ || finish_status_ || broken_) return;
  if (queue_.size() >= max_queued_) {
    // Drop the oldest queued fused pose (a newer one supersedes it), else this response; a
    // SessionClosed (at most one per stream) is never dropped.
    auto it = std::find_if(queue_.begin(), queue_.end(), [](const Queued& q) { return q.fused; });
    if (it != queue_.end()) {
      queue_.erase(it);
      ++dropped_;
    } else if (response.message_case() != v1::SessionResponse::kClosed) {
      ++dropped_;
      return;
    }
  }
  queue_.push_back(std::move(item));
  Advance(lock);
}

void SessionSink::RequestFinish(const grpc::Status& status) {
  std::unique_lock<std::mutex> lock(mutex_);
  if (finish_status_) return;
  finish_status_ = status;
  Advance(lock);
}

void SessionSink::WriteDone(bool ok) {
  std::unique_lock<std::mutex> lock(mutex_);
  writing_ = false;
  if (!ok) {
    // The call is broken (cancelled, or the client went away): write nothing more, and finish
    // even though the read side may not have ended yet (gRPC requires Finish after a cancel).
    broken_ = true;
    dropped_ += queue_.size();
    queue_.clear();
    if (!finish_status_) finish_status_ = grpc::Status(grpc::StatusCode::CANCELLED, "write failed");
  }
  Advance(lock);
}

void SessionSink::Advance(std::unique_lock<std::mutex>& lock) {
  if (!writer_ || finished_) return;
  StreamWriter* writer = writer_;
  if (writing_) {
    // A finish due while a write is in flight: bound how long a client that does not read can
    // hold the stream.
    if (finish_status_ && !broken_ && !stall_started_) {
      stall_started_ = true;
      ++calling_writer_;
      lock.unlock();
      writer->StartStallTimer();
      lock.lock();
      --calling_writer_;
      Advance(lock);
    }
    return;
  }
  if (!queue_.empty() && !broken_) {
    in_flight_.Swap(&queue_.front().bytes);  // (a ByteBuffer has no move assignment)
    queue_.pop_front();
    writing_ = true;
    lock.unlock();
    writer->StartWrite(&in_flight_);
    return;
  }
  // (ReadStarted, and the arming below, advance when done: the reactor is in use until then.)
  if (!finish_status_ || starting_read_ || calling_writer_ > 0) return;
  if (read_open_ && !broken_ && !grace_over_) {
    // Wait for the client's half-close, at most the grace.
    if (grace_started_) return;
    grace_started_ = true;
    ++calling_writer_;
    lock.unlock();
    writer->StartFinishGrace();
    lock.lock();
    --calling_writer_;
    Advance(lock);  // (the half-close may have come meanwhile)
    return;
  }
  finished_ = true;
  const grpc::Status status = *finish_status_;
  lock.unlock();
  writer->Finish(status);
}

void SessionSink::Detach() {
  std::lock_guard<std::mutex> lock(mutex_);
  writer_ = nullptr;
}

bool SessionSink::BeginRead() {
  std::lock_guard<std::mutex> lock(mutex_);
  if (finished_ || !writer_) return false;
  starting_read_ = true;
  return true;
}

void SessionSink::ReadStarted() {
  std::unique_lock<std::mutex> lock(mutex_);
  starting_read_ = false;
  Advance(lock);
}

void SessionSink::ReadClosed() {
  std::unique_lock<std::mutex> lock(mutex_);
  read_open_ = false;
  Advance(lock);
}

void SessionSink::GraceOver() {
  std::unique_lock<std::mutex> lock(mutex_);
  grace_over_ = true;
  Advance(lock);
}

void SessionSink::WriteStalled() {
  std::unique_lock<std::mutex> lock(mutex_);
  if (!writer_ || finished_ || !writing_ || broken_) return;
  StreamWriter* writer = writer_;
  // The status a cancelled call must be finished with (TryCancel's contract), and the one the
  // metrics count.
  finish_status_ = grpc::Status(grpc::StatusCode::CANCELLED,
                                "the client did not take its responses within " +
                                    std::to_string(static_cast<int>(kStalledWriteSeconds)) +
                                    " s of the stream's end");
  ++calling_writer_;
  lock.unlock();
  writer->Cancel();
  lock.lock();
  --calling_writer_;
  Advance(lock);
}

bool SessionSink::finish_requested() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return finish_status_.has_value();
}

size_t SessionSink::dropped() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return dropped_;
}

SessionStream::SessionStream(SessionRegistry* registry, grpc::CallbackServerContext* context,
                             size_t max_queued, const grpc::Status& auth, Credential credential,
                             std::atomic<int64_t>* live)
    : registry_(registry),
      live_(live),
      context_(context),
      peer_(context->peer()),
      id_(registry->NewStream()),
      sink_(std::make_shared<SessionSink>(this, max_queued)),
      credential_(std::move(credential)) {
  ++*live_;
  // (A read started in the constructor waits for the reactor to be bound: nothing runs
  // concurrently yet.) An unauthenticated stream's requests are read and discarded.
  StartRead(&request_bytes_);
  if (!auth.ok()) sink_->RequestFinish(auth);
}

void SessionStream::OnReadDone(bool ok) {
  if (!ok) {  // the client half-closed, or the call ended
    if (session_) session_->Detach(id_);
    sink_->ReadClosed();  // (first: a finish already requested keeps its status)
    sink_->RequestFinish(grpc::Status::OK);
    return;
  }
  ++requests_read_;
  if (sink_->finish_requested())
    ++requests_discarded_;
  else
    Dispatch();
  ReadNext();
}

void SessionStream::ReadNext() {
  if (!sink_->BeginRead()) return;
  StartRead(&request_bytes_);
  sink_->ReadStarted();
}

void SessionStream::StartFinishGrace() {
  finish_grace_.Set(std::chrono::system_clock::now() +
                        std::chrono::microseconds(static_cast<long long>(kFinishGraceSeconds * 1e6)),
                    [sink = sink_](bool expired) {
                      if (expired) sink->GraceOver();
                    });
}

void SessionStream::StartStallTimer() {
  write_stall_.Set(std::chrono::system_clock::now() +
                       std::chrono::microseconds(static_cast<long long>(kStalledWriteSeconds * 1e6)),
                   [sink = sink_](bool expired) {
                     if (expired) sink->WriteStalled();
                   });
}

void SessionStream::Dispatch() {
  v1::SessionRequest request;
  if (!grpc::SerializationTraits<v1::SessionRequest>::Deserialize(&request_bytes_, &request).ok()) {
    const std::string message = "request " + std::to_string(requests_read_) +
                                " of the stream is not a valid rigloc.v1.SessionRequest "
                                "(protobuf parse failed)";
    v1::SessionResponse error;
    error.mutable_error()->set_message(message);
    sink_->Send(std::move(error));
    if (session_) session_->Detach(id_);
    sink_->RequestFinish(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, message));
    return;
  }
  if (!session_) {
    if (request.message_case() != v1::SessionRequest::kOpen) {
      sink_->RequestFinish(grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                                        "the first request of a session must be 'open'"));
      return;
    }
    if (!credential_.MayActFor(request.open().vehicle_id())) {
      sink_->RequestFinish(grpc::Status(
          grpc::StatusCode::PERMISSION_DENIED,
          "credential '" + credential_.name + "' may not act for vehicle '" +
              EscapeForLog(request.open().vehicle_id()) + "'"));
      return;
    }
    SessionRegistry::OpenResult opened =
        registry_->Open(request.open(), PeerAddress(peer_), id_, sink_);
    if (!opened.session) {
      sink_->RequestFinish(
          grpc::Status(static_cast<grpc::StatusCode>(opened.error_code), opened.error));
      return;
    }
    session_ = std::move(opened.session);
    return;
  }
  if (request.message_case() == v1::SessionRequest::kClose) {
    registry_->Close(session_, id_);
    sink_->RequestFinish(grpc::Status::OK);
    return;
  }
  if (!session_->Handle(id_, request)) {
    // Taken over (this stream got SessionClosed and is finishing) or ended.
    spdlog::debug("session '{}': a message of a stream that no longer owns it was refused",
                  EscapeForLog(session_->vehicle_id()));
    sink_->RequestFinish(grpc::Status::OK);  // no-op when the session's end already asked
  }
}

void SessionStream::OnDone() {
  spdlog::debug("session stream {} of {}: done after {} requests ({} read after its finish was due)", id_,
                EscapeForLog(peer_), requests_read_, requests_discarded_);
  sink_->Detach();
  if (session_) session_->Detach(id_);
  std::atomic<int64_t>* const live = live_;
  delete this;
  --*live;  // last: the stream is gone
}

}  // namespace rigloc
