#pragma once
// GeoAnchor: where the map frame lies on the Earth (map.geo.*, docs/configuration.md "map.geo"),
// with PROJ doing the geodesy.
//
// The map frame is an exact affine image of a projected CRS (its easting E, northing N):
// - mode "origin": the CRS is a transverse Mercator centred on the origin (lat_0, lon_0, scale 1,
//   WGS84), and the map +x axis points at compass bearing `heading` (90°: east):
//     E = x·sin(heading) − y·cos(heading),  N = x·cos(heading) + y·sin(heading),
//   height = z + alt. Within a few km of the origin this is the local east-north-up plane to
//   millimetres horizontally (heights are not corrected for the Earth's curvature, 8 cm at 1 km).
// - mode "epsg": the CRS is EPSG:<code> (projected, metres), E = x + offset_easting,
//   N = y + offset_northing, height = z + offset_up: a "UTM minus an offset" map frame.
//
// A GeoAnchor is used by many HTTP threads at once: PROJ objects are not thread-safe, so each
// call borrows a transformer of its own from a small pool.
#include <array>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "terragrid/config.hpp"

namespace terragrid {

// An anchor PROJ cannot build (unknown EPSG code, not a projected CRS in metres).
struct GeoAnchorError : std::invalid_argument {
  using std::invalid_argument::invalid_argument;
};

class GeoAnchor {
 public:
  // Null for mode "none"; throws GeoAnchorError for a CRS PROJ does not know or cannot use.
  static std::unique_ptr<GeoAnchor> fromConfig(const GeoConfig& config);
  explicit GeoAnchor(const GeoConfig& config);
  ~GeoAnchor();
  GeoAnchor(const GeoAnchor&) = delete;
  GeoAnchor& operator=(const GeoAnchor&) = delete;

  const std::string& mode() const { return mode_; }
  // The projected CRS as WKT 1 (what GDAL's GeoTIFF writer takes) and its name.
  const std::string& crsWkt() const { return wkt_; }
  const std::string& crsName() const { return name_; }
  // "EPSG:32632", or the PROJ string of the local transverse Mercator.
  const std::string& crsDefinition() const { return definition_; }
  // height in the anchor's vertical datum = map z + heightOffset().
  double heightOffset() const { return height_offset_; }

  // The affine map (x, y) → (E, N) of the CRS: E = a[0] + a[1]·x + a[2]·y,
  // N = a[3] + a[4]·x + a[5]·y (GDAL's geotransform order, with map metres as "pixels").
  const std::array<double, 6>& mapToCrs() const { return affine_; }

  // In place: map x, y → WGS84 longitude, latitude (degrees). Points PROJ cannot transform
  // become NaN.
  void mapToLonLat(std::vector<double>& x, std::vector<double>& y) const;
  // In place: EPSG:3857 (Web Mercator metres) → map x, y; NaN where PROJ cannot transform.
  void webMercatorToMap(std::vector<double>& x, std::vector<double>& y) const;

  // Spherical Web Mercator (EPSG:3857) of WGS84 degrees and back: closed formulas, no PROJ.
  static constexpr double kEarthRadius = 6378137.0;
  static void lonLatToWebMercator(double lon, double lat, double& x, double& y);
  static void webMercatorToLonLat(double x, double y, double& lon, double& lat);

 private:
  struct Transformer;
  std::unique_ptr<Transformer> borrow() const;
  void giveBack(std::unique_ptr<Transformer> t) const;
  std::unique_ptr<Transformer> makeTransformer() const;
  void crsToMap(std::vector<double>& e, std::vector<double>& n) const;
  void mapToCrs(std::vector<double>& x, std::vector<double>& y) const;

  std::string mode_, definition_, wkt_, name_;
  double height_offset_ = 0.0;
  std::array<double, 6> affine_{};
  struct Pool;
  std::unique_ptr<Pool> pool_;
};

}  // namespace terragrid
