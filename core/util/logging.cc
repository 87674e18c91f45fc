#include "core/util/logging.h"

#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

namespace rigloc {

void LogToStderr() {
  auto logger = spdlog::get("rigloc");
  if (!logger) logger = spdlog::stderr_color_mt("rigloc");
  logger->set_level(spdlog::default_logger()->level());
  spdlog::set_default_logger(logger);
}

}  // namespace rigloc
