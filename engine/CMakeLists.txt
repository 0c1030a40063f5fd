# The simulation library, one static library per module (no HTTP, no CLI parsing here).
add_subdirectory(core)
add_subdirectory(dem)
add_subdirectory(io)
add_subdirectory(cargo)
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/vehicle/CMakeLists.txt)
  add_subdirectory(vehicle)
endif()
