#pragma once
// RequestPolicy: what every request must pass before a route sees it (httplib's pre-routing
// handler, so before any body is read), and the CORS headers on every answer (post-routing).
//
// In this order:
// 1. Host allowlist (DNS rebinding): a Host not allowed is 403 "host_not_allowed". Automatic
//    (server.allowed_hosts empty) on a loopback bind: loopback names and addresses, *.localhost
//    and single-label names; any other dotted name is refused. On other binds: any Host.
// 2. Method: a known path with a method it does not take is 405 with Allow; unknown is 404.
// 3. OPTIONS: a CORS preflight from an allowed origin is 204 with Access-Control-Allow-*; from
//    another origin 403; without Origin 204 with Allow.
// 4. State-changing requests (POST) from a foreign Origin are 403 "origin_not_allowed" unless the
//    origin is in server.cors_allowed_origins. Same origin (Origin equal to http(s)://Host) and
//    requests without Origin (curl, scripts, robots) pass.
// 5. POST with a token configured: "Authorization: Bearer <token>" (scheme in any case, compare
//    in constant time) or 401 — before the body is read, so before any 413.
// 6. Static files: GET/HEAD outside the API go to ViewerFiles (404 for anything else).
// An answer given here leaves the body unread: the connection layer reads and drops it (up to
// server.max_body_bytes; a chunked or longer one closes the connection).
#include <regex>
#include <string>
#include <vector>

#include "viewer_files.hpp"

#include <httplib.h>

namespace terragrid::server {

struct PolicyOptions {
  std::string api_token;                          // empty: no token
  std::vector<std::string> cors_allowed_origins;  // exact origins, or "*"
  std::vector<std::string> allowed_hosts;         // Host names, or "*"; empty: automatic
  bool loopback_bind = true;  // automatic hosts: loopback names only when bound to loopback
  std::string web_dir;        // static viewer files (empty: none)
};

struct RouteMethod {
  std::string method;   // GET or POST
  std::string pattern;  // httplib's regular expression of the path
};

class RequestPolicy {
 public:
  RequestPolicy(PolicyOptions options, const std::vector<RouteMethod>& routes);

  // Pre-routing: true when the request was answered here.
  bool screen(const httplib::Request& req, httplib::Response& res) const;
  // Post-routing: Access-Control-Allow-Origin (and Vary, Expose-Headers) for allowed origins.
  void decorate(const httplib::Request& req, httplib::Response& res) const;

  // "a, b ,c" → {"a", "b", "c"} (empty items dropped).
  static std::vector<std::string> splitList(const std::string& text);
  // Whether an Authorization header carries `token` as a Bearer credential. The time taken
  // depends on the token's length only, not on the header's.
  static bool bearerMatches(const std::string& header, const std::string& token);
  // Whether `bind` (a configured address) is a loopback address.
  static bool isLoopback(const std::string& bind);

 private:
  struct Path {
    std::string text;
    bool literal = false;  // no regular-expression syntax: compared as a string
    std::regex pattern;
    std::vector<std::string> methods;
  };
  const Path* findPath(const std::string& path) const;
  bool hostAllowed(const httplib::Request& req) const;
  bool originListed(const std::string& origin) const;
  bool sameOrigin(const httplib::Request& req, const std::string& origin) const;

  PolicyOptions options_;
  std::vector<Path> paths_;
  ViewerFiles files_;
};

}  // namespace terragrid::server
