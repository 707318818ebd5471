#pragma once
// TileRenderer: the terrain window as PNG images (docs/api.md, the terrain routes).
//
// Geometry: 256 × 256 px tiles; at zoom z a pixel is resolution · 2^(native_zoom − z) metres and
// tile (x, y) covers map x ∈ [x·T, (x+1)·T) and map y ∈ (−(y+1)·T, −y·T], T = 256 · pixel. Pixel
// (i, j) (column, row) samples the grid cell under its centre, x = x·T + (i + ½)·pixel,
// y = −y·T − (j + ½)·pixel (nearest cell, no averaging at coarse zooms).
//
// Values per layer: height (terrain z, m), confidence ([0, 1]), obstacles (obstacle points in
// the cell in the last scan). A cell is known when it has been observed (a point fell into it
// since it entered the window) and its confidence is at least the request's min_confidence
// (default kMinConfidence); unknown cells and everything outside the window are transparent.
//
// Encodings:
// - terrarium: RGBA, v + 32768 = R·256 + G + B/256 (step 1/256), alpha 0 unknown, 255 known;
// - mapbox:    RGBA, v = −10000 + (R·65536 + G·256 + B) · 0.1 (step 0.1), alpha as terrarium;
// - gray16:    one 16-bit gray band (PNG colour type 0) as GIS tools read it: stored s ≥ 1 for a
//              known cell, v = s · scale + offset; s = 0 is unknown (a tRNS chunk says so, GDAL
//              reports NoData 0); tEXt chunks carry scale, offset and layer;
// - color:     RGBA shaded colour ramp for people (not for decoding): heights over a fixed range
//              given by the request (color_min/color_max) or else the window's known range,
//              confidence over [0, 1]; obstacles in magenta, a colour outside the ramp.
#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "terragrid/config.hpp"
#include "terragrid/scratch_pool.hpp"
#include "terragrid/sliding_grid.hpp"
#include "terragrid/terrain_lattice.hpp"

namespace terragrid {

// A consistent copy of the terrain for readers: the grid's layers in logical order, r·N + c
// (`grid.observed` may be empty: then only confidence decides).
struct TerrainView {
  GridSnapshot grid;
  TerrainLattice lattice;  // of the grid's cells (global indices; valid once initialized)
  // The whole map's extent (west, south, east, north; map metres) when a store keeps more than
  // the window: tiles.json's bounds cover it.
  std::optional<std::array<double, 4>> map_extent;
};

// The first three are the window's own layers; the rest are the navigation layers (issue 16),
// computed per request over the whole map (server/nav_maps.hpp) and drawn with renderValues():
// occupancy (0 free, 1 occupied; occupancy_grid.hpp), slope (degrees), roughness (m), step
// height (m) and traversability (0 … 1) (terrain_analysis.hpp).
enum class TileLayer {
  kHeight,
  kConfidence,
  kObstacles,
  kOccupancy,
  kSlope,
  kRoughness,
  kStep,
  kTraversability
};
// Whether a layer is a navigation layer (not a layer of the window's cells).
bool isNavigationLayer(TileLayer layer);

// What a request may choose beyond layer and encoding.
struct TileOptions {
  double min_confidence = 1e-4;  // cells below are unknown (transparent)
  // encoding=color, height layer: the ramp's ends in metres (both or neither); slope, roughness
  // and step: the ramp's ends in the layer's unit (the route fills in [0, limit] by default).
  std::optional<double> color_min, color_max;
};
enum class TileEncoding { kTerrarium, kMapbox, kGray16, kColor };

bool parseTileLayer(const std::string& text, TileLayer& layer);
bool parseTileEncoding(const std::string& text, TileEncoding& encoding);
const char* tileLayerName(TileLayer layer);
const char* tileEncodingName(TileEncoding encoding);

// A sampled cell value.
struct TerrainSample {
  bool inside = false;  // inside the grid window
  bool known = false;   // observed and confident enough
  float height = 0.f;
  float confidence = 0.f;
  float obstacles = 0.f;
};

class TileRenderer {
 public:
  static constexpr int kTileSize = 256;
  // Tiles' working buffers kept idle between tiles (~0.7 MiB each; scratch_pool.hpp).
  static constexpr std::size_t kKeptScratch = 4;
  static constexpr float kMinConfidence = 1e-4f;
  // gray16 for heights: 1 cm steps around 0 (−327.68 m … +327.67 m).
  static constexpr double kHeightScale = 0.01;
  static constexpr double kHeightOffset = -327.68;

  TileRenderer(const TilesConfig& tiles, double resolution_m);

