# Convergence plans: error against run time for the engine's own settings (convergence.hpp).
add_library(silodyn_convergence STATIC convergence.cpp)
target_link_libraries(silodyn_convergence PUBLIC silodyn_study silodyn_io silodyn_core nlohmann_json::nlohmann_json)
