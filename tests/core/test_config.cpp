#include <gtest/gtest.h>

#include <fstream>

#include "terragrid/config.hpp"

using terragrid::Config;
using terragrid::ConfigError;

namespace {
std::string errorOf(const std::function<void()>& f) {
  try {
    f();
  } catch (const ConfigError& e) {
    return e.what();
  }
  return "";
}
}  // namespace

TEST(Config, DefaultFileEqualsBuiltInDefaults) {
  const Config file =
      terragrid::loadConfig(std::string(TERRAGRID_SOURCE_DIR) + "/config/default.json");
  EXPECT_EQ(terragrid::configToJson(file), terragrid::configToJson(Config{}));
  EXPECT_EQ(file.gridCells(), 364);
}

TEST(Config, CommentsAndPartialFilesAreAccepted) {
  Config c;
  terragrid::applyConfigJson(c, R"({
    // a comment
    "segmentation": { "thread_count": 4 /* inline */ }
  })",
                             "test");
  EXPECT_EQ(c.segmentation.thread_count, 4);
  EXPECT_DOUBLE_EQ(c.grid.resolution_m, 0.33);
}

TEST(Config, UnknownKeyIsNamed) {
  Config c;
  const auto msg =
      errorOf([&] { terragrid::applyConfigJson(c, R"({"grid": {"sizee_m": 3}})", "f"); });
  EXPECT_NE(msg.find("grid.sizee_m"), std::string::npos) << msg;
  EXPECT_NE(errorOf([&] { terragrid::applyConfigJson(c, R"({"nope": 1})", "f"); }).find("nope"),
            std::string::npos);
}

TEST(Config, WrongTypeAndRangeNameTheKeyAndRange) {
  Config c;
  auto msg = errorOf(
      [&] { terragrid::applyConfigJson(c, R"({"segmentation": {"thread_count": "two"}})", "f"); });
  EXPECT_NE(msg.find("segmentation.thread_count"), std::string::npos) << msg;
  EXPECT_NE(msg.find("[1, 64]"), std::string::npos) << msg;
  msg = errorOf([&] {
    terragrid::applyConfigJson(c, R"({"segmentation": {"outlier_tolerance": 0.9}})", "f");
  });
  EXPECT_NE(msg.find("[-0.5, 0.5]"), std::string::npos) << msg;
  msg = errorOf(
      [&] { terragrid::applyConfigJson(c, R"({"segmentation": {"max_ring": 3.5}})", "f"); });
  EXPECT_NE(msg.find("segmentation.max_ring"), std::string::npos) << msg;
  msg = errorOf([&] { terragrid::applyConfigJson(c, R"({"octree": {"enabled": 1}})", "f"); });
  EXPECT_NE(msg.find("true or false"), std::string::npos) << msg;
  // A failed load changes nothing.
  EXPECT_EQ(terragrid::configToJson(c), terragrid::configToJson(Config{}));
}

TEST(Config, OverridesUseDottedKeys) {
  Config c = terragrid::configWithOverrides(
      {"segmentation.thread_count=1", "server.bind=0.0.0.0", "octree.enabled=false"});
  EXPECT_EQ(c.segmentation.thread_count, 1);
  EXPECT_EQ(c.server.bind, "0.0.0.0");
  EXPECT_FALSE(c.octree.enabled);
  EXPECT_NE(errorOf([] {
              terragrid::configWithOverrides({"segmentation.thread_count"});
            }).find("key=value"),
            std::string::npos);
  EXPECT_NE(errorOf([] {
              terragrid::configWithOverrides({"segmentation.threads=2"});
            }).find("segmentation.threads"),
            std::string::npos);
  EXPECT_NE(errorOf([] {
              terragrid::configWithOverrides({"segmentation.thread_count=0"});
            }).find("[1, 64]"),
            std::string::npos);
  EXPECT_NE(errorOf([] {
              terragrid::configWithOverrides({"segmentation.initial_height=top"});
            }).find("\"sensor\""),
            std::string::npos);
}

TEST(Config, MissingFileAndBadJsonAreErrors) {
  EXPECT_NE(
      errorOf([] { terragrid::loadConfig("/nonexistent/terragrid.json"); }).find("cannot open"),
      std::string::npos);
  Config c;
  EXPECT_NE(
      errorOf([&] { terragrid::applyConfigJson(c, "{ not json", "f"); }).find("not valid JSON"),
      std::string::npos);
  EXPECT_NE(errorOf([&] { terragrid::applyConfigJson(c, "[1, 2]", "f"); }).find("object"),
            std::string::npos);
}

TEST(Config, TheTokenIsNeverEchoed) {
  const Config c = terragrid::configWithOverrides({"server.api_token=s3cret"});
  EXPECT_EQ(terragrid::configToJson(c).find("s3cret"), std::string::npos);
}
