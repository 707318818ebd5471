#pragma once

#include <cstdio>
#include <string>

namespace terragrid {

// The folder temporary files go to: $TMPDIR when it is set and not empty (the POSIX convention,
// which std::tmpfile ignores), else /tmp.
std::string temporaryDirectory();

// A new, empty, unlinked file in temporaryDirectory(), open for reading and writing: it goes
// when it is closed (or the process ends) and takes no name. Throws std::runtime_error naming
// the folder and the reason when none can be made (no such folder, no space, no permission);
// `what` says what the file is for, for that message.
std::FILE* openTemporaryFile(const char* what);

}  // namespace terragrid
