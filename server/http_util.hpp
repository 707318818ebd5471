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

// The JSON text of `body`, invalid UTF-8 in any string replaced by U+FFFD (never throws).
std::string dumpJson(const nlohmann::json& body);
// `text` with every invalid UTF-8 sequence replaced by U+FFFD (for client text put into
// answers: a Host header in a URL, a path in a message).
std::string validUtf8(const std::string& text);

void sendError(httplib::Response& res, int status, const std::string& code,
               const std::string& message);
void sendJson(httplib::Response& res, const nlohmann::json& body);
void noStore(httplib::Response& res);

// Query parameters, validated: a bad value is an HttpError 400 "bad_query" naming the parameter.
class Query {
 public:
  explicit Query(const httplib::Request& req) : req_(req) {}
  std::optional<std::string> text(const char* name) const;
  // How many times the parameter is given.
  std::size_t count(const char* name) const;
  // An integer in [lo, hi]; `fallback` when absent.
  long integer(const char* name, long fallback, long lo, long hi) const;
  std::optional<double> number(const char* name) const;
  // A "x,y,z" triple.
  std::optional<std::array<double, 3>> triple(const char* name) const;
  // The obstacle box ?min=x,y,z&max=x,y,z of the octree reads (.bt/.ot, voxels.bin): both, finite,
  // min <= max on every axis; nullopt without either (the whole map); else 400 "bad_query".
  std::optional<std::array<std::array<double, 3>, 2>> box() const;

 private:
  const httplib::Request& req_;
};

// Parses a request body as JSON (400 "bad_json" with the parser's message, also for invalid
// UTF-8 and for numbers out of double range such as 1e400; deeper than kMaxJsonDepth: 400
// "bad_json" before parsing).
nlohmann::json parseJsonBody(const httplib::Request& req);
nlohmann::json parseJsonText(const std::string& text);

// The z/x/y of a tile path (400 "bad_query" when one is not a long).
std::array<long, 3> parseTileIndices(std::string_view z, std::string_view x, std::string_view y);

// Arrays and objects nested deeper than this are refused (a pose needs 2).
constexpr std::size_t kMaxJsonDepth = 32;
// Whether JSON text nests arrays/objects deeper than `max_depth` (brackets inside strings do
// not count). A linear scan without allocation, done before the parser builds anything.
bool jsonDeeperThan(std::string_view text, std::size_t max_depth);

}  // namespace terragrid::server
