#pragma once
// The server's log on stderr, one line per event: an access line per request, a line per scan,
// start and stop. stdout carries only the "listening on" line, so scripts can read it.
//
// Levels (server.log_level): error (failures of the server only: 5xx answers, fatal errors),
// warn (also every request answered 4xx and every refused scan), info (default: also every
// request and every scan), debug (also the query strings of the requests).
#include <string>

// httplib after Eigen (its <resolv.h> defines `_res`).
#include <httplib.h>

namespace terragrid::server {

enum class LogLevel { kError = 0, kWarn = 1, kInfo = 2, kDebug = 3 };

bool parseLogLevel(const std::string& text, LogLevel& level);

class ServerLog {
 public:
  static void setLevel(LogLevel level);
  static bool enabled(LogLevel level);
  // Writes "terragrid-server: <UTC time> <text>" as one write(2), so lines of threads never mix.
  static void line(LogLevel level, const std::string& text);
};

// Marks the start of a request on this thread (the access line's duration runs from here).
void markRequestStart();
// The access line of an answered request: client, method, path (with the query at debug),
// status, body bytes, milliseconds since markRequestStart (when it was marked on this thread).
void logRequest(const httplib::Request& req, const httplib::Response& res);

}  // namespace terragrid::server
