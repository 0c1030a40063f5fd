# The simulation library, one static library per module (no HTTP, no CLI parsing here).
add_subdirectory(core)
add_subdirectory(dem)
add_subdirectory(io)
add_subdirectory(cargo)
add_subdirectory(vehicle)
add_subdirectory(cosim)
add_subdirectory(scene)
add_subdirectory(study)
