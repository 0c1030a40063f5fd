cmake_minimum_required(VERSION 3.20)
project(silodyn VERSION 0.1.0 LANGUAGES C CXX)

# ---- options -----------------------------------------------------------------------------
option(SILODYN_NATIVE "Optimise for this machine's CPU (-march=native); OFF gives a portable build" ON)
option(SILODYN_GATHER "Native builds: let loops use vector gather instructions (OFF: scalar loads, measured faster on AMD Zen 5; engine/dem/README.md)" OFF)
option(SILODYN_WERROR "Treat warnings as errors (CI)" OFF)
set(SILODYN_SANITIZE "" CACHE STRING "Sanitizers: '' | address | undefined | address,undefined | thread")
option(SILODYN_BUILD_TESTS "Build the GoogleTest suites" ON)
option(SILODYN_STEP_TIMERS "Diagnostic build: time every DEM block, chunk and sweep, summary on stderr (engine/dem/step_timers.hpp)" OFF)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "" FORCE)
endif()
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

add_library(silodyn_options INTERFACE)
target_compile_options(silodyn_options INTERFACE -Wall -Wextra -Wpedantic -Wshadow=local)
# GCC 12 reports false maybe-uninitialized warnings inside Eigen's AVX-512 kernels (inlined
# from system headers), which would fail -Werror builds on AVX-512 machines.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(silodyn_options INTERFACE -Wno-maybe-uninitialized)
endif()
if(SILODYN_WERROR)
  target_compile_options(silodyn_options INTERFACE -Werror)
endif()
if(SILODYN_NATIVE)
  target_compile_options(silodyn_options INTERFACE -march=native)
  # Gathers: GCC 12 tunes a Zen 5 (which it does not know) as a Zen 3 and vectorises the DEM
  # kernels' indexed loads with vgatherdpd; scalar loads put into vectors were 6 to 11 % faster
  # on the whole step there, with the same bits (engine/dem/README.md, "Session 12"). The
  # compiler's switch for that is -mno-gather (newer GCC releases than 12.2, which has only its
  # tuning controls). The hand-written AVX-512 loops follow SILODYN_NO_GATHER.
  if(NOT SILODYN_GATHER)
    include(CheckCXXCompilerFlag)
    set(no_gather_tuning "-mtune-ctrl=^use_gather_2parts,^use_gather_4parts,^use_gather")
    check_cxx_compiler_flag(-mno-gather SILODYN_HAS_NO_GATHER_FLAG)
    if(SILODYN_HAS_NO_GATHER_FLAG)
      target_compile_options(silodyn_options INTERFACE -mno-gather)
    else()
      check_cxx_compiler_flag("${no_gather_tuning}" SILODYN_HAS_GATHER_TUNE_CTRL)
      if(SILODYN_HAS_GATHER_TUNE_CTRL)
        target_compile_options(silodyn_options INTERFACE "${no_gather_tuning}")
      else()
        message(STATUS "silodyn: the compiler has no switch against gather instructions; its own choice stays")
      endif()
    endif()
    target_compile_definitions(silodyn_options INTERFACE SILODYN_NO_GATHER)
  endif()
endif()
if(SILODYN_STEP_TIMERS)
  target_compile_definitions(silodyn_options INTERFACE SILODYN_STEP_TIMERS)
endif()
# sqrt never sets errno here (we never read it): lets the compiler vectorise loops with sqrt.
target_compile_options(silodyn_options INTERFACE -fno-math-errno)
# OpenMP's simd directives (no OpenMP runtime): the contact kernel's vector length
# (engine/dem/contact_batch.hpp, linear_pair_kernel).
target_compile_options(silodyn_options INTERFACE -fopenmp-simd)
# Determinism is per build: the same binary gives the same bits for any thread count (fixed
# blocks, fixed reduction order). FMA contraction is allowed; a portable and a native build
# may differ in the last bits.
if(SILODYN_SANITIZE)
  target_compile_options(silodyn_options INTERFACE -fsanitize=${SILODYN_SANITIZE} -fno-omit-frame-pointer -g)
  target_link_options(silodyn_options INTERFACE -fsanitize=${SILODYN_SANITIZE})
endif()

# ---- dependencies (all Debian packages; see deploy/dev.sh setup) ---------------------------
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(TBB REQUIRED)
find_package(HDF5 REQUIRED COMPONENTS C HL)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(spdlog REQUIRED)
find_package(SQLite3 REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(HTTPLIB IMPORTED_TARGET cpp-httplib)

add_subdirectory(engine)
add_subdirectory(service)

if(SILODYN_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_subdirectory(tests)
endif()

# ---- install -------------------------------------------------------------------------------
# `cmake --install BUILD [--prefix P]`: P/bin/silodyn, P/share/silodyn/vehicles/*.json (vehicles by
# name: an installed silodyn looks in <its prefix>/share/silodyn/vehicles, then
# /usr/share/silodyn/vehicles) and the cluster shard scripts in P/share/silodyn/cluster
# (run-shard.sh, merge-shards.sh; deploy/README.md). deploy/Dockerfile installs with
# `DESTDIR=STAGE cmake --install BUILD --prefix /usr`.
include(GNUInstallDirs)
install(TARGETS silodyn RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(DIRECTORY ${PROJECT_SOURCE_DIR}/studies/vehicles/
        DESTINATION ${CMAKE_INSTALL_DATADIR}/silodyn/vehicles
        FILES_MATCHING PATTERN "*.json")
install(PROGRAMS ${PROJECT_SOURCE_DIR}/deploy/cluster/run-shard.sh ${PROJECT_SOURCE_DIR}/deploy/cluster/merge-shards.sh
        DESTINATION ${CMAKE_INSTALL_DATADIR}/silodyn/cluster)
# ---- end install ---------------------------------------------------------------------------
