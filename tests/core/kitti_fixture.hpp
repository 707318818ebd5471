#pragma once
// The shared KITTI scans (../shared/data), or a skip with a message when they are absent.
#include <gtest/gtest.h>

#include <filesystem>
#include <string>

namespace terragrid::test {

inline std::string sharedSequence() {
  return std::string(TERRAGRID_SHARED_DIR) + "/data/semantickitti/sequences/00";
}
inline std::string referenceDir(const std::string& run) {
  return std::string(TERRAGRID_SHARED_DIR) + "/data/reference/groundgrid/" + run;
}

#define TERRAGRID_REQUIRE_KITTI()                                                               \
  do {                                                                                          \
    if (!std::filesystem::exists(::terragrid::test::sharedSequence() + "/velodyne")) {          \
      GTEST_SKIP() << "shared KITTI scans not found at " << ::terragrid::test::sharedSequence() \
                   << " (tests that need them are skipped)";                                    \
    }                                                                                           \
  } while (0)

}  // namespace terragrid::test