  int nativeZoom() const { return native_zoom_; }
  int minZoom() const { return min_zoom_; }
  // tiles.min_confidence: what a request that gives no min_confidence gets.
  double defaultMinConfidence() const { return default_min_confidence_; }
  double pixelSize(int z) const;  // metres per pixel at zoom z
  double tileSpan(int z) const;   // metres per tile side at zoom z
  bool validZoom(int z) const;    // within [0, native_zoom + 8]

  // gray16 scale and offset of a layer: value = stored · scale + offset.
  static double valueScale(TileLayer layer);
  static double valueOffset(TileLayer layer);

  static TerrainSample sample(const TerrainView& view, double x, double y,
                              double min_confidence = kMinConfidence);
  // The value of `layer` in the cell under map (x, y), if that cell is inside the view and
  // known (as in the tiles); false otherwise. The Web-Mercator tiles sample with it.
  static bool layerValueAt(const TerrainView& view, double x, double y, TileLayer layer,
                           double min_confidence, float& value);

  // One tile as PNG bytes.
  std::vector<std::uint8_t> renderTile(const TerrainView& view, int z, long x, long y,
                                       TileLayer layer, TileEncoding encoding,
                                       const TileOptions& options = {}) const;
  // A tile (or any image) of values computed elsewhere (the navigation layers): `values` and
  // `known` row-major, row 0 north, `pixel_m` metres per pixel; encoded like renderTile's.
  // encoding=color: occupancy occupied dark, free white, half transparent; traversability red
  // (0) → yellow → green (1); slope, roughness and step on the turbo ramp over colorRange.
  std::vector<std::uint8_t> renderValues(const std::vector<float>& values,
                                         const std::vector<std::uint8_t>& known, int width,
                                         int height, double pixel_m, TileLayer layer,
                                         TileEncoding encoding, const TerrainView& view,
                                         const TileOptions& options = {}) const;
  // The whole window, one pixel per cell, north up: pixel (i, j) is the cell whose centre is
  // at x = west + (i + ½)·res, y = north − (j + ½)·res (see windowWest/North).
  std::vector<std::uint8_t> renderHeightmap(const TerrainView& view, TileLayer layer,
                                            TileEncoding encoding,
                                            const TileOptions& options = {}) const;
  static double windowWest(const GridSnapshot& grid);
  static double windowNorth(const GridSnapshot& grid);
  // The ESRI world file (.pgw) of the heightmap: pixel size, rotations 0, −pixel size, and the
  // map position of the upper-left pixel's centre, one number a line.
  static std::string worldFile(const GridSnapshot& grid);

  // The ends of the colour ramp of encoding=color: [0, 1] for confidence and traversability, the
  // request's range for heights (and slope, roughness, step) when it gives one, else the
  // window's known heights ([0, 1] for the other layers).
  static std::pair<double, double> colorRange(const TerrainView& view, TileLayer layer,
                                              const TileOptions& options);

  // TileJSON 3.0.0 with `url_template` as tiles[0]. The map frame is local and metric, so the
  // WGS84 fields `bounds` and `center` are left out; the window is under `extent_m` (west,
  // south, east, north) and `center_m`, always present.
  std::string tileJson(const TerrainView& view, const std::string& url_template, TileLayer layer,
                       TileEncoding encoding, const TileOptions& options = {}) const;

  // terrarium / mapbox: the 24-bit R·65536 + G·256 + B that encodes height v (clamped).
  static std::uint32_t demRgb(double v, TileEncoding encoding);

  // A width × height image of `values` (row-major, north up) as PNG in `encoding`; pixels with
  // known[k] == 0 unknown; `pixel_m` (ground metres per pixel) for the colour shading.
  std::vector<std::uint8_t> encode(const std::vector<float>& values,
                                   const std::vector<std::uint8_t>& known, int width, int height,
                                   double pixel_m, TileLayer layer, TileEncoding encoding,
                                   const TerrainView& view, const TileOptions& options) const;

 private:
  // A tile's values, known mask and image, kept between tiles (scratch_pool.hpp: a far tile's
  // first ask after the keeper's malloc_trim faulted them in afresh).
  struct Scratch;
  std::vector<std::uint8_t> encodeInto(const std::vector<float>& values,
                                       const std::vector<std::uint8_t>& known, int width,
                                       int height, double pixel_m, TileLayer layer,
                                       TileEncoding encoding, const TerrainView& view,
                                       const TileOptions& options, Scratch& scratch) const;
  ScratchPool<Scratch> scratch_;
  int native_zoom_;
  int min_zoom_;
  double resolution_;
  std::string frame_;
  double default_min_confidence_;
};

}  // namespace terragrid
