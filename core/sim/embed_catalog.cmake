# Writes OUT, a C++ file that holds the catalogue IN as one string (sim/data/README.md says where it is from).
file(READ "${IN}" content)
file(WRITE "${OUT}" "// Generated from sim/data/hipparcos_v8.csv by sim/embed_catalog.cmake; do not edit.\n"
  "#include \"astrocal/sim/catalog.h\"\n"
  "namespace astrocal::sim {\n"
  "std::string_view EmbeddedHipparcosCsv() {\n"
  "  static const char kCsv[] = R\"CSV(${content})CSV\";\n"
  "  return {kCsv, sizeof(kCsv) - 1};\n"
  "}\n"
  "}  // namespace astrocal::sim\n")
