#include "viewer_files.hpp"

#include <array>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string_view>

namespace terragrid::server {
namespace {

namespace fs = std::filesystem;

// The vendor files the viewer loads (web/index.html, the import map, web/js/*.js and the images
// leaflet.css names). A test checks that every node_modules path those files name is here.
// The geo view (web/geo.html) loads MapLibre GL's bundle (its worker is inside it) and stylesheet.
constexpr std::array<std::string_view, 11> kVendorFiles = {
    "node_modules/leaflet/dist/leaflet.css",
    "node_modules/leaflet/dist/leaflet.js",
    "node_modules/leaflet/dist/images/layers.png",
    "node_modules/leaflet/dist/images/layers-2x.png",
    "node_modules/leaflet/dist/images/marker-icon.png",
    "node_modules/leaflet/dist/images/marker-icon-2x.png",
    "node_modules/leaflet/dist/images/marker-shadow.png",
    "node_modules/three/build/three.module.js",
    "node_modules/three/examples/jsm/controls/OrbitControls.js",
    "node_modules/maplibre-gl/dist/maplibre-gl.js",
    "node_modules/maplibre-gl/dist/maplibre-gl.css",
};

const char* contentType(std::string_view path) {
  auto ends = [&](std::string_view ext) {
    return path.size() >= ext.size() && path.substr(path.size() - ext.size()) == ext;
  };
  if (ends(".html")) return "text/html; charset=utf-8";
  if (ends(".js") || ends(".mjs")) return "text/javascript; charset=utf-8";
  if (ends(".css")) return "text/css; charset=utf-8";
  if (ends(".png")) return "image/png";
  if (ends(".svg")) return "image/svg+xml";
  if (ends(".json")) return "application/json";
  return "application/octet-stream";
}

}  // namespace

ViewerFiles::ViewerFiles(std::string web_dir) {
  std::error_code ec;
  if (web_dir.empty() || !fs::is_directory(web_dir, ec)) return;
  root_ = fs::canonical(web_dir, ec).string();
  if (ec) root_.clear();
}

std::string ViewerFiles::allowedPath(const std::string& url_path) const {
  if (root_.empty() || url_path.empty() || url_path[0] != '/') return "";
  std::string rel = url_path.substr(1);
  if (rel.empty() || rel.back() == '/') rel += "index.html";
  // Every segment: not empty, no leading '.', no backslash or NUL.
  std::size_t start = 0;
  while (start <= rel.size()) {
    const std::size_t end = std::min(rel.find('/', start), rel.size());
    const std::string_view seg(rel.data() + start, end - start);
    if (seg.empty() || seg.front() == '.' || seg.find('\\') != std::string_view::npos ||
        seg.find('\0') != std::string_view::npos)
      return "";
    start = end + 1;
  }
  const bool own = rel == "index.html" || rel == "geo.html" || rel.rfind("css/", 0) == 0 ||
                   rel.rfind("js/", 0) == 0;
  bool vendor = false;
  for (std::string_view v : kVendorFiles) vendor = vendor || rel == v;
  if (!own && !vendor) return "";
  return rel;
}

bool ViewerFiles::serve(const httplib::Request& req, httplib::Response& res) const {
  const std::string rel = allowedPath(req.path);
  if (rel.empty()) return false;
  std::error_code ec;
  const fs::path real = fs::canonical(fs::path(root_) / rel, ec);
  if (ec || !fs::is_regular_file(real, ec)) return false;
  const std::string text = real.string();
  if (text.size() <= root_.size() + 1 || text.compare(0, root_.size(), root_) != 0 ||
      text[root_.size()] != '/')
    return false;  // a symlink out of web_dir
  std::ifstream in(real, std::ios::binary);
  if (!in) return false;
  std::ostringstream body;
  body << in.rdbuf();
  res.set_content(std::move(body).str(), contentType(rel));
  res.set_header("Cache-Control", "no-cache");
  return true;
}

}  // namespace terragrid::server
