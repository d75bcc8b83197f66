# The `astrocal` command line (CLI11).
add_executable(astrocal src/main.cpp src/solve_command.cpp)
target_link_libraries(astrocal PRIVATE astrocal::core astrocal::session CLI11::CLI11 fmt::fmt)
astrocal_set_warnings(astrocal)
install(TARGETS astrocal RUNTIME DESTINATION bin)
