#include "terragrid/terrain_analysis.hpp"

#include <algorithm>
#include <cmath>

namespace terragrid {
namespace {

constexpr double kPi = 3.14159265358979323846;

struct Offset {
  int di = 0, dj = 0;
  double dx = 0.0, dy = 0.0;  // metres east and north of the centre
};

// The samples within the radius, in a fixed order (row by row), so that sums and maxima do not
// depend on anything but the heights.
std::vector<Offset> discOffsets(int radius, double radius_samples, double spacing) {
  std::vector<Offset> out;
  const double r2 = radius_samples * radius_samples + 1e-9;
  for (int dj = -radius; dj <= radius; ++dj)
    for (int di = -radius; di <= radius; ++di)
      if (di * di + dj * dj <= r2 || std::abs(di) + std::abs(dj) <= 1)
        out.push_back({di, dj, di * spacing, -dj * spacing});
  return out;
}

// The median of `v` (the mean of the middle two for an even count); v is reordered.
double median(std::vector<double>& v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

// The step through the centre of a line of 2k + 1 samples (index k the centre; `have` marks the
// known ones): the jumps between consecutive known samples, less their median (what a steady
// slope gives every jump), summed over the longest run of same-sign excess that contains a jump
// next to the centre. A sharp curb is one big jump; a curb the terrain grid spreads over a few
// cells is a run of them; a slope of any angle, or noise of either sign, sums to little.
double lineStep(const std::vector<double>& z, const std::vector<std::uint8_t>& have, int k,
                std::vector<double>& jumps, std::vector<int>& at, std::vector<double>& scratch) {
  jumps.clear();
  at.clear();
  int prev = -1;
  for (int i = 0; i <= 2 * k; ++i) {
    if (!have[i]) continue;
    if (prev >= 0) {
      jumps.push_back((z[i] - z[prev]) / (i - prev));  // per sample, so gaps count as slope
      at.push_back(prev == k || i == k);               // a jump next to the centre
    }
    prev = i;
  }
  if (jumps.size() < 2 || !have[k]) return 0.0;
  scratch = jumps;
  const double typical = median(scratch);
  double best = 0.0;
  for (std::size_t c = 0; c < jumps.size(); ++c) {
    if (!at[c]) continue;
    const double e = jumps[c] - typical;
    if (e == 0.0) continue;
    double sum = e;
    for (std::size_t l = c; l-- > 0;) {
      const double f = jumps[l] - typical;
      if ((f > 0.0) != (e > 0.0) || f == 0.0) break;
      sum += f;
    }
    for (std::size_t r = c + 1; r < jumps.size(); ++r) {
      const double f = jumps[r] - typical;
      if ((f > 0.0) != (e > 0.0) || f == 0.0) break;
      sum += f;
    }
    best = std::max(best, std::abs(sum));
  }
  return best;
}

}  // namespace

int samplesWithin(double radius_m, double spacing) {
  if (!(spacing > 0.0)) return 1;
  return std::max(1, static_cast<int>(std::floor(radius_m / spacing + 1e-9)));
}

int analysisMargin(double spacing, const TraversabilityConfig& config) {
  return std::max(samplesWithin(config.radius_m, spacing),
                  samplesWithin(config.step_radius_m, spacing));
}

float traversabilityOf(float slope_deg, float step_m, float roughness_m,
                       const TraversabilityConfig& config) {
  const double f_slope = 1.0 - slope_deg / config.max_slope_deg;
  const double f_step = 1.0 - step_m / config.max_step_m;
  const double f_rough = 1.0 - roughness_m / config.max_roughness_m;
  const double worst = std::min({f_slope, f_step, f_rough});
  return static_cast<float>(std::clamp(worst, 0.0, 1.0));
}

TerrainAnalysis analyseTerrain(const HeightRaster& heights, const TraversabilityConfig& config,
                               int margin) {
  const RasterGrid& in = heights.grid;
  TerrainAnalysis out;
  out.grid = in.grown(-margin);
  out.grid.columns = std::max(0, out.grid.columns);
  out.grid.rows = std::max(0, out.grid.rows);
  const std::size_t n = out.grid.size();
  out.slope_deg.assign(n, 0.f);
  out.roughness_m.assign(n, 0.f);
  out.step_m.assign(n, 0.f);
  out.traversability.assign(n, 0.f);
  out.known.assign(n, 0);
  if (n == 0 || heights.height.size() != in.size() || heights.known.size() != in.size()) return out;

  const double spacing = in.spacing;
  const int radius = samplesWithin(config.radius_m, spacing);
  const int step_k = samplesWithin(config.step_radius_m, spacing);
  const std::vector<Offset> disc = discOffsets(radius, config.radius_m / spacing, spacing);
  std::vector<double> line(2 * step_k + 1), jumps, scratch;
  std::vector<std::uint8_t> line_have(2 * step_k + 1);
  std::vector<int> at;
  // The row or the column through (ci, cj), ±step_k samples, into line / line_have.
  auto gather = [&](int ci, int cj, bool along_x) {
    for (int t = -step_k; t <= step_k; ++t) {
      const int ii = along_x ? ci + t : ci, jj = along_x ? cj : cj + t;
      const bool inside = ii >= 0 && jj >= 0 && ii < in.columns && jj < in.rows;
      const std::size_t idx = inside ? in.index(ii, jj) : 0;
      line_have[t + step_k] = inside && heights.known[idx];
      line[t + step_k] = line_have[t + step_k] ? heights.height[idx] : 0.0;
    }
  };
  const std::size_t min_known = std::max<std::size_t>(4, (disc.size() + 1) / 2);
  std::vector<double> z(disc.size());
  std::vector<std::uint8_t> have(disc.size());

  for (int j = 0; j < out.grid.rows; ++j) {
    for (int i = 0; i < out.grid.columns; ++i) {
      const int ci = i + margin, cj = j + margin;
      if (!heights.known[in.index(ci, cj)]) continue;
      // Sums of the plane fit around the centre (offsets in metres keep them well conditioned).
      double s1 = 0, sx = 0, sy = 0, sxx = 0, sxy = 0, syy = 0, sz = 0, sxz = 0, syz = 0;
      std::size_t count = 0;
      for (std::size_t k = 0; k < disc.size(); ++k) {
        const int ii = ci + disc[k].di, jj = cj + disc[k].dj;
        have[k] = 0;
        if (ii < 0 || jj < 0 || ii >= in.columns || jj >= in.rows) continue;
        const std::size_t idx = in.index(ii, jj);
        if (!heights.known[idx]) continue;
        have[k] = 1;
        z[k] = heights.height[idx];
        const double x = disc[k].dx, y = disc[k].dy, h = z[k];
        s1 += 1, sx += x, sy += y, sxx += x * x, sxy += x * y, syy += y * y;
        sz += h, sxz += x * h, syz += y * h;
        ++count;
      }
      if (count < min_known) continue;
      // Normal equations [s1 sx sy; sx sxx sxy; sy sxy syy] (a b c)ᵀ = (sz sxz syz)ᵀ, Cramer.
      const double det =
          s1 * (sxx * syy - sxy * sxy) - sx * (sx * syy - sxy * sy) + sy * (sx * sxy - sxx * sy);
      if (!(std::abs(det) > 1e-12 * std::max(1.0, s1 * sxx * syy))) continue;  // collinear
      const double a = (sz * (sxx * syy - sxy * sxy) - sx * (sxz * syy - sxy * syz) +
                        sy * (sxz * sxy - sxx * syz)) /
                       det;
      const double b =
          (s1 * (sxz * syy - syz * sxy) - sz * (sx * syy - sxy * sy) + sy * (sx * syz - sxz * sy)) /
          det;
      const double c =
          (s1 * (sxx * syz - sxy * sxz) - sx * (sx * syz - sxz * sy) + sz * (sx * sxy - sxx * sy)) /
          det;
      double sum_r2 = 0.0;
      for (std::size_t k = 0; k < disc.size(); ++k) {
        if (!have[k]) continue;
        const double r = z[k] - (a + b * disc[k].dx + c * disc[k].dy);
        sum_r2 += r * r;
      }
      gather(ci, cj, true);
      double step = lineStep(line, line_have, step_k, jumps, at, scratch);
      gather(ci, cj, false);
      step = std::max(step, lineStep(line, line_have, step_k, jumps, at, scratch));
      const std::size_t o = out.grid.index(i, j);
      out.slope_deg[o] = static_cast<float>(std::atan(std::sqrt(b * b + c * c)) * 180.0 / kPi);
      out.roughness_m[o] = static_cast<float>(std::sqrt(sum_r2 / static_cast<double>(count)));
      out.step_m[o] = static_cast<float>(step);
      out.traversability[o] =
          traversabilityOf(out.slope_deg[o], out.step_m[o], out.roughness_m[o], config);
      out.known[o] = 1;
    }
  }
  return out;
}

}  // namespace terragrid
