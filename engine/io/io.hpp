// silodyn io: HDF5 files. Settled beds (save/load) here; study results in results.hpp.
#pragma once

#include <string>

#include "dem/bed.hpp"

namespace silodyn::io {

// Writes a bed to an HDF5 file atomically (a temporary file renamed into place).
void save_bed(const std::string& path, const dem::Bed& bed);
// Reads a bed written by save_bed; throws silodyn::Error naming the file and what is wrong.
dem::Bed load_bed(const std::string& path);

}  // namespace silodyn::io
