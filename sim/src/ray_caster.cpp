#include "terragrid/sim/ray_caster.hpp"

#include <algorithm>
#include <bit>
#include <cmath>
#include <limits>
#include <numbers>

#include "terragrid/sim/random_stream.hpp"

namespace terragrid::sim {

namespace {

constexpr double kBlock = 8.0;             // m, coarse bounds
constexpr double kCell = 1.0;              // m, fine bounds
constexpr int kCellsPerBlock = 8;          // kBlock / kCell
constexpr double kMinStep = 0.05;          // m, smallest march step inside a cell
constexpr double kMaxSecantStep = 1.0;     // m
constexpr double kNudge = 1e-6;            // m, to step over a cell boundary
constexpr double kRefineTolerance = 5e-4;  // m, bracket width (the estimate inside is far better)
// Vertical gap accepted as a hit: 0.05 mm, i.e. under 3 mm along even a ray grazing at 1°.
constexpr double kGapTolerance = 5e-5;

// Distance along d from p to the exit of the axis-aligned cell [lo, lo + size]², with inv the
// componentwise inverse of d (infinite components never chosen).
double cellExit(const Eigen::Vector2d& p, const Eigen::Vector2d& d, const Eigen::Vector2d& inv,
                const Eigen::Vector2d& lo, double size) {
  const double tx = d.x() > 0.0   ? (lo.x() + size - p.x()) * inv.x()
                    : d.x() < 0.0 ? (lo.x() - p.x()) * inv.x()
                                  : std::numeric_limits<double>::infinity();
  const double ty = d.y() > 0.0   ? (lo.y() + size - p.y()) * inv.y()
                    : d.y() < 0.0 ? (lo.y() - p.y()) * inv.y()
                                  : std::numeric_limits<double>::infinity();
  return std::max(std::min(tx, ty), 0.0);
}

}  // namespace

double reflectivity(std::uint16_t c) {
  switch (c) {
    case 40:
      return 0.18;  // asphalt
    case 44:
      return 0.2;
    case 48:
      return 0.3;  // concrete
    case 49:
      return 0.28;
    case 72:
      return 0.26;  // soil, grass
    case 70:
      return 0.42;  // leaves
    case 71:
      return 0.3;
    case 10:
      return 0.55;  // paint, glass, metal
    case 50:
      return 0.33;
    case 51:
      return 0.3;
    case 52:
      return 0.32;
    case 80:
      return 0.4;
    case 81:
      return 0.9;  // retro-reflective sign
    default:
      return 0.3;
  }
}

RayCaster::RayCaster(const Scene& scene) : scene_(scene) {
  origin_ = scene.bounds_min;
  const Eigen::Vector2d extent = scene.bounds_max - scene.bounds_min;
  blocks_x_ = std::max(1, static_cast<int>(std::ceil(extent.x() / kBlock)));
  blocks_y_ = std::max(1, static_cast<int>(std::ceil(extent.y() / kBlock)));
  blocks_.assign(static_cast<std::size_t>(blocks_x_) * blocks_y_, Block{});
  for (std::size_t i = 0; i < scene.primitives.size(); ++i)
    all_primitives_.push_back({0.f, static_cast<int>(i)});  // no cone: every one is tested
}

const RayCaster::Block& RayCaster::block(int bi, int bj) {
  Block& b = blocks_[static_cast<std::size_t>(bj) * blocks_x_ + bi];
  if (!b.done) {
    // Bounds from 0.5 m samples, widened by the largest neighbour difference (which covers what
    // lies between samples on smooth ground; steps like curbs are sampled on both sides).
    const Eigen::Vector2d lo = origin_ + kBlock * Eigen::Vector2d(bi, bj);
    const bool base_only = scene_.terrain.baseOnly(lo, lo + Eigen::Vector2d::Constant(kBlock));
    constexpr int n = 17;
    double h[n][n];
    double mn = 1e300, mx = -1e300, diff = 0.0;
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i) {
        h[j][i] = terrainHeight(lo.x() + 0.5 * i, lo.y() + 0.5 * j, base_only);
        mn = std::min(mn, h[j][i]);
        mx = std::max(mx, h[j][i]);
        if (i > 0) diff = std::max(diff, std::abs(h[j][i] - h[j][i - 1]));
        if (j > 0) diff = std::max(diff, std::abs(h[j][i] - h[j - 1][i]));
      }
    evaluations_ += n * n;
    b.min = static_cast<float>(mn - diff - 0.05);
    b.max = static_cast<float>(mx + diff + 0.05);
    // The slab: mean gradient from the opposite edges, height at the corner through the mean.
    double gx = 0.0, gy = 0.0, mean = 0.0;
    for (int k = 0; k < n; ++k) {
      gx += h[k][n - 1] - h[k][0];
      gy += h[n - 1][k] - h[0][k];
    }
    gx /= n * kBlock, gy /= n * kBlock;
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i) mean += h[j][i] - 0.5 * (gx * i + gy * j);
    b.plane_gx = gx, b.plane_gy = gy, b.plane_z = mean / (n * n);
    double above = 0.0;
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i)
        above = std::max(above, h[j][i] - (b.plane_z + 0.5 * (gx * i + gy * j)));
    b.above = static_cast<float>(above + diff + 0.05);
    b.done = true;
  }
  return b;
}

