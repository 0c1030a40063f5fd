file(GLOB SILODYN_SERVICE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_executable(silodyn ${SILODYN_SERVICE_SOURCES})
target_link_libraries(silodyn PRIVATE silodyn_study silodyn_dem silodyn_io silodyn_core CLI11::CLI11
                                      nlohmann_json::nlohmann_json spdlog::spdlog)
if(TARGET silodyn_vehicle)
  target_link_libraries(silodyn PRIVATE silodyn_vehicle)
endif()
target_compile_definitions(silodyn PRIVATE SILODYN_VERSION="${PROJECT_VERSION}")
