#include "server_log.hpp"

#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <ctime>
#include <optional>

namespace terragrid::server {
namespace {

using Clock = std::chrono::steady_clock;

std::atomic<int> g_level{static_cast<int>(LogLevel::kInfo)};
thread_local std::optional<Clock::time_point> t_request_start;

std::string utcNow() {
  const auto now = std::chrono::system_clock::now();
  const std::time_t secs = std::chrono::system_clock::to_time_t(now);
  const auto ms =
      std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count() % 1000;
  std::tm tm{};
  gmtime_r(&secs, &tm);
  char buf[96];  // room for any int the format could meet
  std::snprintf(buf, sizeof(buf), "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900,
                tm.tm_mon + 1, tm.tm_mday, tm.tm_hour, tm.tm_min, tm.tm_sec, static_cast<int>(ms));
  return buf;
}

}  // namespace

bool parseLogLevel(const std::string& text, LogLevel& level) {
  if (text == "error") return level = LogLevel::kError, true;
  if (text == "warn") return level = LogLevel::kWarn, true;
  if (text == "info") return level = LogLevel::kInfo, true;
  if (text == "debug") return level = LogLevel::kDebug, true;
  return false;
}

void ServerLog::setLevel(LogLevel level) { g_level = static_cast<int>(level); }

bool ServerLog::enabled(LogLevel level) { return static_cast<int>(level) <= g_level.load(); }

void ServerLog::line(LogLevel level, const std::string& text) {
  if (!enabled(level)) return;
  const std::string out = "terragrid-server: " + utcNow() + " " + text + "\n";
  // One write per line: stderr is unbuffered and write(2) of a short line is not interleaved.
  const ssize_t ignored = ::write(STDERR_FILENO, out.data(), out.size());
  (void)ignored;
}

void markRequestStart() { t_request_start = Clock::now(); }

void logRequest(const httplib::Request& req, const httplib::Response& res) {
  const LogLevel level = res.status >= 500   ? LogLevel::kError
                         : res.status >= 400 ? LogLevel::kWarn
                                             : LogLevel::kInfo;
  std::string duration = "-";
  if (t_request_start) {
    char buf[32];
    std::snprintf(
        buf, sizeof(buf), "%.1f ms",
        std::chrono::duration<double, std::milli>(Clock::now() - *t_request_start).count());
    duration = buf;
    t_request_start.reset();
  }
  if (!ServerLog::enabled(level)) return;
  std::string target = req.path;
  if (ServerLog::enabled(LogLevel::kDebug) && !req.params.empty()) {
    char sep = '?';
    for (const auto& [k, v] : req.params) {
      target += sep + k + "=" + v;
      sep = '&';
    }
  }
  ServerLog::line(level, "access " + (req.remote_addr.empty() ? "-" : req.remote_addr) + " " +
                             req.method + " " + target + " " + std::to_string(res.status) + " " +
                             std::to_string(res.body.size()) + " B " + duration);
}

}  // namespace terragrid::server
