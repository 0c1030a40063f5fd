// Fill (seeded random sequential insertion) and settle (extra damping until at rest).
#include <cmath>
#include <unordered_map>

#include "dem/dem.hpp"

namespace silodyn::dem {

namespace {
std::string num(double v) { return format_number(v, 4); }
}  // namespace

Bed fill_tank(const Tank& tank, const FillSpec& spec) {
  if (!(spec.radius_m > 0.0) || !std::isfinite(spec.radius_m))
    throw Error("fill.radius_m", "found " + num(spec.radius_m) + " m", "a positive radius");
  if (!(spec.radius_spread >= 0.0 && spec.radius_spread < 1.0))
    throw Error("fill.radius_spread", "found " + num(spec.radius_spread), "0 <= spread < 1");
  if (!(spec.density > 0.0) || !std::isfinite(spec.density))
    throw Error("fill.density", "found " + num(spec.density) + " kg/m^3", "> 0");
  if (spec.count == 0 && !(spec.target_mass_kg >= 0.0 && std::isfinite(spec.target_mass_kg)))
    throw Error("fill.target_mass_kg", "found " + num(spec.target_mass_kg) + " kg", ">= 0");
  if (!(spec.max_fill_height_fraction > 0.0 && spec.max_fill_height_fraction <= 1.0))
    throw Error("fill.max_fill_height_fraction", "found " + num(spec.max_fill_height_fraction),
                "0 < fraction <= 1");

  Bed bed;
  bed.densities = {spec.density};
  bed.tank_name = tank.name;
  bed.seed = spec.seed;
  Rng rng(spec.seed);
  const double r_hi = spec.radius_m * (1.0 + spec.radius_spread);
  const double cell = 2.0 * r_hi;
  const Vec3 lo = tank.lo;
  Vec3 hi = tank.hi;
  hi.z() = lo.z() + spec.max_fill_height_fraction * (tank.hi.z() - lo.z());
  const Vec3 size = hi - lo;
  // Hash grid of inserted particles for the overlap test.
  std::unordered_map<int64_t, std::vector<uint32_t>> grid;
  auto key = [&](int i, int j, int k) {
    return (static_cast<int64_t>(i) * 1000003 + j) * 1000003 + k;
  };
  auto coord = [&](double x, int d) { return static_cast<int>(std::floor((x - lo[d]) / cell)); };
  const double mean_mass = spec.density * 4.0 / 3.0 * kPi * std::pow(spec.radius_m, 3);
  auto done = [&](double mass) {
    if (spec.count > 0) return bed.size() >= spec.count;
    // stop when the next particle would overshoot the target by more than half a particle
    return mass + 0.5 * mean_mass > spec.target_mass_kg;
  };
  double mass = 0.0;
  const uint64_t wanted = spec.count > 0 ? spec.count
                                         : static_cast<uint64_t>(spec.target_mass_kg / mean_mass) + 1;
  const uint64_t max_attempts = 2000 * wanted + 100000;
  uint64_t attempts = 0;
  while (!done(mass)) {
    if (++attempts > max_attempts) {
      throw Error("fill", "only " + std::to_string(bed.size()) + " of about " +
                              std::to_string(wanted) + " particles (r = " + num(spec.radius_m) +
                              " m) fit into tank " + tank.name + " by random insertion (" +
                              num(mass) + " kg inserted)",
                  "a cargo volume well below the random-insertion limit (about 35 % solid "
                  "fraction of the fill region); lower the cargo, use a larger tank or a "
                  "higher max_fill_height_fraction");
    }
    const double r = spec.radius_spread > 0.0
                         ? spec.radius_m * (1.0 + spec.radius_spread * (2.0 * rng.uniform() - 1.0))
                         : spec.radius_m;
    const Vec3 c(lo.x() + r + (size.x() - 2 * r) * rng.uniform(),
                 lo.y() + r + (size.y() - 2 * r) * rng.uniform(),
                 lo.z() + r + (size.z() - 2 * r) * rng.uniform());
    if (!tank.contains(c, r)) continue;
    const int ci = coord(c.x(), 0), cj = coord(c.y(), 1), ck = coord(c.z(), 2);
    bool free = true;
    for (int k = ck - 1; k <= ck + 1 && free; ++k)
      for (int j = cj - 1; j <= cj + 1 && free; ++j)
        for (int i = ci - 1; i <= ci + 1 && free; ++i) {
          auto it = grid.find(key(i, j, k));
          if (it == grid.end()) continue;
          for (uint32_t q : it->second) {
            const double dx = c.x() - bed.x[q], dy = c.y() - bed.y[q], dz = c.z() - bed.z[q];
            const double rs = r + bed.radius[q];
            if (dx * dx + dy * dy + dz * dz < rs * rs) {
              free = false;
              break;
            }
          }
        }
    if (!free) continue;
    grid[key(ci, cj, ck)].push_back(static_cast<uint32_t>(bed.size()));
    bed.x.push_back(c.x());
    bed.y.push_back(c.y());
    bed.z.push_back(c.z());
    bed.radius.push_back(r);
    bed.material.push_back(0);
    mass += spec.density * 4.0 / 3.0 * kPi * r * r * r;
  }
  const size_t n = bed.size();
  bed.vx.assign(n, 0.0), bed.vy.assign(n, 0.0), bed.vz.assign(n, 0.0);
  bed.wx.assign(n, 0.0), bed.wy.assign(n, 0.0), bed.wz.assign(n, 0.0);
  return bed;
}

SettleReport settle(DemSystem& system, const SettleSpec& spec) {
  system.set_settle_damping(spec.zeta, spec.drag_rate);
  const double t0 = system.time();
  const size_t n = system.size();
  SettleReport rep{0.0, 0.0, 0};
  if (n == 0) {
    system.clear_settle_damping();
    return rep;
  }
  const MassProperties mp = system.mass_properties();
  const double g = spec.frame.gravity.norm() > 0 ? spec.frame.gravity.norm() : kStandardGravity;
  const Bed b = system.bed();
  double r_mean = 0.0;
  for (double r : b.radius) r_mean += r;
  r_mean /= n;
  const double threshold = spec.ke_per_weight * (mp.mass / n) * g * r_mean * n;
  // At rest also means the walls carry the bed's weight: a bed whose kinetic energy passes
  // through zero because it bounces as a whole (one particle, or a few in step) does so at the
  // top of a flight (no wall force) or at the deepest compression (several times the weight),
  // never with the walls pushing back its weight. On the paper's beds (box, cylinder, 5000
  // spheres) and the coarse 400-sphere ones, the balance already holds when the kinetic energy
  // falls below the threshold: those settled beds are bit for bit what they were without it.
  // A bed that has not touched anything yet (min_time_s 0 ends the settle at the first step:
  // the fill as it is, still in the air) is handed over as before.
  const Vec3 load = mp.mass * (spec.frame.gravity - spec.frame.accel_origin);
  const double load_tolerance = kSettleLoadTolerance * mp.mass * g;
  bool touched = false;
  StepOutput out;
  for (;;) {
    out = system.step(spec.frame);
    ++rep.steps;
    touched = touched || out.pair_contacts + out.wall_contacts > 0;
    const double elapsed = system.time() - t0;
    if (spec.poll && rep.steps % 256 == 0) spec.poll(elapsed);
    if (elapsed >= spec.min_time_s && out.kinetic_energy < threshold &&
        (!touched || (out.wall_wrench.force - load).norm() <= load_tolerance))
      break;
    if (elapsed > spec.max_time_s) {
      system.clear_settle_damping();
      throw Error("settle", "bed not at rest after " + num(elapsed) + " s (kinetic energy " +
                                num(out.kinetic_energy) + " J, threshold " + num(threshold) +
                                " J; the walls carry " + num(out.wall_wrench.force.norm()) +
                                " N of its weight " + num(load.norm()) + " N)",
                  "a bed that comes to rest; raise settle max_time_s or zeta");
    }
  }
  rep.time_s = system.time() - t0;
  rep.kinetic_energy = out.kinetic_energy;
  system.clear_settle_damping();
  return rep;
}

std::string bed_key(const Tank& tank, const FillSpec& fill, const ContactLaw& law,
                    const SettleSpec& settle, double dt) {
  StateHasher h;
  // The settle protocol's version: a bed settled by an earlier protocol is not this one (2: at
  // rest also needs the walls to carry the bed's weight; 3: the bed keeps its contact history).
  const char protocol[] = "settle-3";
  h.add_bytes(protocol, sizeof protocol - 1);
  h.add_bytes(tank.name.data(), tank.name.size());
  for (const WallElement& w : tank.elements) {
    const double v[14] = {double(w.kind), double(w.wall), w.origin.x(), w.origin.y(), w.origin.z(),
                          w.n.x(), w.n.y(), w.n.z(), w.u.x(), w.u.y(), w.u.z(), w.v.x(), w.a, w.b};
    h.add_bytes(v, sizeof v);
    h.add(w.v.y()), h.add(w.v.z());
  }
  const double f[7] = {double(fill.count), fill.target_mass_kg, fill.radius_m, fill.radius_spread,
                       fill.density, double(fill.seed), fill.max_fill_height_fraction};
  h.add_bytes(f, sizeof f);
  const double c[13] = {double(law.model), law.k_n, law.c_n, law.k_t, law.c_t, law.youngs_modulus,
                        law.poisson_ratio, law.restitution, law.mu, law.mu_wall, law.rolling_mu,
                        settle.zeta, settle.drag_rate};
  h.add_bytes(c, sizeof c);
  const double st[8] = {settle.min_time_s, settle.max_time_s, settle.ke_per_weight,
                        settle.frame.gravity.x(), settle.frame.gravity.y(), settle.frame.gravity.z(),
                        settle.frame.accel_origin.norm(), dt};
  h.add_bytes(st, sizeof st);
  return "bed-" + hex64(h.value());
}

}  // namespace silodyn::dem
