add_library(silodyn_core STATIC core.cpp)
target_include_directories(silodyn_core PUBLIC ${PROJECT_SOURCE_DIR}/engine)
target_link_libraries(silodyn_core PUBLIC Eigen3::Eigen nlohmann_json::nlohmann_json silodyn_options)
