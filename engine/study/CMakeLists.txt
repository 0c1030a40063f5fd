# Studies: study files, sweep expansion, case runner, job queue, bed cache (study.hpp).
# schemas/study.schema.json is compiled in, so `silodyn schema` and the HTTP service print the
# file this build was made with.
set(SCHEMA_FILE ${PROJECT_SOURCE_DIR}/schemas/study.schema.json)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${SCHEMA_FILE})
file(READ ${SCHEMA_FILE} SILODYN_STUDY_SCHEMA)
configure_file(schema_text.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/schema_text.cpp @ONLY)
add_library(silodyn_study STATIC study.cpp case_runner.cpp runner.cpp checkpoints.cpp ${CMAKE_CURRENT_BINARY_DIR}/schema_text.cpp)
target_include_directories(silodyn_study PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/..)
target_link_libraries(silodyn_study PUBLIC silodyn_scene silodyn_cosim silodyn_cargo silodyn_io TBB::tbb)