// The marching loop's lookup: inlined there, the filling out of line.
[[gnu::always_inline]] inline const RayCaster::CellBounds* RayCaster::sampledCell(int ai,
                                                                                  int aj) const {
  // Cell indices are non-negative: shifts and masks are the divisions and remainders.
  static_assert(kCellsPerBlock == 8);
  const Block& b = blocks_[static_cast<std::size_t>(aj >> 3) * blocks_x_ + (ai >> 3)];
  if (b.cells < 0) return nullptr;
  const CellBounds& c =
      cells_[static_cast<std::size_t>(b.cells) + (aj & 7) * kCellsPerBlock + (ai & 7)];
  return c.max < c.min ? nullptr : &c;
}

[[gnu::always_inline]] inline const RayCaster::CellBounds& RayCaster::cell(int ai, int aj) {
  const CellBounds* c = sampledCell(ai, aj);
  return c ? *c : fillCell(ai, aj);
}

const RayCaster::CellBounds& RayCaster::fillCell(int ai, int aj) {
  const int bi = ai / kCellsPerBlock, bj = aj / kCellsPerBlock;
  Block& b = blocks_[static_cast<std::size_t>(bj) * blocks_x_ + bi];
  if (b.cells < 0) {
    constexpr std::size_t kSlot = kCellsPerBlock * kCellsPerBlock;
    if (!free_slots_.empty()) {
      b.cells = free_slots_.back();
      free_slots_.pop_back();
      std::fill_n(cells_.begin() + b.cells, kSlot, CellBounds{0.f, -1.f, 0.f});
    } else {
      b.cells = static_cast<int>(cells_.size());
      cells_.resize(cells_.size() + kSlot, CellBounds{0.f, -1.f, 0.f});
    }
    cached_blocks_.push_back(bj * blocks_x_ + bi);
  }
  CellBounds& c = cells_[static_cast<std::size_t>(b.cells) +
                         (aj % kCellsPerBlock) * kCellsPerBlock + (ai % kCellsPerBlock)];
  if (c.max < c.min) {
    const Eigen::Vector2d lo = origin_ + kCell * Eigen::Vector2d(ai, aj);
    // With a margin: the march evaluates points a nudge outside the cell too.
    const Eigen::Vector2d margin = Eigen::Vector2d::Constant(0.01);
    c.base_only =
        scene_.terrain.baseOnly(lo - margin, lo + Eigen::Vector2d::Constant(kCell) + margin);
    constexpr int n = 6;  // 0.2 m samples
    constexpr double spacing = kCell / (n - 1);
    double mn = 1e300, mx = -1e300, diff = 0.0;
    double gx_lo = 1e300, gx_hi = -1e300, gy_lo = 1e300, gy_hi = -1e300;
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i) {
        const double h = terrainHeight(lo.x() + spacing * i, lo.y() + spacing * j, c.base_only);
        c.h[j * n + i] = static_cast<float>(h);
        mn = std::min(mn, h);
        mx = std::max(mx, h);
        if (i > 0) {
          const double g = (h - c.h[j * n + i - 1]) / spacing;
          gx_lo = std::min(gx_lo, g), gx_hi = std::max(gx_hi, g);
          diff = std::max(diff, std::abs(h - c.h[j * n + i - 1]));
        }
        if (j > 0) {
          const double g = (h - c.h[(j - 1) * n + i]) / spacing;
          gy_lo = std::min(gy_lo, g), gy_hi = std::max(gy_hi, g);
          diff = std::max(diff, std::abs(h - c.h[(j - 1) * n + i]));
        }
      }
    // float storage rounds the lattice: widen by a hair.
    c.gx_lo = static_cast<float>(gx_lo - 1e-5), c.gx_hi = static_cast<float>(gx_hi + 1e-5);
    c.gy_lo = static_cast<float>(gy_lo - 1e-5), c.gy_hi = static_cast<float>(gy_hi + 1e-5);
    // How far the interpolant strays from the truth: at the centre of every lattice square
    // (where bilinear = the corners' mean), with a safety factor, plus the float storage.
    double dev = 0.0;
    for (int j = 0; j + 1 < n; ++j)
      for (int i = 0; i + 1 < n; ++i) {
        const double mid =
            terrainHeight(lo.x() + spacing * (i + 0.5), lo.y() + spacing * (j + 0.5), c.base_only);
        const double bil = 0.25 * (c.h[j * n + i] + c.h[j * n + i + 1] + c.h[(j + 1) * n + i] +
                                   c.h[(j + 1) * n + i + 1]);
        dev = std::max(dev, std::abs(mid - bil));
      }
    evaluations_ += n * n + (n - 1) * (n - 1);
    c.eps = static_cast<float>(2.0 * dev + 1e-3 + 1e-6 * std::abs(mx));
    // Height bounds: the interpolant's extremes are lattice points, and the ground is within
    // eps of the interpolant (what the lattice march relies on too); plus the float rounding.
    c.min = static_cast<float>(mn - c.eps - 1e-6 * std::abs(mn) - 1e-5);
    c.max = static_cast<float>(mx + c.eps + 1e-6 * std::abs(mx) + 1e-5);
    // Slope bound for safe steps: steepest sampled rise per metre, with a safety factor.
    c.slope = static_cast<float>(1.25 * diff / spacing + 0.01);
    // The interpolant's gradient is a mix of lattice differences: |grad| <= sqrt(2) · diff /
    // spacing.
    c.lattice_slope = static_cast<float>(1.415 * diff / spacing + 1e-6);
    // The slab: least-squares plane of the lattice (regular grid: the gradients are
    // independent), rounded as stored; then the lattice's largest rise above it and the same
    // margins as for max.
    constexpr double mean_i = 0.5 * (n - 1);
    double sx = 0.0, sy = 0.0, sxx = 0.0, mean = 0.0;
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i) {
        const double hij = c.h[j * n + i];
        sx += (i - mean_i) * hij, sy += (j - mean_i) * hij;
        sxx += (i - mean_i) * (i - mean_i);
        mean += hij;
      }
    mean /= n * n;
    c.plane_gx = static_cast<float>(sx / (sxx * spacing));
    c.plane_gy = static_cast<float>(sy / (sxx * spacing));
    c.plane_z = mean - (double(c.plane_gx) + double(c.plane_gy)) * mean_i * spacing;
    auto over = [&](int i, int j) {
      return double(c.h[j * n + i]) -
             (c.plane_z + c.plane_gx * (spacing * i) + c.plane_gy * (spacing * j));
    };
    double rise = -1e300;
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i) rise = std::max(rise, over(i, j));
    c.above = static_cast<float>(rise + double(c.eps) + 1e-6 * std::abs(mx) + 1e-5);
  }
  return c;
}

