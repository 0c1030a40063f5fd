# Cargo models behind one interface (cargo.hpp): none, rigid, granular (the DEM of engine/dem).
add_library(silodyn_cargo STATIC cargo.cpp granular.cpp)
target_link_libraries(silodyn_cargo PUBLIC silodyn_core silodyn_dem)
