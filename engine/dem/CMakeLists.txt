file(GLOB SILODYN_DEM_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(silodyn_dem STATIC ${SILODYN_DEM_SOURCES})
target_link_libraries(silodyn_dem PUBLIC silodyn_core TBB::tbb)
