#include "core/util/logging.h"

#include <spdlog/pattern_formatter.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <chrono>
#include <ctime>

#include "core/util/error.h"

namespace rigloc {

void LogToStderr() {
  auto logger = spdlog::get("rigloc");
  if (!logger) logger = spdlog::stderr_color_mt("rigloc");
  logger->set_level(spdlog::default_logger()->level());
  spdlog::set_default_logger(logger);
}

}  // namespace rigloc

namespace rigloc {

bool RateLimiter::Allow(uint64_t* suppressed) {
  const auto now = std::chrono::steady_clock::now();
  std::lock_guard<std::mutex> lock(mutex_);
  if (now < next_) {
    ++suppressed_;
    return false;
  }
  next_ = now + interval_;
  if (suppressed) *suppressed = suppressed_;
  suppressed_ = 0;
  return true;
}

namespace {

thread_local std::string t_vehicle;  // LogFields of this thread

class JsonFormatter final : public spdlog::formatter {
 public:
  void format(const spdlog::details::log_msg& msg, spdlog::memory_buf_t& dest) override {
    const auto time = msg.time;
    const std::time_t seconds = std::chrono::system_clock::to_time_t(time);
    const auto millis = std::chrono::duration_cast<std::chrono::milliseconds>(time.time_since_epoch()).count() % 1000;
    std::tm utc{};
    gmtime_r(&seconds, &utc);
    char stamp[64];  // room for any int year (the compiler checks the worst case)
    std::snprintf(stamp, sizeof(stamp), "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", utc.tm_year + 1900,
                  utc.tm_mon + 1, utc.tm_mday, utc.tm_hour, utc.tm_min, utc.tm_sec, static_cast<int>(millis));
    std::string line = "{\"time\":\"";
    line += stamp;
    line += "\",\"level\":\"";
    const auto level = spdlog::level::to_string_view(msg.level);
    line.append(level.data(), level.size());
    line += "\",\"msg\":\"";
    line += JsonEscape(std::string(msg.payload.data(), msg.payload.size()));
    line += "\"";
    if (!t_vehicle.empty()) line += ",\"vehicle\":\"" + JsonEscape(t_vehicle) + "\"";
    line += "}\n";
    dest.append(line.data(), line.data() + line.size());
  }
  std::unique_ptr<spdlog::formatter> clone() const override { return std::make_unique<JsonFormatter>(); }
};

}  // namespace

LogFormat LogFormatFromName(const std::string& name) {
  if (name == "text") return LogFormat::kText;
  if (name == "json") return LogFormat::kJson;
  ThrowInputError("log format '", name, "' is not text or json");
}

void SetLogFormat(LogFormat format) {
  if (format == LogFormat::kJson) spdlog::default_logger()->set_formatter(std::make_unique<JsonFormatter>());
  else spdlog::default_logger()->set_formatter(std::make_unique<spdlog::pattern_formatter>());
}

std::string JsonEscape(const std::string& text) {
  static const char kHex[] = "0123456789abcdef";
  std::string out;
  out.reserve(text.size() + 8);
  for (const char ch : text) {
    const unsigned char c = static_cast<unsigned char>(ch);
    if (c == '"') out += "\\\"";
    else if (c == '\\') out += "\\\\";
    else if (c == '\n') out += "\\n";
    else if (c == '\r') out += "\\r";
    else if (c == '\t') out += "\\t";
    else if (c < 0x20 || c == 0x7f) {
      out += "\\u00";
      out += kHex[c >> 4];
      out += kHex[c & 15];
    } else {
      out += ch;  // UTF-8 passes through
    }
  }
  return out;
}

LogFields::LogFields(std::string vehicle) : previous_(std::move(t_vehicle)) { t_vehicle = std::move(vehicle); }
LogFields::~LogFields() { t_vehicle = std::move(previous_); }

}  // namespace rigloc
