#include <gtest/gtest.h>

#include "core/core.hpp"

using namespace silodyn;

TEST(Rng, SameSeedGivesSameSequenceAndDifferentSeedsDiffer) {
  Rng a(42), b(42), c(43);
  for (int i = 0; i < 100; ++i) {
    const uint64_t va = a.next_u64();
    EXPECT_EQ(va, b.next_u64());
    EXPECT_NE(va, c.next_u64());
  }
}

TEST(Rng, UniformIsInUnitIntervalWithMeanOneHalf) {
  Rng rng(7);
  double sum = 0;
  const int n = 200000;
  for (int i = 0; i < n; ++i) {
    const double u = rng.uniform();
    ASSERT_GE(u, 0.0);
    ASSERT_LT(u, 1.0);
    sum += u;
  }
  // Standard error of the mean is 1/sqrt(12 n) = 6.5e-4; 5 sigma.
  EXPECT_NEAR(sum / n, 0.5, 3.3e-3);
}

TEST(StateHasher, ChangesWhenOneBitChanges) {
  std::vector<double> v{1.0, 2.0, 3.0};
  StateHasher h1;
  h1.add(v);
  v[1] = std::nextafter(2.0, 3.0);
  StateHasher h2;
  h2.add(v);
  EXPECT_NE(h1.value(), h2.value());
}

TEST(Error, MessageNamesWhereWhatAndAllowed) {
  Error e("/scene/dt_s", "found -1", "a positive number");
  EXPECT_STREQ(e.what(), "/scene/dt_s: found -1 (allowed: a positive number)");
  EXPECT_EQ(e.where(), "/scene/dt_s");
}
