#pragma once
// ViewerFiles: the static files of the web viewer, and nothing else from web_dir.
//
// Served: index.html, whatever lies under css/ and js/ (the viewer's own files), and the vendor
// files the viewer loads from node_modules, named one by one (kVendorFiles in viewer_files.cpp:
// what web/index.html and web/js/*.js import, and the images leaflet.css refers to). Never: a
// path with a segment starting with '.' (dotfiles, ".."), any other node_modules file
// (playwright-core, package manifests), or a file whose real path (symlinks resolved) lies outside
// web_dir.
#include <string>

#include <httplib.h>

namespace terragrid::server {

class ViewerFiles {
 public:
  explicit ViewerFiles(std::string web_dir);  // empty or missing: serves nothing

  // Answers a GET/HEAD for `req.path` when it is a viewer file; false otherwise (untouched).
  bool serve(const httplib::Request& req, httplib::Response& res) const;
  // The path relative to web_dir that `url_path` may be served from, or "" when none.
  std::string allowedPath(const std::string& url_path) const;

 private:
  std::string root_;  // canonical web_dir, "" when none
};

}  // namespace terragrid::server
