#pragma once
// The shared "parse query → validate → answer JSON error" helpers of every route, so that every
// route fails the same way: {"error": {"code": "...", "message": "..."}} with the HTTP status.
// Include after any Eigen/PCL header (httplib's <resolv.h> defines `_res`).
#include <array>
#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>

#include <httplib.h>

namespace terragrid::server {

// Thrown by handlers and helpers; the route wrapper turns it into the JSON error answer.
struct HttpError : std::runtime_error {
  HttpError(int status_code, std::string error_code, const std::string& message)
      : std::runtime_error(message), status(status_code), code(std::move(error_code)) {}
  int status;
  std::string code;
};

void sendError(httplib::Response& res, int status, const std::string& code,
               const std::string& message);
void sendJson(httplib::Response& res, const nlohmann::json& body);
void noStore(httplib::Response& res);

// Query parameters, validated: a bad value is an HttpError 400 "bad_query" naming the parameter.
class Query {
 public:
  explicit Query(const httplib::Request& req) : req_(req) {}
  std::optional<std::string> text(const char* name) const;
  // An integer in [lo, hi]; `fallback` when absent.
  long integer(const char* name, long fallback, long lo, long hi) const;
  std::optional<double> number(const char* name) const;
  // A "x,y,z" triple.
  std::optional<std::array<double, 3>> triple(const char* name) const;

 private:
  const httplib::Request& req_;
};

// Parses a request body as JSON (400 "bad_json" with the parser's message; deeper than
// kMaxJsonDepth: 400 "bad_json" before parsing).
nlohmann::json parseJsonBody(const httplib::Request& req);

// Arrays and objects nested deeper than this are refused (a pose needs 2).
constexpr std::size_t kMaxJsonDepth = 32;
// Whether JSON text nests arrays/objects deeper than `max_depth` (brackets inside strings do
// not count). A linear scan without allocation, done before the parser builds anything.
bool jsonDeeperThan(std::string_view text, std::size_t max_depth);

}  // namespace terragrid::server
