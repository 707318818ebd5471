// HTTP as clients expect it, and safe defaults (issue 14 item 2, issue 11 item 10), against a
// real terragrid-server: body-less POSTs, 405 with Allow, 401 before 413, the Bearer scheme in
// any case, CORS (allowed origins, preflight), foreign-origin POSTs refused, the Host allowlist,
// only the viewer's files served, JSON nesting depth. 127.0.0.1 only.
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <thread>

#include "loopback_socket.hpp"
#include "server_process.hpp"

namespace terragrid::test {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

const std::string kToken = "conventions-token";

std::vector<std::string> quiet(std::vector<std::string> args) {
  args.insert(args.begin(), {"--set", "octree.enabled=false"});
  return args;
}

// One request on a fresh connection.
SimpleResponse ask(const ServerProcess& s, const std::string& method, const std::string& path,
                   const std::string& extra = "", const std::string& body = "") {
  LoopbackSocket c(s.port());
  c.send(request(method, path, s.port(), extra, body));
  return c.read(10000);
}

std::string errorCode(const SimpleResponse& r) {
  try {
    return json::parse(r.body)["error"]["code"].get<std::string>();
  } catch (const std::exception&) {
    return "(not a JSON error: " + r.body + ")";
  }
}

// A synthetic raw xyzi scan: a ring of ground points around the sensor.
std::string groundScan() {
  std::string body;
  for (int i = 0; i < 2000; ++i) {
    const float a = static_cast<float>(i) * 0.00314159f * 2.0f, r = 5.0f + (i % 40) * 0.5f;
    const float p[4] = {r * std::cos(a), r * std::sin(a), -1.73f, 0.5f};
    body.append(reinterpret_cast<const char*>(p), sizeof p);
  }
  return body;
}

// `curl -X POST .../map/reset`: no body and no Content-Length (was 400 after the read timeout).
TEST(HttpConventions, BodylessPostsWork) {
  ServerProcess s(quiet({}));
  ASSERT_TRUE(s.ready());
  LoopbackSocket c(s.port());
  const auto t0 = std::chrono::steady_clock::now();
  c.send("POST /api/v1/map/reset HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
  SimpleResponse r = c.read(3000);
  EXPECT_EQ(r.status, 200) << r.body;
  EXPECT_NE(r.body.find("\"reset\":true"), std::string::npos) << r.body;
  EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(2));
  // Same connection: octree/clear with its box in the query.
  c.send("POST /api/v1/octree/clear?min=5,2,-2&max=15,8,1 HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
  r = c.read(3000);
  EXPECT_EQ(r.status, 200) << r.body;
  EXPECT_NE(r.body.find("deleted_leaves"), std::string::npos) << r.body;
  // POST /scans without a body: a clear 400, not "ended before its Content-Length".
  c.send("POST /api/v1/scans HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
  r = c.read(3000);
  EXPECT_EQ(r.status, 400) << r.body;
  EXPECT_EQ(errorCode(r), "empty_body") << r.body;
  EXPECT_EQ(ask(s, "POST", "/api/v1/scans", "Content-Length: 0\r\n").status, 400);
  EXPECT_EQ(errorCode(ask(s, "POST", "/api/v1/scans", "Content-Length: 0\r\n")), "empty_body");
}

// A wrong method is 405 with Allow (was 404); OPTIONS without Origin lists the methods.
TEST(HttpConventions, WrongMethodIs405WithAllow) {
  ServerProcess s(quiet({}));
  ASSERT_TRUE(s.ready());
  SimpleResponse r = ask(s, "PUT", "/api/v1/scans", "", "x");
  EXPECT_EQ(r.status, 405) << r.body;
  EXPECT_EQ(r.header("allow"), "POST, OPTIONS");
  EXPECT_EQ(errorCode(r), "method_not_allowed");
  r = ask(s, "GET", "/api/v1/map/reset");
  EXPECT_EQ(r.status, 405) << r.body;
  EXPECT_EQ(r.header("allow"), "POST, OPTIONS");
  r = ask(s, "POST", "/api/v1/status", "", "{}");
  EXPECT_EQ(r.status, 405) << r.body;
  EXPECT_EQ(r.header("allow"), "GET, HEAD, OPTIONS");
  r = ask(s, "DELETE", "/api/v1/terrain/tiles/20/1/2.png");
  EXPECT_EQ(r.status, 405) << r.body;
  r = ask(s, "OPTIONS", "/api/v1/healthz");
  EXPECT_EQ(r.status, 204);
  EXPECT_EQ(r.header("allow"), "GET, HEAD, OPTIONS");
  EXPECT_EQ(ask(s, "GET", "/api/v1/nothing").status, 404);
}

// With a token: an unauthenticated oversized POST is 401 (was 413), the lower-case scheme
// works, near-miss tokens are refused, and the connection stays usable after a refused body.
TEST(HttpConventions, AuthBeforeSizeLimitAndSchemeInAnyCase) {
  ServerProcess s(quiet({"--set", "server.max_body_bytes=4096"}), {"TERRAGRID_TOKEN=" + kToken});
  ASSERT_TRUE(s.ready());
  const std::string big(10000, '\0');
  SimpleResponse r = ask(s, "POST", "/api/v1/scans", "", big);
  EXPECT_EQ(r.status, 401) << r.body;
  EXPECT_EQ(r.header("www-authenticate"), "Bearer");
  // A refused body within the limit is read and dropped: the connection carries on.
  LoopbackSocket c(s.port());
  c.send(request("POST", "/api/v1/scans", s.port(), "", std::string(3000, '\0')));
  EXPECT_EQ(c.read(5000).status, 401);
  c.send(request("GET", "/healthz", s.port()));
  EXPECT_EQ(c.read(5000).status, 200) << "the refused body was not skipped";

  r = ask(s, "POST", "/api/v1/scans", "Authorization: Bearer " + kToken + "\r\n", big);
  EXPECT_EQ(r.status, 413) << r.body;
  r = ask(s, "POST", "/api/v1/map/reset", "Authorization: bearer " + kToken + "\r\n");
  EXPECT_EQ(r.status, 200) << r.body;
  r = ask(s, "POST", "/api/v1/map/reset", "Authorization: BEARER " + kToken + "\r\n");
  EXPECT_EQ(r.status, 200) << r.body;
  for (const std::string& wrong : {kToken + "x", kToken.substr(0, kToken.size() - 1),
                                   std::string(""), std::string("x"), "Basic " + kToken, kToken}) {
    const std::string header =
        wrong.rfind("Basic", 0) == 0 || wrong == kToken ? wrong : "Bearer " + wrong;
    r = ask(s, "POST", "/api/v1/map/reset", "Authorization: " + header + "\r\n");
    EXPECT_EQ(r.status, 401) << "'" << header << "': " << r.body;
  }
}

// A page on another origin cannot change the map (no preflight for text/plain): 403, nothing
// changed. Same origin and no Origin (curl) pass.
TEST(HttpConventions, ForeignOriginPostsAreRefused) {
  ServerProcess s(quiet({}));
  ASSERT_TRUE(s.ready());
  const std::string scan = groundScan();
  ASSERT_EQ(
      ask(s, "POST", "/api/v1/scans", "Content-Type: application/octet-stream\r\n", scan).status,
      200);
  json st;
  for (int i = 0; i < 100; ++i) {  // counted just after the answer
    st = json::parse(ask(s, "GET", "/api/v1/status").body);
    if (st["scans_processed"] == 1) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ASSERT_EQ(st["scans_processed"], 1);
  for (const char* path : {"/api/v1/map/reset", "/api/v1/scans", "/api/v1/poses",
                           "/api/v1/octree/clear?min=0,0,0&max=1,1,1"}) {
    const SimpleResponse r =
        ask(s, "POST", path, "Origin: http://evil.example\r\nContent-Type: text/plain\r\n",
            path == std::string("/api/v1/scans") ? scan : "");
    EXPECT_EQ(r.status, 403) << path << ": " << r.body;
    EXPECT_EQ(errorCode(r), "origin_not_allowed") << path;
  }
  EXPECT_EQ(ask(s, "POST", "/api/v1/map/reset", "Origin: null\r\n").status, 403);
  st = json::parse(ask(s, "GET", "/api/v1/status").body);
  EXPECT_EQ(st["scans_processed"], 1) << st.dump();
  const std::string same = "Origin: http://127.0.0.1:" + std::to_string(s.port()) + "\r\n";
  EXPECT_EQ(ask(s, "POST", "/api/v1/map/reset", same).status, 200);
  EXPECT_EQ(ask(s, "POST", "/api/v1/map/reset").status, 200);
}

// CORS: an allowed origin gets its preflight (204 with Allow-Origin/-Methods/-Headers) and
// Access-Control-Allow-Origin on answers; another origin gets neither.
TEST(HttpConventions, CorsForConfiguredOrigins) {
  const std::string dash = "http://dash.example:3000";
  ServerProcess s(quiet({"--set", "server.cors_allowed_origins=" + dash + ", https://b.example"}));
  ASSERT_TRUE(s.ready());
  SimpleResponse r = ask(s, "OPTIONS", "/api/v1/scans",
                         "Origin: " + dash +
                             "\r\nAccess-Control-Request-Method: POST\r\n"
                             "Access-Control-Request-Headers: authorization, content-type\r\n");
  EXPECT_EQ(r.status, 204) << r.body;
  EXPECT_EQ(r.header("access-control-allow-origin"), dash);
  EXPECT_NE(r.header("access-control-allow-methods").find("POST"), std::string::npos);
  EXPECT_NE(r.header("access-control-allow-headers").find("authorization"), std::string::npos);
  r = ask(s, "GET", "/api/v1/status", "Origin: " + dash + "\r\n");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.header("access-control-allow-origin"), dash);
  EXPECT_EQ(r.header("vary"), "Origin");
  r = ask(s, "GET", "/api/v1/terrain/height", "Origin: " + dash + "\r\n");  // errors too
  EXPECT_EQ(r.status, 400);
  EXPECT_EQ(r.header("access-control-allow-origin"), dash);
  r = ask(s, "POST", "/api/v1/map/reset", "Origin: https://b.example\r\n");
  EXPECT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(r.header("access-control-allow-origin"), "https://b.example");

  r = ask(s, "OPTIONS", "/api/v1/scans",
          "Origin: http://evil.example\r\nAccess-Control-Request-Method: POST\r\n");
  EXPECT_EQ(r.status, 403);
  EXPECT_EQ(r.header("access-control-allow-origin"), "");
  r = ask(s, "GET", "/api/v1/status", "Origin: http://evil.example\r\n");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.header("access-control-allow-origin"), "");
}

// DNS rebinding: bound to loopback, a request for another domain's Host is refused; an explicit
// server.allowed_hosts is exact.
TEST(HttpConventions, HostAllowlist) {
  {
    ServerProcess s(quiet({}));
    ASSERT_TRUE(s.ready());
    LoopbackSocket c(s.port());
    c.send("GET /api/v1/status HTTP/1.1\r\nHost: rebind.evil.example:8080\r\n\r\n");
    const SimpleResponse r = c.read(3000);
    EXPECT_EQ(r.status, 403) << r.body;
    EXPECT_EQ(errorCode(r), "host_not_allowed");
    LoopbackSocket d(s.port());
    d.send("GET /api/v1/status HTTP/1.1\r\nHost: localhost:8080\r\n\r\n");
    EXPECT_EQ(d.read(3000).status, 200);
  }
  {
    ServerProcess s(quiet({"--set", "server.allowed_hosts=terrain.lan"}));
    ASSERT_TRUE(s.ready());
    LoopbackSocket c(s.port());
    c.send("GET /healthz HTTP/1.1\r\nHost: terrain.lan:8080\r\n\r\n");
    EXPECT_EQ(c.read(3000).status, 200);
    EXPECT_EQ(ask(s, "GET", "/healthz").status, 403);  // Host 127.0.0.1 is not in the list
  }
}

// Static files: the viewer's own files and the listed vendor files only; no dotfiles, no other
// node_modules files, no package manifests, no symlink out of web_dir.
TEST(HttpConventions, OnlyTheViewersFilesAreServed) {
  const fs::path web = fs::temp_directory_path() / ("tg_web_" + std::to_string(::getpid()));
  const fs::path outside = fs::temp_directory_path() / ("tg_out_" + std::to_string(::getpid()));
  fs::remove_all(web);
  fs::create_directories(web / "js");
  fs::create_directories(web / "css");
  fs::create_directories(web / "node_modules/three/build");
  fs::create_directories(web / "node_modules/playwright-core");
  fs::create_directories(outside);
  auto put = [](const fs::path& p, const std::string& text) { std::ofstream(p) << text; };
  put(web / "index.html", "<html>viewer</html>");
  put(web / "js/main.js", "export {};");
  put(web / "css/viewer.css", "body{}");
  put(web / ".env", "SECRET=1");
  put(web / "package.json", "{}");
  put(web / "node_modules/three/build/three.module.js", "export const x = 1;");
  put(web / "node_modules/playwright-core/index.js", "driver");
  put(outside / "secret.js", "outside");
  fs::create_symlink(outside / "secret.js", web / "js/escape.js");
  ServerProcess s(quiet({"--set", "server.web_dir=" + web.string()}));
  ASSERT_TRUE(s.ready());
  auto get = [&](const std::string& path) { return ask(s, "GET", path); };
  SimpleResponse r = get("/");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.body, "<html>viewer</html>");
  EXPECT_EQ(get("/index.html").status, 200);
  r = get("/js/main.js");
  EXPECT_EQ(r.status, 200);
  EXPECT_NE(r.header("content-type").find("javascript"), std::string::npos);
  EXPECT_EQ(get("/css/viewer.css").status, 200);
  EXPECT_EQ(get("/node_modules/three/build/three.module.js").status, 200);
  for (const char* bad :
       {"/.env", "/package.json", "/node_modules/playwright-core/index.js", "/js/escape.js",
        "/js/../.env", "/%2e%2e/etc/passwd", "/node_modules/three/package.json"}) {
    r = get(bad);
    EXPECT_EQ(r.status, 404) << bad << ": " << r.body;
    EXPECT_EQ(r.body.find("SECRET"), std::string::npos);
    EXPECT_EQ(r.body.find("outside"), std::string::npos);
  }
  EXPECT_EQ(ask(s, "POST", "/index.html", "", "x").status, 405);
  s.stop();
  fs::remove_all(web);
  fs::remove_all(outside);
}

// Every node_modules file the real viewer (web/index.html, its import map, web/js/*.js) and
// leaflet.css load is served, and nothing else of node_modules is.
TEST(HttpConventions, TheViewersVendorFilesAreAllServed) {
  const fs::path web = fs::path(TERRAGRID_SOURCE_DIR) / "web";
  if (!fs::exists(web / "node_modules/leaflet") || !fs::exists(web / "node_modules/three"))
    GTEST_SKIP() << "web/node_modules not installed (npm ci in web/)";
  auto read = [](const fs::path& p) {
    std::ifstream in(p);
    std::stringstream ss;
    ss << in.rdbuf();
    return ss.str();
  };
  std::set<std::string> wanted;
  const std::regex ref(R"(node_modules/[A-Za-z0-9_./@-]+)");
  std::vector<fs::path> sources = {web / "index.html"};
  for (const auto& e : fs::directory_iterator(web / "js"))
    if (e.path().extension() == ".js") sources.push_back(e.path());
  std::string import_addons;
  for (const fs::path& p : sources) {
    const std::string text = read(p);
    for (std::sregex_iterator it(text.begin(), text.end(), ref), end; it != end; ++it) {
      const std::string m = it->str();
      if (m.back() == '/') {
        import_addons = m;  // the "three/addons/" prefix of the import map
      } else {
        wanted.insert(m);
      }
    }
  }
  // Bare imports through the import map: 'three/addons/X' → <addons prefix>X.
  const std::regex addon(R"(from\s+'three/addons/([^']+)')");
  for (const fs::path& p : sources) {
    const std::string text = read(p);
    for (std::sregex_iterator it(text.begin(), text.end(), addon), end; it != end; ++it)
      wanted.insert(import_addons + (*it)[1].str());
  }
  // Images named by leaflet.css, relative to it.
  const std::string css = read(web / "node_modules/leaflet/dist/leaflet.css");
  const std::regex url(R"(url\((images/[^)]+)\))");
  for (std::sregex_iterator it(css.begin(), css.end(), url), end; it != end; ++it)
    wanted.insert("node_modules/leaflet/dist/" + (*it)[1].str());
  ASSERT_GE(wanted.size(), 4u);
  ServerProcess s(quiet({"--set", "server.web_dir=" + web.string()}));
  ASSERT_TRUE(s.ready());
  for (const std::string& f : wanted) {
    const SimpleResponse r = ask(s, "GET", "/" + f);
    EXPECT_EQ(r.status, 200) << f;
    EXPECT_EQ(r.body.size(), fs::file_size(web / f)) << f;
  }
  EXPECT_EQ(ask(s, "GET", "/node_modules/playwright-core/package.json").status, 404);
  EXPECT_EQ(ask(s, "GET", "/node_modules/leaflet/package.json").status, 404);
}

// JSON nested deeper than the limit is refused before parsing, with a message that says so.
TEST(HttpConventions, JsonNestingDepthIsLimited) {
  ServerProcess s(quiet({}));
  ASSERT_TRUE(s.ready());
  const std::string deep =
      "{\"stamp\": 1, \"matrix\": " + std::string(5000, '[') + std::string(5000, ']') + "}";
  SimpleResponse r = ask(s, "POST", "/api/v1/poses", "Content-Type: application/json\r\n", deep);
  EXPECT_EQ(r.status, 400) << r.body;
  EXPECT_EQ(errorCode(r), "bad_json");
  EXPECT_NE(r.body.find("deeper"), std::string::npos) << r.body;
  // Brackets inside strings do not count: past the depth check, the unknown key is what is
  // refused (bad_pose, issue 14: unknown pose keys are errors); a normal pose still works.
  r = ask(s, "POST", "/api/v1/poses", "Content-Type: application/json\r\n",
          R"({"stamp": 1, "note": "[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[", )"
          R"("matrix": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]})");
  EXPECT_EQ(r.status, 400) << r.body;
  EXPECT_EQ(errorCode(r), "bad_pose") << r.body;
  r = ask(s, "POST", "/api/v1/poses", "Content-Type: application/json\r\n",
          R"({"stamp": 1, "matrix": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]})");
  EXPECT_EQ(r.status, 200) << r.body;
  EXPECT_EQ(ask(s, "GET", "/healthz").status, 200);
}

// The policy's own answers quote what the client sent as printable ASCII: invalid UTF-8 in a
// path, Origin or Host gives its 4xx (a JSON error that parses), never a 500.
TEST(HttpConventions, PolicyAnswersQuoteClientTextSafely) {
  ServerProcess s(quiet({}));
  ASSERT_TRUE(s.ready());
  SimpleResponse r = ask(s, "GET", "/%FF");
  EXPECT_EQ(r.status, 404) << r.body;
  EXPECT_EQ(errorCode(r), "not_found");
  r = ask(s, "PUT", "/api/v1/scans?x=%FF", "", "x");
  EXPECT_EQ(r.status, 405) << r.body;
  r = ask(s, "POST", "/api/v1/map/reset", "Origin: http://\xff\xfe.example\r\n");
  EXPECT_EQ(r.status, 403) << r.body;
  EXPECT_EQ(errorCode(r), "origin_not_allowed");
  LoopbackSocket c(s.port());
  c.send("GET /healthz HTTP/1.1\r\nHost: \xff.evil.example\r\n\r\n");
  r = c.read(3000);
  EXPECT_EQ(r.status, 403) << r.body;
  EXPECT_EQ(errorCode(r), "host_not_allowed");
  EXPECT_EQ(ask(s, "GET", "/healthz").status, 200);
}

}  // namespace
}  // namespace terragrid::test
