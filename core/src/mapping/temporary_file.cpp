#include "terragrid/temporary_file.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <stdexcept>

namespace terragrid {

std::string temporaryDirectory() {
  const char* dir = std::getenv("TMPDIR");
  return dir != nullptr && *dir != '\0' ? std::string(dir) : std::string("/tmp");
}

std::FILE* openTemporaryFile(const char* what) {
  const std::string dir = temporaryDirectory();
  // O_TMPFILE makes a file that never has a name; file systems without it say EOPNOTSUPP or
  // EISDIR (kernels before 3.11), and then a named file is made and unlinked at once.
  int fd = ::open(dir.c_str(), O_TMPFILE | O_RDWR | O_CLOEXEC, 0600);
  if (fd < 0 && (errno == EOPNOTSUPP || errno == EISDIR || errno == EINVAL)) {
    std::string path = dir + "/terragrid-XXXXXX";
    fd = ::mkostemp(path.data(), O_CLOEXEC);
    if (fd >= 0) ::unlink(path.c_str());
  }
  if (fd < 0) {
    throw std::runtime_error(std::string("cannot make a temporary file for ") + what + " in " +
                             dir + " (TMPDIR): " + std::strerror(errno));
  }
  std::FILE* file = ::fdopen(fd, "w+b");
  if (file == nullptr) {
    const int err = errno;
    ::close(fd);
    throw std::runtime_error(std::string("cannot open a temporary file for ") + what + ": " +
                             std::strerror(err));
  }
  return file;
}

}  // namespace terragrid
