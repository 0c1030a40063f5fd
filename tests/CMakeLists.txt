# One GoogleTest executable per *_test.cpp file. A file's prefix says which engine library it
# tests and links (core_, dem_, io_, vehicle_, cargo_, scene_, study_); any other prefix links
# the whole engine.
include(GoogleTest)
file(GLOB SILODYN_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_test.cpp)
set(SILODYN_ALL_LIBS silodyn_study silodyn_scene silodyn_cosim silodyn_vehicle silodyn_cargo silodyn_io
    silodyn_dem silodyn_core)
foreach(src ${SILODYN_TEST_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  string(REGEX MATCH "^[a-z]+" prefix ${name})
  if(TARGET silodyn_${prefix})
    set(libs silodyn_${prefix})
  else()
    set(libs ${SILODYN_ALL_LIBS})
  endif()
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE ${libs} GTest::gtest_main)
  target_compile_definitions(${name} PRIVATE SILODYN_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                             SILODYN_BINARY_DIR="${PROJECT_BINARY_DIR}")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 900)
endforeach()

# Python tests (Debian's interpreter, which has h5py and jsonschema).
# tests/integration: real server processes and cluster scripts, driven over HTTP and the shell.
file(GLOB SILODYN_PY_TESTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/test_*.py
     ${CMAKE_CURRENT_SOURCE_DIR}/integration/test_*.py)
foreach(py ${SILODYN_PY_TESTS})
  get_filename_component(name ${py} NAME_WE)
  add_test(NAME py_${name} COMMAND /usr/bin/python3 ${py})
  set_tests_properties(py_${name} PROPERTIES ENVIRONMENT
    "SILODYN_BIN=${CMAKE_BINARY_DIR}/bin/silodyn;SILODYN_SOURCE_DIR=${PROJECT_SOURCE_DIR}" TIMEOUT 900)
endforeach()

# Google Benchmark cases (not tests: nothing here runs under ctest): build/bin/dem_micro,
# tests/bench/README.md.
find_package(benchmark REQUIRED)
add_executable(dem_micro ${CMAKE_CURRENT_SOURCE_DIR}/bench/dem_micro.cpp)
target_link_libraries(dem_micro PRIVATE silodyn_study benchmark::benchmark)
# The cost of a cache line between the two cores (tests/bench/core_lines.cpp): build/bin/core_lines;
# tests/bench/dem_threads.sh runs it before and after its rounds.
find_package(Threads REQUIRED)
add_executable(core_lines ${CMAKE_CURRENT_SOURCE_DIR}/bench/core_lines.cpp)
target_link_libraries(core_lines PRIVATE silodyn_options Threads::Threads)