[[gnu::always_inline]] inline double RayCaster::CellBounds::bilinear(double x, double y) const {
  constexpr int n = 6;
  constexpr double kRound = 6755399441055744.0;  // 1.5 · 2^52: v + kRound holds round(v)
  x = std::clamp(x, 0.0, n - 1.0), y = std::clamp(y, 0.0, n - 1.0);
  // The square: x − ½ rounded is floor(x) (or x − 1 on a lattice line, where both squares
  // agree), without a round trip through an integer register on the way to fx; the index is
  // in the low bits of the rounded value.
  const double rx = (x - 0.5) + kRound, ry = (y - 0.5) + kRound;
  const double fx = x - (rx - kRound), fy = y - (ry - kRound);
  const int i = static_cast<int>(std::bit_cast<std::uint64_t>(rx) & 0xFF);
  const int j = static_cast<int>(std::bit_cast<std::uint64_t>(ry) & 0xFF);
  const float* r0 = &h[j * n + i];
  const float* r1 = r0 + n;
  return (1.0 - fy) * ((1.0 - fx) * r0[0] + fx * r0[1]) + fy * ((1.0 - fx) * r1[0] + fx * r1[1]);
}

std::uint16_t RayCaster::terrainLabel(const Eigen::Vector3d& p) {
  // The cell the point lies in, if it was sampled, may say that the base alone is there.
  const double u = (p.x() - origin_.x()) * (1.0 / kCell), v = (p.y() - origin_.y()) * (1.0 / kCell);
  if (u >= 0.0 && v >= 0.0 && u < blocks_x_ * kCellsPerBlock && v < blocks_y_ * kCellsPerBlock) {
    const CellBounds* c = sampledCell(static_cast<int>(u), static_cast<int>(v));
    if (c && c->base_only) return scene_.terrain.base_label;
  }
  return scene_.terrain.label(p.x(), p.y(), &cursor_);
}

double RayCaster::gap(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t,
                      bool base_only) {
  ++evaluations_;
  const Eigen::Vector3d p = o + t * d;
  return p.z() - terrainHeight(p.x(), p.y(), base_only);
}

// Illinois false position on [a, b] with gap(a) > 0 >= gap(b).
double RayCaster::refine(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double a, double fa,
                         double b, double fb, double& clear, bool fa_exact, bool base_only) {
  int side = 0;
  for (int it = 0; it < 60 && b - a > kRefineTolerance; ++it) {
    double m = (a * fb - b * fa) / (fb - fa);
    // Keep the new point well inside, so the bracket always shrinks.
    const double w = b - a;
    m = std::clamp(m, a + 1e-3 * w, b - 1e-3 * w);
    const double fm = gap(o, d, m, base_only);
    if (fm > 0.0) {
      a = m, fa = fm, fa_exact = true;
      if (side == +1) fb *= 0.5;
      side = +1;
    } else {
      b = m, fb = fm;
      if (side == -1) fa *= 0.5;
      side = -1;
    }
    if (std::abs(fm) < kGapTolerance) {
      clear = a;
      return m;
    }
  }
  clear = a;
  if (!fa_exact) {
    fa = gap(o, d, a, base_only);  // the final interpolation needs the true gap at a
    // The estimate said above, the truth is not (the lattice's error bound was too tight here,
    // e.g. on a curb face between its samples): the crossing lies before a.
    if (fa <= 0.0) return -1.0;
  }
  return (a * fb - b * fa) / (fb - fa);
}

