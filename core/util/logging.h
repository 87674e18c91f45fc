// Where log lines go.
#pragma once

namespace rigloc {

// Sends spdlog's default logger (log and progress lines) to stderr, so that what a command
// prints on stdout (a table, a map description) stays clean when redirected. Call first in main.
void LogToStderr();

}  // namespace rigloc
