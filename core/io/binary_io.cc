#include "core/io/binary_io.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <cstdio>
#include <fstream>
#include <sstream>

namespace rigloc {

std::string ReadFileBytes(const std::string& path) {
  // One read into a buffer of the file's size (a map of 80 MB: 0.65 s through an ostringstream,
  // which grows and copies); pipes and other files of unknown size grow the buffer.
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  RIGLOC_CHECK_INPUT(fd >= 0, path, ": cannot open (", std::strerror(errno), ")");
  struct stat status {};
  std::string bytes;
  if (::fstat(fd, &status) == 0 && S_ISREG(status.st_mode) && status.st_size > 0)
    bytes.resize(static_cast<size_t>(status.st_size) + 1);  // + 1: the end is seen in one read more
  size_t filled = 0;
  while (true) {
    if (filled == bytes.size()) bytes.resize(std::max<size_t>(1 << 16, 2 * bytes.size()));
    const ssize_t n = ::read(fd, bytes.data() + filled, bytes.size() - filled);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      const int error = errno;
      ::close(fd);
      ThrowInputError(path, ": read error (", std::strerror(error), ")");
    }
    if (n == 0) break;
    filled += static_cast<size_t>(n);
  }
  ::close(fd);
  bytes.resize(filled);
  return bytes;
}

void WriteFileAtomically(const std::string& path, const std::string& bytes) {
  const std::string temporary = path + ".tmp." + std::to_string(::getpid());
  const int fd = ::open(temporary.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  RIGLOC_CHECK_INPUT(fd >= 0, temporary, ": cannot create (", std::strerror(errno), ")");
  size_t written = 0;
  while (written < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + written, bytes.size() - written);
    if (n < 0) {
      const int error = errno;
      ::close(fd);
      ::unlink(temporary.c_str());
      ThrowInputError(temporary, ": write failed (", std::strerror(error), ")");
    }
    written += static_cast<size_t>(n);
  }
  const bool synced = ::fsync(fd) == 0;
  ::close(fd);
  if (!synced || std::rename(temporary.c_str(), path.c_str()) != 0) {
    const int error = errno;
    ::unlink(temporary.c_str());
    ThrowInputError(path, ": cannot replace atomically (", std::strerror(error), ")");
  }
}

}  // namespace rigloc
