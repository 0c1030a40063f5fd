# Cargo models behind one interface (cargo.hpp): none, rigid, and the slot for the granular
# (DEM) model, which engine/dem fills in a later issue.
add_library(silodyn_cargo STATIC cargo.cpp)
target_link_libraries(silodyn_cargo PUBLIC silodyn_core)
