# Scene description: plain structs, JSON <-> structs, builder pieces (scene.hpp).
add_library(silodyn_scene STATIC scene.cpp json_reader.cpp)
target_link_libraries(silodyn_scene PUBLIC silodyn_dem silodyn_vehicle silodyn_cosim nlohmann_json::nlohmann_json)
target_compile_definitions(silodyn_scene PRIVATE SILODYN_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
