#pragma once
// TileRenderer: the terrain window as PNG images (ARCHITECTURE "HTTP API v1", tiles).
//
// Geometry: 256 × 256 px tiles; at zoom z a pixel is resolution · 2^(native_zoom − z) metres and
// tile (x, y) covers map x ∈ [x·T, (x+1)·T) and map y ∈ (−(y+1)·T, −y·T], T = 256 · pixel. Pixel
// (i, j) (column, row) samples the grid cell under its centre, x = x·T + (i + ½)·pixel,
// y = −y·T − (j + ½)·pixel (nearest cell, no averaging at coarse zooms).
//
// Values per layer: height (terrain z, m), confidence ([0, 1]), obstacles (obstacle points in
// the cell in the last scan). A cell is known when it has been observed (a point fell into it
// since it entered the window) and its confidence is at least kMinConfidence; unknown cells and
// everything outside the window are transparent (alpha 0).
//
// Encodings (RGBA PNG, alpha 255 where known):
// - terrarium: v + 32768 = R·256 + G + B/256 (step 1/256);
// - mapbox:    v = −10000 + (R·65536 + G·256 + B) · 0.1 (step 0.1);
// - gray16:    16-bit RGBA, R = G = B = round((v − offset) / scale), alpha 0 or 65535;
// - color:     8-bit shaded colour ramp for people (not for decoding).
#include <cstdint>
#include <string>
#include <vector>

#include "terragrid/config.hpp"
#include "terragrid/sliding_grid.hpp"

namespace terragrid {

// A consistent copy of the terrain for readers: the grid's layers in logical order, r·N + c
// (`grid.observed` may be empty: then only confidence decides).
struct TerrainView {
  GridSnapshot grid;
};

enum class TileLayer { kHeight, kConfidence, kObstacles };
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
  static constexpr float kMinConfidence = 1e-4f;
  // gray16 for heights: 1 cm steps around 0 (−327.68 m … +327.67 m).
  static constexpr double kHeightScale = 0.01;
  static constexpr double kHeightOffset = -327.68;

  TileRenderer(const TilesConfig& tiles, double resolution_m);

  int nativeZoom() const { return native_zoom_; }
  int minZoom() const { return min_zoom_; }
  double pixelSize(int z) const;  // metres per pixel at zoom z
  double tileSpan(int z) const;   // metres per tile side at zoom z
  bool validZoom(int z) const;    // within [0, native_zoom + 8]

  // gray16 scale and offset of a layer: value = stored · scale + offset.
  static double valueScale(TileLayer layer);
  static double valueOffset(TileLayer layer);

  static TerrainSample sample(const TerrainView& view, double x, double y);

  // One tile as PNG bytes.
  std::vector<std::uint8_t> renderTile(const TerrainView& view, int z, long x, long y,
                                       TileLayer layer, TileEncoding encoding) const;
  // The whole window, one pixel per cell, north up: pixel (i, j) is the cell whose centre is
  // at x = west + (i + ½)·res, y = north − (j + ½)·res (see windowWest/North).
  std::vector<std::uint8_t> renderHeightmap(const TerrainView& view, TileLayer layer,
                                            TileEncoding encoding) const;
  static double windowWest(const GridSnapshot& grid);
  static double windowNorth(const GridSnapshot& grid);

  // TileJSON 3.0 (plus metres_per_pixel, frame, gray16) with `url_template` as tiles[0].
  std::string tileJson(const TerrainView& view, const std::string& url_template, TileLayer layer,
                       TileEncoding encoding) const;

 private:
  std::vector<std::uint8_t> encode(const std::vector<float>& values,
                                   const std::vector<std::uint8_t>& known, int width, int height,
                                   double pixel_m, TileLayer layer, TileEncoding encoding,
                                   const TerrainView& view) const;

  int native_zoom_;
  int min_zoom_;
  double resolution_;
  std::string frame_;
};

}  // namespace terragrid
