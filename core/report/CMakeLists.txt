# astrocal::report — the calibration report of issues 5 and 14: one self-contained HTML page (inline SVG and
# CSS) made from a calibration document. Used by `astrocal report` and by the server's report route, so the
# page a station's operator sees in the console is the page the command line writes.
add_library(astrocal_report src/report.cpp src/report_figures.cpp src/report_sphere.cpp src/report_svg.cpp
            src/report_ticks.cpp src/type_report.cpp)
add_library(astrocal::report ALIAS astrocal_report)
target_include_directories(astrocal_report PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                           PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(astrocal_report PUBLIC nlohmann_json::nlohmann_json PRIVATE astrocal::core fmt::fmt)
astrocal_set_warnings(astrocal_report)
