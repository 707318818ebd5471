// Request paths and queries as the routes parse them: the URL decoded and split by httplib as
// the server does, every query parser of the routes, the tile path's indices, and the JSON error
// answer quoting the client's text, which must be valid UTF-8 JSON whatever the bytes.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <nlohmann/json.hpp>
#include <string>

#include "http_util.hpp"

namespace {

void mustBeJson(const httplib::Response& res) {
  const nlohmann::json j = nlohmann::json::parse(res.body, nullptr, false);
  if (j.is_discarded() || !j.contains("error")) std::abort();
}

template <typename F>
void guarded(F&& parse) {
  httplib::Response res;
  try {
    parse();
  } catch (const terragrid::server::HttpError& e) {
    if (e.status < 400 || e.status > 499) std::abort();
    terragrid::server::sendError(res, e.status, e.code, e.what());
    mustBeJson(res);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string url(reinterpret_cast<const char*>(data), size);
  const std::size_t q = url.find('?');
  httplib::Request req;
  req.path = httplib::detail::decode_url(url.substr(0, q), false);
  if (q != std::string::npos) httplib::detail::parse_query_text(url.substr(q + 1), req.params);
  const terragrid::server::Query query(req);
  guarded([&] { query.integer("max_points", 0, 0, 100000000); });
  guarded([&] { query.integer("max_voxels", 0, 0, 100000000); });
  guarded([&] { query.number("x"); });
  guarded([&] { query.number("stamp"); });
  guarded([&] { query.triple("min"); });
  guarded([&] { query.box(); });  // .bt/.ot and voxels.bin
  guarded([&] { query.text("layer"); });
  // The tile route's three path segments (z/x/y), whatever they hold.
  guarded([&] {
    const std::size_t a = req.path.find('/'), b = req.path.find('/', a + 1);
    if (a == std::string::npos || b == std::string::npos) return;
    terragrid::server::parseTileIndices(std::string_view(req.path).substr(0, a),
                                        std::string_view(req.path).substr(a + 1, b - a - 1),
                                        std::string_view(req.path).substr(b + 1));
  });
  // The 404 answer quotes the path; any client text goes through validUtf8.
  httplib::Response res;
  terragrid::server::sendError(res, 404, "not_found", "no route GET " + req.path);
  mustBeJson(res);
  const std::string clean = terragrid::server::validUtf8(url);
  if (nlohmann::json::parse("\"" + nlohmann::json(clean).dump().substr(1), nullptr, false)
          .is_discarded())
    std::abort();
  return 0;
}
