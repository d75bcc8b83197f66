# Writes OUT, a C++ file that holds the operator's console page IN (server/web/console.html) as one string.
file(READ "${IN}" content)
string(FIND "${content}" ")CONSOLE\"" clash)
if(NOT clash EQUAL -1)
  message(FATAL_ERROR "${IN} holds the raw string's end marker )CONSOLE\"")
endif()
file(WRITE "${OUT}" "// Generated from server/web/console.html by server/embed_console.cmake; do not edit.\n"
  "#include <string_view>\n"
  "namespace astrocal::server {\n"
  "std::string_view ConsolePage() {\n"
  "  static const char kPage[] = R\"CONSOLE(${content})CONSOLE\";\n"
  "  return {kPage, sizeof(kPage) - 1};\n"
  "}\n"
  "}  // namespace astrocal::server\n")
