// Helpers for HDF5 file tests: expect_error, and a GoogleTest fixture with a fresh temporary
// directory per test, removed afterwards, that checks that every write and read, failed or
// not, closed all its HDF5 objects.
#pragma once

#include <gtest/gtest.h>
#include <hdf5.h>
#include <unistd.h>

#include <filesystem>
#include <functional>
#include <initializer_list>
#include <string>

#include "core/core.hpp"

// Runs `f`, which must throw silodyn::Error whose message contains every one of `parts`.
// Also checks that nothing was printed to stderr (HDF5's automatic error printing is off).
inline void expect_error(const std::function<void()>& f, std::initializer_list<std::string> parts) {
  testing::internal::CaptureStderr();
  bool threw = false;
  try {
    f();
  } catch (const silodyn::Error& e) {
    threw = true;
    const std::string what = e.what();
    for (const auto& part : parts) {
      EXPECT_NE(what.find(part), std::string::npos) << "\"" << part << "\" not in: " << what;
    }
  }
  const std::string printed = testing::internal::GetCapturedStderr();
  EXPECT_TRUE(threw) << "no silodyn::Error thrown";
  EXPECT_EQ(printed, "");
}

class Hdf5TestDir : public testing::Test {
 protected:
  explicit Hdf5TestDir(std::string prefix) : prefix_(std::move(prefix)) {}
  void SetUp() override {
    const auto* info = testing::UnitTest::GetInstance()->current_test_info();
    dir_ = std::filesystem::temp_directory_path() /
           (prefix_ + "_" + std::to_string(::getpid()) + "_" + info->name());
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override {
    EXPECT_EQ(H5Fget_obj_count(H5F_OBJ_ALL, H5F_OBJ_ALL), 0);
    std::filesystem::remove_all(dir_);
  }
  std::string prefix_;
  std::filesystem::path dir_;
};
