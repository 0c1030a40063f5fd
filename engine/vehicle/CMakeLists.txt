# The truck multibody model, tyres, brakes, driver and maneuvers (vehicle.hpp).
add_library(silodyn_vehicle STATIC truck.cpp tyre.cpp maneuvers.cpp params_json.cpp)
target_link_libraries(silodyn_vehicle PUBLIC silodyn_core silodyn_cargo nlohmann_json::nlohmann_json)
