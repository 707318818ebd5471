#include <gtest/gtest.h>

#include <algorithm>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <vector>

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

// server.malloc_arenas (glibc's M_ARENA_MAX) went with glibc's malloc: a configuration that still
// sets it is told so, in a file and in --set, instead of being silently ignored.
TEST(Config, RemovedKeyIsNamedWithWhy) {
  Config c;
  const auto msg = errorOf(
      [&] { terragrid::applyConfigJson(c, R"({"server": {"malloc_arenas": 1}})", "f.json"); });
  EXPECT_NE(msg.find("f.json: key \"server.malloc_arenas\" was removed"), std::string::npos) << msg;
  EXPECT_NE(msg.find("jemalloc"), std::string::npos) << msg;
  const auto set = errorOf([&] { terragrid::applyConfigOverride(c, "server.malloc_arenas=1"); });
  EXPECT_NE(set.find("--set: key \"server.malloc_arenas\" was removed"), std::string::npos) << set;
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

namespace {
// "a.b.c" → value of every leaf of config/default.json (its comments allowed).
void leaves(const nlohmann::json& j, const std::string& prefix,
            std::vector<std::pair<std::string, nlohmann::json>>& out) {
  for (auto it = j.begin(); it != j.end(); ++it) {
    const std::string key = prefix.empty() ? it.key() : prefix + "." + it.key();
    if (it.value().is_object()) {
      leaves(it.value(), key, out);
    } else {
      out.emplace_back(key, it.value());
    }
  }
}

std::vector<std::pair<std::string, nlohmann::json>> defaultLeaves() {
  std::ifstream in(std::string(TERRAGRID_SOURCE_DIR) + "/config/default.json");
  std::stringstream text;
  text << in.rdbuf();
  std::vector<std::pair<std::string, nlohmann::json>> out;
  leaves(nlohmann::json::parse(text.str(), nullptr, true, /*ignore_comments=*/true), "", out);
  return out;
}
}  // namespace

// Every key of config/default.json is one the loader knows, validates by type and range (each
// numeric key has a finite range), and writes back: the table of keys and the defaults file
// name the same keys. A key parsed but never refused, or one the defaults lack, fails here.
TEST(Config, EveryDefaultKeyIsParsedAndValidated) {
  const auto keys = defaultLeaves();
  ASSERT_GT(keys.size(), 40u);
  std::vector<std::pair<std::string, nlohmann::json>> written;
  leaves(nlohmann::json::parse(terragrid::configToJson(Config{})), "", written);
  std::vector<std::string> a, b;
  for (const auto& [k, v] : keys) a.push_back(k);
  for (const auto& [k, v] : written) b.push_back(k);
  std::sort(a.begin(), a.end());
  std::sort(b.begin(), b.end());
  EXPECT_EQ(a, b) << "config/default.json and the keys config.cpp parses differ";
  int refused = 0;
  for (const auto& [key, value] : keys) {
    const Config base =
        terragrid::loadConfig(std::string(TERRAGRID_SOURCE_DIR) + "/config/default.json");
    Config c = base;
    EXPECT_NO_THROW(terragrid::applyConfigOverride(c, key + "=" + value.dump())) << key;
    std::vector<std::string> wrong;
    if (value.is_boolean()) {
      wrong = {"1", "\"yes\"", "[]"};
    } else if (value.is_string()) {
      wrong = {"12", "[]", "{}"};
    } else {
      wrong = {"\"ten\"", "true", "[]", "1e300", "-1e300"};
      if (value.is_number_integer()) wrong.push_back(std::to_string(value.get<long long>()) + ".5");
    }
    for (const auto& w : wrong) {
      const std::string msg = errorOf([&] { terragrid::applyConfigOverride(c, key + "=" + w); });
      EXPECT_NE(msg.find(key), std::string::npos) << "--set " << key << "=" << w << ": " << msg;
      ++refused;
    }
    // A refused value changes nothing.
    EXPECT_EQ(terragrid::configToJson(c), terragrid::configToJson(base)) << key;
  }
  EXPECT_GT(refused, 300);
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