bool RayCaster::castTerrain(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t_max,
                            double& t_hit) {
  double clear = 0.0;
  return marchTerrain(o, d, 0.0, t_max, t_hit, clear);
}

bool RayCaster::marchTerrain(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t_start,
                             double t_max, double& t_hit, double& t_clear) {
  t_clear = t_start;
  const Eigen::Vector2d oxy(o.x(), o.y());
  const Eigen::Vector2d dxy(d.x(), d.y());
  const double horizontal = dxy.norm();
  const Eigen::Vector2d inv(dxy.x() != 0.0 ? 1.0 / dxy.x() : 0.0,
                            dxy.y() != 0.0 ? 1.0 / dxy.y() : 0.0);
  if (horizontal < 1e-9) {
    const double f0 = gap(o, d, 0.0);
    if (f0 <= 0.0 || d.z() >= 0.0) return false;
    t_hit = f0 / -d.z();  // straight down: exact
    return t_hit <= t_max;
  }
  double t = t_start;
  double last_above = t_start;          // the ray is known to be above the ground here
  double t_eval = -1.0, f_eval = 0.0;   // the last sample (end of the last marched cell)
  double t_prev = -1.0, f_prev = 0.0;   // the sample before it, for the secant
  double t_pred = -1.0, lb_pred = 0.0;  // the lattice's predicted crossing, see below
  // The ground is crossed before t_below (under it), somewhere after the last point known
  // above, when bounds were too tight: search that interval, from the sensor if need be.
  auto searchBack = [&](double t_below, double fb) {
    double fa = gap(o, d, last_above);
    if (fa <= 0.0) last_above = 0.0, fa = gap(o, d, 0.0);
    if (fa <= 0.0) return false;  // the origin is under the ground: no meaningful hit
    t_hit = refine(o, d, last_above, fa, t_below, fb, t_clear);
    return t_hit <= t_max;
  };
  while (t < t_max) {
    const Eigen::Vector2d p = oxy + t * dxy;
    const double bu = (p.x() - origin_.x()) * (1.0 / kBlock),
                 bv = (p.y() - origin_.y()) * (1.0 / kBlock);
    // Left the world (a rectangle: the ray does not come back), nothing on the rest of it.
    if (!(bu >= 0.0 && bv >= 0.0)) return t_clear = t_max, false;
    const int bi = static_cast<int>(bu), bj = static_cast<int>(bv);  // truncation is floor here
    if (bi >= blocks_x_ || bj >= blocks_y_) return t_clear = t_max, false;
    const double tb1 = std::min(
        t + cellExit(p, dxy, inv, origin_ + kBlock * Eigen::Vector2d(bi, bj), kBlock), t_max);
    const Block& b = block(bi, bj);
    // Above the slab: the ray's height over the plane is linear in t, so its ends decide.
    const Eigen::Vector2d corner = origin_ + kBlock * Eigen::Vector2d(bi, bj);
    auto over = [&](double tt) {
      const Eigen::Vector3d pp = o + tt * d;
      return pp.z() -
             (b.plane_z + b.plane_gx * (pp.x() - corner.x()) + b.plane_gy * (pp.y() - corner.y()));
    };
    // Both margins (over the slab, over the block's top) are linear in t: the ray is above the
    // ground wherever either is positive. Skip to where it first can touch the ground, and
    // stop looking where it has risen clear of it again.
    const double s0 = over(t) - b.above, s1 = over(tb1) - b.above;
    const double m0 = o.z() + t * d.z() - b.max, m1 = o.z() + tb1 * d.z() - b.max;
    if ((s0 > 0.0 && s1 > 0.0) || (m0 > 0.0 && m1 > 0.0)) {
      last_above = tb1;
      t = tb1 + kNudge;
      continue;
    }
    auto zero = [&](double a0, double a1) { return t + a0 / (a0 - a1) * (tb1 - t); };
    double t_in = t, t_out = tb1;  // the part of the block where a hit is possible
    if (s0 > 0.0) t_in = std::max(t_in, zero(s0, s1));
    if (m0 > 0.0) t_in = std::max(t_in, zero(m0, m1));
    if (s1 > 0.0) t_out = std::min(t_out, zero(s0, s1));
    if (m1 > 0.0) t_out = std::min(t_out, zero(m0, m1));
    if (t_in > t) last_above = t_in, t = t_in;
    const double block_end = tb1;
    const double tb_search = std::min(tb1, t_out + kNudge);
    while (t < tb_search) {
      const Eigen::Vector2d q = oxy + t * dxy;
      // Non-negative inside the world, so truncation is floor; clamped into this block.
      const int ai =
          std::clamp(static_cast<int>(std::max(0.0, (q.x() - origin_.x()) * (1.0 / kCell))),
                     bi * kCellsPerBlock, bi * kCellsPerBlock + kCellsPerBlock - 1);
      const int aj =
          std::clamp(static_cast<int>(std::max(0.0, (q.y() - origin_.y()) * (1.0 / kCell))),
                     bj * kCellsPerBlock, bj * kCellsPerBlock + kCellsPerBlock - 1);
      const double ta1 = std::min(
          t + cellExit(q, dxy, inv, origin_ + kCell * Eigen::Vector2d(ai, aj), kCell), tb1);
      const CellBounds& c = cell(ai, aj);
      const Eigen::Vector2d clo = origin_ + kCell * Eigen::Vector2d(ai, aj);
      // The ray's height over the cell's slab top is linear in t: its ends decide.
      auto overSlab = [&](double tt) {
        const Eigen::Vector3d pp = o + tt * d;
        return pp.z() - (c.plane_z + c.plane_gx * (pp.x() - clo.x()) +
                         c.plane_gy * (pp.y() - clo.y()) + c.above);
      };
      const double s0 = overSlab(t), s1 = overSlab(ta1);
      if ((s0 > 0.0 && s1 > 0.0) || std::min(o.z() + t * d.z(), o.z() + ta1 * d.z()) > c.max) {
        last_above = ta1;
        t = ta1 + kNudge;
        continue;
      }
      if (s0 > 0.0) last_above = t = t + s0 / (s0 - s1) * (ta1 - t);  // enters the slab here
      // The ray may cross the ground in this cell. First march on the lattice interpolant,
      // with safe steps on its lower bound (interpolant − eps <= true gap), until the ray comes
      // within eps of the ground; only from there on is the exact height evaluated.
      {
        // The ray in lattice units from the cell corner, linear in t.
        constexpr double inv_spacing = 5.0 / kCell;
        const double lx = (o.x() - clo.x()) * inv_spacing, ly = (o.y() - clo.y()) * inv_spacing;
        const double ldx = d.x() * inv_spacing, ldy = d.y() * inv_spacing;
        auto lower = [&](double tt) {
          return o.z() + tt * d.z() - c.bilinear(lx + tt * ldx, ly + tt * ldy) - c.eps;
        };
        // Fastest the interpolant's gap can shrink along this ray: the largest ∂h along it.
        const double rise = (dxy.x() > 0.0 ? c.gx_hi : c.gx_lo) * dxy.x() +
                            (dxy.y() > 0.0 ? c.gy_hi : c.gy_lo) * dxy.y();
        const double closing_l = rise - d.z();
        const double inv_closing_l = closing_l > 1e-9 ? 1.0 / closing_l : 0.0;
        double lb = lower(t);
        bool reached = lb <= 0.0;
        while (!reached && t < ta1) {
          const double step = closing_l > 1e-9 ? std::max(lb * inv_closing_l, kMinStep) : ta1 - t;
          const double t2 = std::min(t + step, ta1);
          const double lb2 = lower(t2);
          if (lb2 <= 0.0) {
            reached = true;
            // Where the interpolant itself (lb + eps) crosses, linearly between t and t2: the
            // true crossing is usually within a millimetre or two of it.
            t_pred = std::min(t + (lb + c.eps) / (lb - lb2) * (t2 - t), ta1);
            lb_pred = lb;
            break;
          }
          t = t2, lb = lb2;
        }
        if (!reached) {  // above the ground through the whole cell
          last_above = ta1;
          t = ta1 + kNudge;
          continue;
        }
      }
      // Gap rates: going forward it shrinks at most `closing` per metre and grows at most
      // `opening` per metre (so, seen backwards from a sample, it stays positive for f/opening).
      // For the true ground: the lattice's directional slope range, widened (the truth bends
      // between lattice points) by a quarter of the slope bound and 1 %.
      const double widen = 0.25 * c.slope * horizontal + 0.01;
      const double rise_hi = (dxy.x() > 0.0 ? c.gx_hi : c.gx_lo) * dxy.x() +
                             (dxy.y() > 0.0 ? c.gy_hi : c.gy_lo) * dxy.y() + widen;
      const double rise_lo = (dxy.x() > 0.0 ? c.gx_lo : c.gx_hi) * dxy.x() +
                             (dxy.y() > 0.0 ? c.gy_lo : c.gy_hi) * dxy.y() - widen;
      const double closing = std::min(rise_hi, c.slope * horizontal) - d.z();
      const double opening = std::min(-rise_lo, c.slope * horizontal) + d.z();
      const double inv_closing = closing > 1e-9 ? 1.0 / closing : 0.0;
      // Within eps of the ground: march the exact height with safe steps. The last sample of
      // the previous cell is this cell's first (they are a nudge apart).
      double ft;
      bool ft_known = false, ft_exact = true;
      // A sample known above the ground ahead of t, not yet known to be reachable without a
      // crest in between: the march jumps to it as soon as the safe intervals cover the rest.
      double t_ahead = -1.0, f_ahead = 0.0;
      if (t_eval >= 0.0 && t - t_eval <= 2.0 * kNudge) {
        ft = f_eval;
        ft_known = true;
      }
      if (!ft_known && t_pred > t) {
        // The first exact sample at the interpolant's crossing; at t the gap is known to be at
        // least lb_pred (> 0) and about lb_pred + eps.
        const double fp = gap(o, d, t_pred, c.base_only);
        if (fp <= 0.0) {
          if (fp > -kGapTolerance) {  // on the ground already (as refine would accept it)
            t_hit = t_pred, t_clear = t;
          } else {
            t_hit = refine(o, d, t, lb_pred + c.eps, t_pred, fp, t_clear, false, c.base_only);
            if (t_hit < 0.0) return searchBack(t_clear, gap(o, d, t_clear, c.base_only));
          }
          return t_hit <= t_max;
        }
        // Landed above: go on from there if no crest can hide in between (as below).
        if (closing <= 1e-9 || opening <= 0.0 || lb_pred / closing + fp / opening >= t_pred - t) {
          t_prev = t, f_prev = lb_pred + c.eps;
          t = t_pred, ft = fp;
        } else {  // march on from t, where lb_pred is a lower bound of the gap
          ft = lb_pred, ft_exact = false;
          t_prev = -1.0;
          t_ahead = t_pred, f_ahead = fp;
        }
        ft_known = true;
      }
      t_pred = -1.0;
      if (!ft_known) {
        ft = gap(o, d, t, c.base_only);
        t_prev = -1.0;
      }
      if (ft <= 0.0) return searchBack(t, ft);
      while (t < ta1) {
        if (t_ahead > t &&
            (opening <= 0.0 || ft * inv_closing + f_ahead / opening >= t_ahead - t)) {
          t_prev = ft_exact ? t : -1.0, f_prev = ft;
          t = t_ahead, ft = f_ahead, ft_exact = true;
          t_ahead = -1.0;
          continue;
        }
        // A safe step: the gap cannot close within it (at least kMinStep, so a crest can be
        // skimmed by well under a millimetre at most).
        const double safe = closing > 1e-9 ? std::max(ft * inv_closing, kMinStep) : ta1 - t;
        double step = safe;
        // Once the gap is seen shrinking, try a step just past the secant's predicted crossing
        // (over-relaxed sphere tracing): on smooth ground the next sample is below and the
        // refinement needs one or two evaluations.
        const bool secant = t_prev >= 0.0 && f_prev > ft && t > t_prev;
        if (secant)
          step = std::max(
              safe, std::min(1.05 * ft * (t - t_prev) / (f_prev - ft) + 0.02, kMaxSecantStep));
        double t2 = std::min(t + step, ta1);
        double f2 = gap(o, d, t2, c.base_only);
        if (f2 > 0.0 && t2 - t > safe) {
          // Landed above: accept only if the safe intervals of both samples cover the step
          // (no crest can hide between them); else fall back to the safe step.
          const bool covered = opening <= 0.0 || ft / closing + f2 / opening >= t2 - t;
          if (!covered) {
            t_ahead = t2, f_ahead = f2;
            t2 = std::min(t + safe, ta1);
            f2 = gap(o, d, t2, c.base_only);
          }
        }
        if (f2 <= 0.0) {
          t_hit = refine(o, d, t, ft, t2, f2, t_clear, ft_exact, c.base_only);
          if (t_hit < 0.0) return searchBack(t_clear, gap(o, d, t_clear, c.base_only));
          return t_hit <= t_max;
        }
        t_prev = ft_exact ? t : -1.0, f_prev = ft;
        t = t2, ft = f2, ft_exact = true;
      }
      t_eval = ft_exact ? t : -1.0, f_eval = ft;
      last_above = t;
      t += kNudge;
    }
    if (t < block_end) {  // risen clear of the ground for the rest of the block
      last_above = block_end;
      t = block_end + kNudge;
    }
  }
  t_clear = t_max;
  return false;
}

