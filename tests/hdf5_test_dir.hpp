// A GoogleTest fixture for HDF5 file tests: a fresh temporary directory per test, removed
// afterwards, and a check that every write and read, failed or not, closed all its HDF5
// objects.
#pragma once

#include <gtest/gtest.h>
#include <hdf5.h>
#include <unistd.h>

#include <filesystem>
#include <string>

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
