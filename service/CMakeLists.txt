# The HTTP study service (silodyn serve): SQLite job queue, worker pool, routes (server/).
file(GLOB SILODYN_SERVER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/server/*.cpp)
add_library(silodyn_server STATIC ${SILODYN_SERVER_SOURCES})
target_include_directories(silodyn_server PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(silodyn_server PUBLIC silodyn_study silodyn_io silodyn_core SQLite::SQLite3
                                     PkgConfig::HTTPLIB nlohmann_json::nlohmann_json spdlog::spdlog TBB::tbb)

# The silodyn executable: CLI subcommands (main.cpp wires them together).
file(GLOB SILODYN_SERVICE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_executable(silodyn ${SILODYN_SERVICE_SOURCES})
target_link_libraries(silodyn PRIVATE silodyn_server silodyn_convergence silodyn_study silodyn_dem silodyn_io silodyn_core CLI11::CLI11
                                      nlohmann_json::nlohmann_json spdlog::spdlog)
if(TARGET silodyn_vehicle)
  target_link_libraries(silodyn PRIVATE silodyn_vehicle)
endif()
target_compile_definitions(silodyn PRIVATE SILODYN_VERSION="${PROJECT_VERSION}")