bool RayCaster::castPrimitives(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                               const Eigen::Vector3d& ds, const std::vector<Candidate>& list,
                               double t_max, RayHit& hit) const {
  bool found = false;
  double best = t_max;
  Eigen::Vector3d normal;
  for (const Candidate& c : list) {
    if (c.near > best) break;  // sorted: nothing farther can be nearer
    if (ds.x() * c.axis_x + ds.y() * c.axis_y + ds.z() * c.axis_z < c.cos_half) continue;
    const int id = c.id;
    double t = 0.0;
    if (scene_.primitives[static_cast<std::size_t>(id)].intersect(o, d, 1e-6, best, t, normal)) {
      best = t;
      found = true;
      hit.range = t;
      hit.normal = normal;
      hit.primitive = id;
      hit.label = scene_.primitives[static_cast<std::size_t>(id)].label;
    }
  }
  return found;
}

bool RayCaster::cast(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double t_max,
                     RayHit& hit) {
  ++rays_;
  bool found = castPrimitives(origin, dir, dir, all_primitives_, t_max, hit);
  double t = 0.0;
  if (castTerrain(origin, dir, found ? hit.range : t_max, t)) {
    const Eigen::Vector3d p = origin + t * dir;
    hit.range = t;
    hit.primitive = -1;
    hit.label = scene_.terrain.label(p.x(), p.y());
    // Normal from central differences (1 cm).
    const double e = 0.01;
    const double hx =
        scene_.terrain.height(p.x() + e, p.y()) - scene_.terrain.height(p.x() - e, p.y());
    const double hy =
        scene_.terrain.height(p.x(), p.y() + e) - scene_.terrain.height(p.x(), p.y() - e);
    hit.normal = Eigen::Vector3d(-hx / (2 * e), -hy / (2 * e), 1.0).normalized();
    found = true;
  }
  return found;
}

