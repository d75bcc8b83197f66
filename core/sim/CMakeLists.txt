# astrocal::sim — the station simulator (issue 3). Depends on core only; no I/O in its math.
set(ASTROCAL_CATALOG_CSV ${CMAKE_CURRENT_SOURCE_DIR}/data/hipparcos_v8.csv)
set(ASTROCAL_CATALOG_CPP ${CMAKE_CURRENT_BINARY_DIR}/embedded_catalog.cpp)
add_custom_command(
  OUTPUT ${ASTROCAL_CATALOG_CPP}
  COMMAND ${CMAKE_COMMAND} -DIN=${ASTROCAL_CATALOG_CSV} -DOUT=${ASTROCAL_CATALOG_CPP}
          -P ${CMAKE_CURRENT_SOURCE_DIR}/embed_catalog.cmake
  DEPENDS ${ASTROCAL_CATALOG_CSV} ${CMAKE_CURRENT_SOURCE_DIR}/embed_catalog.cmake
  COMMENT "Embedding the Hipparcos catalogue")
set_source_files_properties(${ASTROCAL_CATALOG_CPP} PROPERTIES COMPILE_OPTIONS "-Wno-overlength-strings")

add_library(astrocal_sim src/catalog.cpp src/station.cpp src/monte_carlo.cpp src/adaptive.cpp src/line.cpp ${ASTROCAL_CATALOG_CPP})
add_library(astrocal::sim ALIAS astrocal_sim)
target_include_directories(astrocal_sim PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(astrocal_sim PUBLIC astrocal::core Threads::Threads PRIVATE PkgConfig::ERFA)
astrocal_set_warnings(astrocal_sim)
