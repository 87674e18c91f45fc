// --json FILE for the benchmarks (issue 20): one JSON object per printed table row, with the
// row's table name and its columns (snake case), written as one array, so results can be
// compared across commits. Numbers that are not finite are written as null.
#pragma once

#include <cmath>
#include <cstdio>
#include <string>
#include <utility>
#include <vector>

#include "core/io/binary_io.h"

namespace rigloc {

class JsonRows {
 public:
  // Starts a row of `table`.
  void Row(const std::string& table) { rows_.push_back({{"table", Quote(table)}}); }
  void Add(const std::string& key, const std::string& value) { rows_.back().push_back({key, Quote(value)}); }
  void Add(const std::string& key, const char* value) { Add(key, std::string(value)); }
  void Add(const std::string& key, double value) {
    char text[64];
    if (std::isfinite(value)) std::snprintf(text, sizeof text, "%.9g", value);
    else std::snprintf(text, sizeof text, "null");
    rows_.back().push_back({key, text});
  }
  void Add(const std::string& key, size_t value) { rows_.back().push_back({key, std::to_string(value)}); }
  bool empty() const { return rows_.empty(); }

  std::string Text() const {
    std::string out = "[\n";
    for (size_t r = 0; r < rows_.size(); ++r) {
      out += "  {";
      for (size_t f = 0; f < rows_[r].size(); ++f)
        out += (f ? ", " : "") + Quote(rows_[r][f].first) + ": " + rows_[r][f].second;
      out += r + 1 < rows_.size() ? "},\n" : "}\n";
    }
    return out + "]\n";
  }
  void Write(const std::string& path) const { WriteFileAtomically(path, Text()); }

 private:
  static std::string Quote(const std::string& text) {
    std::string out = "\"";
    for (char c : text) {
      if (c == '"' || c == '\\') out += '\\';
      if (static_cast<unsigned char>(c) < 0x20) {
        char escaped[8];
        std::snprintf(escaped, sizeof escaped, "\\u%04x", c);
        out += escaped;
        continue;
      }
      out += c;
    }
    return out + "\"";
  }
  std::vector<std::vector<std::pair<std::string, std::string>>> rows_;
};

}  // namespace rigloc