void RayCaster::evictCells(const Eigen::Vector2d& centre, double radius) {
  if (cached_blocks_.size() <= kCachedBlocks) return;
  std::size_t kept = 0;
  for (const int id : cached_blocks_) {
    Block& b = blocks_[static_cast<std::size_t>(id)];
    const Eigen::Vector2d mid =
        origin_ + kBlock * Eigen::Vector2d(id % blocks_x_ + 0.5, id / blocks_x_ + 0.5);
    if ((mid - centre).squaredNorm() > radius * radius) {
      free_slots_.push_back(b.cells);
      b.cells = -1;
    } else {
      cached_blocks_[kept++] = id;
    }
  }
  cached_blocks_.resize(kept);
}

void RayCaster::scan(const SensorModel& sensor, const Pose& sensor_pose, std::mt19937_64& rng,
                     SimulatedScan& out) {
  const Eigen::Matrix3d R = sensor_pose.linear();
  const Eigen::Vector3d o = sensor_pose.translation();
  // Cells beyond twice the range (and a block's diagonal) are not needed for this revolution.
  evictCells(o.head<2>(), 2.0 * sensor.max_range_m + 2.0 * kBlock);
  const Pose world_to_sensor = sensor_pose.inverse();
  const int steps = sensor.azimuth_steps;
  const double two_pi = 2.0 * std::numbers::pi;

  // Bin the primitives in range by the azimuth extent of their bounding sphere.
  const int nbins = std::clamp(steps / 4, 16, 1024);
  bins_.resize(static_cast<std::size_t>(nbins));
  for (auto& bin : bins_) bin.clear();
  for (std::size_t i = 0; i < scene_.primitives.size(); ++i) {
    const Primitive& p = scene_.primitives[i];
    const double rho = p.boundingRadius();
    const Eigen::Vector3d c = world_to_sensor * p.centre;
    const double dist = c.norm();
    if (dist - rho > sensor.max_range_m) continue;
    Candidate cand;
    cand.near = static_cast<float>(std::max(0.0, dist - rho));
    cand.id = static_cast<int>(i);
    if (dist > rho) {
      // A ray within the sphere's cone: angle to the axis <= asin(rho / dist). The margin
      // covers the float rounding of the axis and of the bound.
      const Eigen::Vector3d axis = c / dist;
      cand.axis_x = static_cast<float>(axis.x());
      cand.axis_y = static_cast<float>(axis.y());
      cand.axis_z = static_cast<float>(axis.z());
      cand.cos_half = static_cast<float>(std::sqrt(1.0 - (rho / dist) * (rho / dist)) - 1e-5);
    }
    const double rxy = std::hypot(c.x(), c.y());
    if (rxy <= rho) {
      for (auto& bin : bins_) bin.push_back(cand);
      continue;
    }
    const double az = std::atan2(c.y(), c.x());
    const double half = std::asin(rho / rxy);
    const int b0 = static_cast<int>(std::floor((az - half) / two_pi * nbins));
    const int b1 = static_cast<int>(std::floor((az + half) / two_pi * nbins));
    for (int b = b0; b <= b1; ++b)
      bins_[static_cast<std::size_t>(((b % nbins) + nbins) % nbins)].push_back(cand);
  }
  for (auto& bin : bins_) std::sort(bin.begin(), bin.end());

  // Precomputed beam elevations, and the rings from the lowest beam up (see column coherence).
  const int rings = sensor.rings();
  std::vector<double> ce(static_cast<std::size_t>(rings)), se(static_cast<std::size_t>(rings));
  for (int r = 0; r < rings; ++r) {
    const double e = sensor.elevation_deg[static_cast<std::size_t>(r)] * std::numbers::pi / 180.0;
    ce[static_cast<std::size_t>(r)] = std::cos(e);
    se[static_cast<std::size_t>(r)] = std::sin(e);
  }
  std::vector<int> upward(static_cast<std::size_t>(rings));
  for (int r = 0; r < rings; ++r) upward[static_cast<std::size_t>(r)] = r;
  std::stable_sort(upward.begin(), upward.end(), [&](int a, int b) {
    return se[static_cast<std::size_t>(a)] < se[static_cast<std::size_t>(b)];
  });
  const bool coherent = columnCoherent(R, ce);

  out.cloud.points.clear();
  out.cloud.rings.clear();
  out.labels.clear();
  out.cloud.points.reserve(sensor.raysPerScan());
  out.cloud.rings.reserve(sensor.raysPerScan());
  out.labels.reserve(sensor.raysPerScan());
  RandomStream noise(rng());
  const double phase =
      noise.uniform() * two_pi / steps;  // columns do not repeat between revolutions

  column_.resize(static_cast<std::size_t>(rings));
  for (int a = 0; a < steps; ++a) {
    const double az = phase + two_pi * a / steps;
    const double ca = std::cos(az), sa = std::sin(az);
    int bin = static_cast<int>(az / two_pi * nbins);
    bin = std::min(bin, nbins - 1);
    const auto& list = bins_[static_cast<std::size_t>(bin)];
    // Column coherence: the beams of a column lie in one plane through the sensor, spanned by
    // the column's forward axis A and the sensor's up axis B. A beam above another is, at the
    // same distance u along A, displaced from it along B; while B is steeper than the ground
    // is steep (columnCoherent), that point is above the ground whenever the lower one is.
    // So the terrain lies beyond `clear_u` (how far along A the beams cast so far are known
    // to be clear of it) for every higher beam, and each beam, lowest first, marches on from
    // there instead of from the sensor.
    double clear_u = 0.0;
    for (const int r : upward) {
      const std::size_t ri = static_cast<std::size_t>(r);
      const Eigen::Vector3d ds(ce[ri] * ca, ce[ri] * sa, se[ri]);
      const Eigen::Vector3d dw = R * ds;
      ++rays_;
      ColumnHit& ch = column_[ri];
      ch.hit = RayHit{};
      ch.found = castPrimitives(o, dw, ds, list, sensor.max_range_m, ch.hit);
      const double t_lim = ch.found ? ch.hit.range : sensor.max_range_m;
      const double t_start = coherent ? clear_u / ce[ri] : 0.0;
      if (t_start >= t_lim) continue;  // the terrain is beyond this beam's object
      double t = 0.0, t_clear = t_start;
      if (marchTerrain(o, dw, t_start, t_lim, t, t_clear)) {
        const Eigen::Vector3d p = o + t * dw;
        ch.hit.range = t;
        ch.hit.primitive = -1;
        ch.hit.label = terrainLabel(p);
        ch.hit.normal = Eigen::Vector3d::UnitZ();  // intensity only needs the incidence roughly
        ch.found = true;
      }
      clear_u = std::max(clear_u, t_clear * ce[ri]);
    }
    // Noise, dropouts and intensities ring by ring (the random draws in ring order).
    for (int r = 0; r < rings; ++r) {
      const std::size_t ri = static_cast<std::size_t>(r);
      const ColumnHit& ch = column_[ri];
      const RayHit& hit = ch.hit;
      if (!ch.found || hit.range < sensor.min_range_m || hit.range > sensor.max_range_m) continue;
      if (sensor.dropout > 0.0 && noise.uniform() < sensor.dropout) continue;
      const Eigen::Vector3d ds(ce[ri] * ca, ce[ri] * sa, se[ri]);
      const Eigen::Vector3d dw = R * ds;
      const double range = std::max(0.0, hit.range + sensor.range_noise_m * noise.gaussian());
      const double incidence = std::abs(hit.normal.dot(dw));
      double intensity = reflectivity(hit.label) * (0.35 + 0.65 * incidence) +
                         sensor.intensity_noise * noise.nearNormal();
      intensity = std::clamp(intensity, 0.0, 1.0);
      out.cloud.points.push_back(
          {static_cast<float>(ds.x() * range), static_cast<float>(ds.y() * range),
           static_cast<float>(ds.z() * range), static_cast<float>(intensity)});
      out.cloud.rings.push_back(static_cast<std::uint16_t>(r));
      out.labels.push_back(hit.label);
    }
  }
}

bool RayCaster::columnCoherent(const Eigen::Matrix3d& R,
                               const std::vector<double>& cos_elevation) const {
  for (const double c : cos_elevation)
    if (!(c > 1e-6)) return false;  // a beam at ±90° has no distance along A
  // The gap to the ground grows along B by at least B.z − |∇h| · |B.xy| per metre.
  const Eigen::Vector3d B = R.col(2);
  return B.z() - 2.0 * scene_.terrain.slopeBound() * B.head<2>().norm() > 0.1;
}

}  // namespace terragrid::sim
