# The truck-cargo coupling (cosim.hpp).
add_library(silodyn_cosim STATIC cosim.cpp)
target_link_libraries(silodyn_cosim PUBLIC silodyn_vehicle silodyn_cargo)
