#include "http_util.hpp"

#include <array>
#include <charconv>
#include <cmath>

namespace terragrid::server {

std::string dumpJson(const nlohmann::json& body) {
  // Replace, not throw: messages quote client text (paths, query values, header values), which
  // may hold any bytes; an invalid UTF-8 sequence becomes U+FFFD.
  return body.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

std::string validUtf8(const std::string& text) {
  const std::string quoted = dumpJson(nlohmann::json(text));  // "..." with U+FFFD
  return nlohmann::json::parse(quoted).get<std::string>();
}

void sendError(httplib::Response& res, int status, const std::string& code,
               const std::string& message) {
  res.status = status;
  nlohmann::json body = {{"error", {{"code", code}, {"message", message}}}};
  res.set_content(dumpJson(body), "application/json");
  noStore(res);
}

void sendJson(httplib::Response& res, const nlohmann::json& body) {
  res.set_content(dumpJson(body), "application/json");
  noStore(res);
}

void noStore(httplib::Response& res) { res.set_header("Cache-Control", "no-store"); }

std::optional<std::string> Query::text(const char* name) const {
  if (!req_.has_param(name)) return std::nullopt;
  return req_.get_param_value(name);
}

std::size_t Query::count(const char* name) const { return req_.get_param_value_count(name); }

long Query::integer(const char* name, long fallback, long lo, long hi) const {
  const auto t = text(name);
  if (!t) return fallback;
  long v = 0;
  const char* first = t->data();
  const char* last = t->data() + t->size();
  auto [ptr, ec] = std::from_chars(first, last, v);
  if (t->empty() || ec != std::errc() || ptr != last || v < lo || v > hi) {
    throw HttpError(400, "bad_query",
                    std::string("query parameter '") + name + "' must be an integer in [" +
                        std::to_string(lo) + ", " + std::to_string(hi) + "], got '" + *t + "'");
  }
  return v;
}

std::optional<double> Query::number(const char* name) const {
  const auto t = text(name);
  if (!t) return std::nullopt;
  double v = 0;
  const char* first = t->data();
  const char* last = t->data() + t->size();
  auto [ptr, ec] = std::from_chars(first, last, v);
  if (t->empty() || ec != std::errc() || ptr != last || !std::isfinite(v)) {
    throw HttpError(
        400, "bad_query",
        std::string("query parameter '") + name + "' must be a finite number, got '" + *t + "'");
  }
  return v;
}

std::optional<std::array<double, 3>> Query::triple(const char* name) const {
  const auto t = text(name);
  if (!t) return std::nullopt;
  const HttpError bad(400, "bad_query",
                      std::string("query parameter '") + name +
                          "' must be three finite numbers x,y,z, got '" + *t + "'");
  std::array<double, 3> out{};
  std::size_t start = 0;
  for (std::size_t i = 0; i < 3; ++i) {
    const std::size_t comma = t->find(',', start);
    if ((i < 2) == (comma == std::string::npos)) throw bad;  // too few or too many parts
    const std::size_t end = i < 2 ? comma : t->size();
    const char* first = t->data() + start;
    const char* last = t->data() + end;
    auto [ptr, ec] = std::from_chars(first, last, out[i]);
    if (first == last || ec != std::errc() || ptr != last || !std::isfinite(out[i])) throw bad;
    start = end + 1;
  }
  return out;
}

std::optional<std::array<std::array<double, 3>, 2>> Query::box() const {
  const auto lo = triple("min"), hi = triple("max");
  if (lo.has_value() != hi.has_value())
    throw HttpError(400, "bad_query", "give both min and max (x,y,z), or neither");
  if (!lo) return std::nullopt;
  for (std::size_t i = 0; i < 3; ++i)
    if ((*lo)[i] > (*hi)[i])
      throw HttpError(400, "bad_query", "min and max must be finite with min <= max on every axis");
  return std::array<std::array<double, 3>, 2>{*lo, *hi};
}

bool jsonDeeperThan(std::string_view text, std::size_t max_depth) {
  std::size_t depth = 0;
  bool in_string = false, escaped = false;
  for (const char c : text) {
    if (in_string) {
      if (escaped) {
        escaped = false;
      } else if (c == '\\') {
        escaped = true;
      } else if (c == '"') {
        in_string = false;
      }
    } else if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      if (++depth > max_depth) return true;
    } else if ((c == ']' || c == '}') && depth > 0) {
      --depth;
    }
  }
  return false;
}

nlohmann::json parseJsonBody(const httplib::Request& req) { return parseJsonText(req.body); }

nlohmann::json parseJsonText(const std::string& text) {
  if (jsonDeeperThan(text, kMaxJsonDepth))
    throw HttpError(400, "bad_json",
                    "body nests arrays/objects deeper than " + std::to_string(kMaxJsonDepth));
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::exception& e) {
    // parse_error (syntax, invalid UTF-8) and out_of_range (a number like 1e400): both the
    // client's body.
    throw HttpError(400, "bad_json", std::string("body is not valid JSON: ") + e.what());
  }
}

std::array<long, 3> parseTileIndices(std::string_view z, std::string_view x, std::string_view y) {
  std::array<long, 3> out{};
  const std::string_view parts[3] = {z, x, y};
  for (int i = 0; i < 3; ++i) {
    const char* first = parts[i].data();
    const char* last = first + parts[i].size();
    auto [ptr, ec] = std::from_chars(first, last, out[static_cast<std::size_t>(i)]);
    if (parts[i].empty() || ec != std::errc() || ptr != last)
      throw HttpError(400, "bad_query", "tile indices out of range");
  }
  return out;
}

}  // namespace terragrid::server
