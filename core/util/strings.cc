#include "core/util/strings.h"

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <sstream>

#include "core/util/error.h"

namespace rigloc {

std::vector<std::string> SplitWhitespace(const std::string& line) {
  std::vector<std::string> tokens;
  std::istringstream stream(line);
  std::string token;
  while (stream >> token) tokens.push_back(token);
  return tokens;
}

std::vector<std::string> SplitCommas(const std::string& text) {
  std::vector<std::string> items;
  size_t begin = 0;
  while (true) {
    const size_t comma = text.find(',', begin);
    items.push_back(text.substr(begin, comma == std::string::npos ? std::string::npos : comma - begin));
    if (comma == std::string::npos) break;
    begin = comma + 1;
  }
  return items;
}

double ParseDouble(const std::string& token, const std::string& what) {
  errno = 0;
  char* end = nullptr;
  const double value = std::strtod(token.c_str(), &end);
  RIGLOC_CHECK_INPUT(!token.empty() && end == token.c_str() + token.size() && errno == 0,
                     what, ": '", token, "' is not a number");
  RIGLOC_CHECK_INPUT(std::isfinite(value), what, ": '", token, "' is not finite");
  return value;
}

long long ParseInt(const std::string& token, const std::string& what) {
  errno = 0;
  char* end = nullptr;
  const long long value = std::strtoll(token.c_str(), &end, 10);
  RIGLOC_CHECK_INPUT(!token.empty() && end == token.c_str() + token.size() && errno == 0,
                     what, ": '", token, "' is not an integer");
  return value;
}

bool IsCommentOrEmpty(const std::string& line) {
  for (char c : line) {
    if (c == '#') return true;
    if (!std::isspace(static_cast<unsigned char>(c))) return false;
  }
  return true;
}

std::string ToLower(std::string text) {
  for (char& c : text) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return text;
}

std::string EscapeForLog(const std::string& text, size_t max_length) {
  static const char kHex[] = "0123456789abcdef";
  std::string out;
  out.reserve(std::min(text.size(), max_length) + 8);
  for (size_t k = 0; k < text.size() && k < max_length; ++k) {
    const unsigned char c = static_cast<unsigned char>(text[k]);
    if (c == '\n') out += "\\n";
    else if (c == '\r') out += "\\r";
    else if (c == '\t') out += "\\t";
    else if (c == '\\') out += "\\\\";
    else if (c < 0x20 || c >= 0x7f) {
      out += "\\x";
      out += kHex[c >> 4];
      out += kHex[c & 15];
    } else {
      out += static_cast<char>(c);
    }
  }
  if (text.size() > max_length) out += "...";
  return out;
}

}  // namespace rigloc
