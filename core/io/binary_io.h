// Little-endian binary reading/writing with bounds checks that name the file and offset.
#pragma once

#include <cstdint>
#include <cstring>
#include <string>
#include <type_traits>
#include <vector>

#include "core/util/error.h"

namespace rigloc {

// Reads a whole file; throws InputError("<path>: cannot open ...") if it is missing.
std::string ReadFileBytes(const std::string& path);

// Writes `bytes` to `path` atomically: a temporary file in the same folder, fsync, rename.
// A crash leaves either the old file or the new one, never a half-written one.
void WriteFileAtomically(const std::string& path, const std::string& bytes);

class ByteWriter {
 public:
  template <typename T>
  void Put(const T& value) {
    static_assert(std::is_trivially_copyable_v<T>);
    const auto* bytes = reinterpret_cast<const char*>(&value);
    data_.append(bytes, sizeof(T));
  }
  void PutBytes(const void* bytes, size_t size) {
    if (size > 0) data_.append(static_cast<const char*>(bytes), size);
  }
  template <typename T>
  void PutVector(const std::vector<T>& values) {
    Put<uint64_t>(values.size());
    PutBytes(values.data(), values.size() * sizeof(T));
  }
  void PutString(const std::string& text) {
    Put<uint64_t>(text.size());
    data_.append(text);
  }
  const std::string& data() const { return data_; }
  std::string& mutable_data() { return data_; }

 private:
  std::string data_;
};

class ByteReader {
 public:
  // `what` names the source in errors (e.g. "map.rlm section PNTS").
  ByteReader(const char* data, size_t size, std::string what)
      : data_(data), size_(size), what_(std::move(what)) {}

  template <typename T>
  T Get() {
    static_assert(std::is_trivially_copyable_v<T>);
    Require(sizeof(T));
    T value;
    std::memcpy(&value, data_ + offset_, sizeof(T));
    offset_ += sizeof(T);
    return value;
  }
  void GetBytes(void* out, size_t size) {
    Require(size);
    if (size == 0) return;  // `out` may be null (an empty vector's data()): no memcpy
    std::memcpy(out, data_ + offset_, size);
    offset_ += size;
  }
  // Vector with a uint64 count; `max_count` guards against absurd sizes in corrupted files.
  template <typename T>
  std::vector<T> GetVector(uint64_t max_count = (1ull << 34)) {
    const uint64_t count = Get<uint64_t>();
    RIGLOC_CHECK_INPUT(count <= max_count && count * sizeof(T) <= size_ - offset_, what_,
                       ": array of ", count, " elements at byte ", offset_ - 8,
                       " runs past the end (truncated or corrupted)");
    std::vector<T> values(count);
    GetBytes(values.data(), count * sizeof(T));
    return values;
  }
  std::string GetString() {
    const uint64_t size = Get<uint64_t>();
    Require(size);
    std::string text(data_ + offset_, size);
    offset_ += size;
    return text;
  }
  size_t offset() const { return offset_; }
  size_t remaining() const { return size_ - offset_; }
  const std::string& what() const { return what_; }

 private:
  void Require(size_t size) const {
    RIGLOC_CHECK_INPUT(size <= size_ - offset_, what_, ": needs ", size, " bytes at byte ",
                       offset_, " but only ", size_ - offset_,
                       " remain (truncated or corrupted)");
  }
  const char* data_;
  size_t size_;
  size_t offset_ = 0;
  std::string what_;
};

}  // namespace rigloc
