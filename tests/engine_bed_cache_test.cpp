// A settled bed saved to HDF5 and loaded again continues exactly as the original would: the
// cache that lets a study settle each distinct bed once loses nothing.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>

#include "dem/dem.hpp"
#include "io/io.hpp"

using namespace silodyn;
using namespace silodyn::dem;

TEST(BedCache, SavedAndLoadedBedContinuesBitIdentically) {
  const Tank tank = make_paper_tank("box-2");
  FillSpec fill;
  fill.count = 300;
  fill.radius_m = 0.06;
  fill.radius_spread = 0.05;
  fill.seed = 4;
  const ContactLaw law;
  const DemSettings settings;
  DemSystem sys(tank, law, settings, fill_tank(tank, fill));
  settle(sys, SettleSpec{});
  Bed settled = sys.bed();
  settled.key = bed_key(tank, fill, law, SettleSpec{}, settings.dt);
  const std::string path = (std::filesystem::temp_directory_path() /
                            ("silodyn-bed-" + std::to_string(getpid()) + ".h5")).string();
  io::save_bed(path, settled);
  const Bed loaded = io::load_bed(path);
  std::filesystem::remove(path);
  EXPECT_EQ(loaded.key, settled.key);
  ASSERT_EQ(loaded.x, settled.x);
  DemSystem a(tank, law, settings, settled), b(tank, law, settings, loaded);
  FrameKinematics f;
  f.accel_origin = Vec3(-4.0, 0, 0);
  for (int s = 0; s < 500; ++s) a.step(f), b.step(f);
  EXPECT_EQ(a.state_hash(), b.state_hash());
}

TEST(BedCache, KeyChangesWithEveryInputThatShapesTheBed) {
  const Tank box = make_paper_tank("box-1"), cyl = make_paper_tank("cylinder-3");
  FillSpec fill;
  ContactLaw law;
  const SettleSpec settle;
  const std::string k0 = bed_key(box, fill, law, settle, 1e-4);
  EXPECT_EQ(k0, bed_key(box, fill, law, settle, 1e-4));
  EXPECT_NE(k0, bed_key(cyl, fill, law, settle, 1e-4));
  fill.seed = 2;
  EXPECT_NE(k0, bed_key(box, fill, law, settle, 1e-4));
  fill.seed = 1;
  law.mu = 0.4;
  EXPECT_NE(k0, bed_key(box, fill, law, settle, 1e-4));
  law.mu = 0.5;
  EXPECT_NE(k0, bed_key(box, fill, law, settle, 5e-5));
}
