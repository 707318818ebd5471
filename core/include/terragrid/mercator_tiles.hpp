#pragma once
// MercatorTiles: the terrain of a geo-anchored map (GeoAnchor) in the Web-Mercator tile scheme
// that MapLibre, Leaflet, OpenLayers and Cesium ask for (EPSG:3857, z/x/y from the north-west,
// 256 px), resampled from the map frame: each pixel is the map cell under its centre (PROJ turns
// the centre into map metres; nearest cell, as the map-frame tiles).
//
// A tile with no known pixel (outside the map, or over cells never seen) has no image: the
// route answers 404, which MapLibre takes as "no data here" without an error. In the DEM
// encodings (terrarium, mapbox) an unknown pixel inside a tile has alpha 0 and the RGB of the
// nearest known pixel of the tile: MapLibre decodes RGB only, and a 0 there would be a cliff to
// −32768 m at the edge of the map. Heights are in the anchor's vertical datum (z +
// GeoAnchor::heightOffset()) in the DEM encodings; `color` keeps the map-frame ramp of the
// metric tiles.
#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "terragrid/geo_anchor.hpp"
#include "terragrid/tile_renderer.hpp"

namespace terragrid {

// west, south, east, north: map metres for a map box, degrees for WGS84, metres for EPSG:3857.
using Box = std::array<double, 4>;

class MercatorTiles {
 public:
  // The zooms: maxzoom is the first whose ground pixel at the anchor is at most a grid cell
  // (one pixel per cell, as the map-frame tiles' native zoom); minzoom is as many levels below
  // as tiles.native_zoom − tiles.min_zoom.
  MercatorTiles(const GeoAnchor& anchor, const TileRenderer& renderer, double resolution_m);

  int minZoom() const { return min_zoom_; }
  int maxZoom() const { return max_zoom_; }
  // Requests may zoom beyond maxzoom by 8 levels (capped at 30), as the map-frame tiles.
  int maxRequestZoom() const;
  // z in [0, maxRequestZoom()], x and y in [0, 2^z).
  bool validTile(long z, long x, long y) const;
  // Encodings this scheme serves: terrarium, mapbox, color (gray16's ±327 m does not hold heights
  // above a vertical datum).
  static bool servesEncoding(TileEncoding encoding);

  // The EPSG:3857 rectangle of a tile.
  static Box tileBox(int z, long x, long y);
  // The EPSG:3857 and WGS84 rectangles around a map box (from points along its edges).
  Box mercatorBoxOf(const Box& map_box) const;
  Box lonLatBoundsOf(const Box& map_box) const;
  // The map box covered by the part of tile (z, x, y) over `map_extent`; nullopt when the tile
  // does not touch it. The route takes the terrain of this box from the window or the store.
  std::optional<Box> mapBoxOfTile(int z, long x, long y, const Box& map_extent) const;
  // Ground metres per pixel at zoom z and latitude `lat_deg`.
  static double groundPixel(int z, double lat_deg);

  // One tile as PNG; nullopt when none of its pixels is known (see above).
  std::optional<std::vector<std::uint8_t>> renderTile(const TerrainView& view,
                                                      const Box& map_extent, int z, long x, long y,
                                                      TileLayer layer, TileEncoding encoding,
                                                      const TileOptions& options) const;

  // TileJSON 3.0.0 a MapLibre raster-dem source reads: WGS84 `bounds` and `center`, minzoom,
  // maxzoom, `encoding`, the tile URL template; plus the map frame's `extent_m`/`center_m`, the
  // CRS and the height offset.
  std::string tileJson(const TerrainView& view, const Box& map_extent,
                       const std::string& url_template, TileLayer layer, TileEncoding encoding,
                       const TileOptions& options) const;

  // From this zoom on (tiles of at most 9.8 km) the map positions of a tile's pixels are
  // interpolated bilinearly between PROJ's at kControl × kControl points (every 16 pixels):
  // the error is below 1 cm (test_mercator_tiles checks it against PROJ per pixel), and a tile
  // costs 289 PROJ calls instead of 65,536.
  static constexpr int kInterpolatedFromZoom = 12;
  static constexpr int kControl = 17;
  // The map positions of the pixel centres i0..i1 × j0..j1 of a tile (row by row); NaN where
  // PROJ cannot transform.
  void mapPositions(int z, const Box& tile, int i0, int i1, int j0, int j1, std::vector<double>& px,
                    std::vector<double>& py) const;
  // Every pixel by PROJ (for the test of the interpolation).
  void exactMapPositions(const Box& tile, int i0, int i1, int j0, int j1, std::vector<double>& px,
                         std::vector<double>& py) const {
    mapPositions(0, tile, i0, i1, j0, j1, px, py);
  }

 private:
  const GeoAnchor& anchor_;
  const TileRenderer& renderer_;
  double origin_lat_ = 0.0;
  int min_zoom_ = 0, max_zoom_ = 0;
};

}  // namespace terragrid
