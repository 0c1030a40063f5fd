#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>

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

namespace {
// The Error parse_json_text throws for `text` (fails the test if it parses).
Error json_error(const std::string& text) {
  try {
    parse_json_text(text);
  } catch (const Error& e) {
    return e;
  }
  ADD_FAILURE() << "parsed: " << text.substr(0, 80);
  return Error("");
}
}  // namespace

TEST(JsonText, ReadsJsonAndRefusesWhatWouldCrashOrBeAmbiguousNamingThePlace) {
  EXPECT_EQ(parse_json_text(R"({"a": [1, {"b": 2.5}], "c": "x"})")["a"][1]["b"], 2.5);
  // 64 levels of arrays and objects are read, 65 are not; far deeper text is refused
  // without recursion (it overflowed the stack when printed)
  const auto nested = [](int levels) { return std::string(size_t(levels), '[') + std::string(size_t(levels), ']'); };
  EXPECT_TRUE(parse_json_text(nested(kMaxJsonDepth)).is_array());
  Error e = json_error(nested(kMaxJsonDepth + 1));
  std::string first_elements;  // the 65th array is element 0 of each of the 64 around it
  for (int k = 0; k < kMaxJsonDepth; ++k) first_elements += "/0";
  EXPECT_EQ(e.where(), first_elements);
  EXPECT_NE(e.problem().find("nested more than 64 deep"), std::string::npos) << e.what();
  EXPECT_NE(json_error(nested(100000)).problem().find("nested"), std::string::npos);
  // a key twice in one object: the pointer names it (array indices and RFC 6901 escapes)
  e = json_error(R"({"s": [0, {"a/b~": 1, "k": 2, "k": 3}]})");
  EXPECT_EQ(e.where(), "/s/1/k");
  EXPECT_NE(e.problem().find("\"k\" a second time"), std::string::npos) << e.what();
  e = json_error(R"({"a/b~": {"x": 1, "x": 1}})");
  EXPECT_EQ(e.where(), "/a~1b~0/x");
  // the same key in two objects is fine
  EXPECT_EQ(parse_json_text(R"([{"k": 1}, {"k": 2}])")[1]["k"], 2);
  // a number beyond a double, and text that is not JSON (at its byte)
  e = json_error(R"({"v": [1, 1e400]})");
  EXPECT_EQ(e.where(), "/v/1");
  EXPECT_NE(e.problem().find("1e400"), std::string::npos) << e.what();
  std::ifstream dir(".");  // a directory opens as a stream but cannot be read: an Error, not std::ios_base::failure
  try {
    parse_json_text(dir);
    ADD_FAILURE() << "a directory parsed";
  } catch (const Error& d) {
    EXPECT_NE(d.problem().find("cannot be read"), std::string::npos) << d.what();
  }
  e = json_error(R"({"v": tru})");
  EXPECT_EQ(e.where(), "line 1, column 10") << e.what();
  EXPECT_NE(e.problem().find("not valid JSON"), std::string::npos);
  // the library's prefix is not the user's business; NaN is named; raw bytes are escaped
  EXPECT_EQ(e.problem().find("json.exception"), std::string::npos) << e.what();
  e = json_error("{\"v\":\n NaN}");
  EXPECT_EQ(e.where(), "line 2, column 2") << e.what();
  EXPECT_NE(e.problem().find("NaN and Infinity are not JSON numbers"), std::string::npos) << e.what();
  e = json_error("{\"v\": nuN}");  // a word that merely ends in N is not named NaN
  EXPECT_EQ(e.problem().find("NaN and Infinity"), std::string::npos) << e.what();
  e = json_error("{\"v\": \"a\xff\"}");
  EXPECT_NE(e.problem().find("\\xFF"), std::string::npos) << e.what();
  EXPECT_EQ(e.problem().find('\xff'), std::string::npos) << e.what();
}
