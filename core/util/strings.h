// Small text helpers for readers of line-based formats.
#pragma once

#include <string>
#include <vector>

namespace rigloc {

// Splits on runs of white space.
std::vector<std::string> SplitWhitespace(const std::string& line);
// Splits "a,b,,c" into {"a", "b", "", "c"} (empty items kept, for the caller to refuse).
std::vector<std::string> SplitCommas(const std::string& text);
// Parses a whole token as a number; throws InputError naming `what` on failure or non-finite value.
double ParseDouble(const std::string& token, const std::string& what);
long long ParseInt(const std::string& token, const std::string& what);
// True for empty lines and lines starting with '#'.
bool IsCommentOrEmpty(const std::string& line);
std::string ToLower(std::string text);
// A client-supplied string made safe for one log line: control characters, backslashes and
// bytes outside printable ASCII become escapes (\n, \\, \x1b), and at most `max_length` bytes
// of it are kept (then "..."), so a forged newline cannot start a log line of its own.
std::string EscapeForLog(const std::string& text, size_t max_length = 256);

}  // namespace rigloc
