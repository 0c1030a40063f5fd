file(GLOB SILODYN_IO_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(silodyn_io STATIC ${SILODYN_IO_SOURCES})
# HDF5 is PUBLIC so that io_test (which links only silodyn_io) can include <hdf5.h> to craft
# malformed files; Debian keeps the header in /usr/include/hdf5/serial, off the default path.
target_include_directories(silodyn_io PUBLIC ${HDF5_C_INCLUDE_DIRS} ${HDF5_INCLUDE_DIRS})
# HL: the dimension scales (H5DS) of the results files.
target_link_libraries(silodyn_io PUBLIC silodyn_dem ${HDF5_C_HL_LIBRARIES} ${HDF5_HL_LIBRARIES}
                                        ${HDF5_C_LIBRARIES} ${HDF5_LIBRARIES})
target_compile_definitions(silodyn_io PRIVATE ${HDF5_DEFINITIONS})
