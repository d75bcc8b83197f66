# Writes OUT, a C++ file that holds IN (calibration.proto's FileDescriptorSet with its source info, made by
# protoc --include_source_info) as bytes: the OpenAPI description's comments (server/src/openapi.cpp).
file(READ "${IN}" hex HEX)
string(REGEX REPLACE "([0-9a-f][0-9a-f])" "0x\\1," bytes "${hex}")
# Sixteen bytes to a line.
set(byte "0x[0-9a-f][0-9a-f],")
string(REGEX REPLACE "(${byte}${byte}${byte}${byte}${byte}${byte}${byte}${byte}${byte}${byte}${byte}${byte}${byte}${byte}${byte}${byte})"
       "\\1\n    " bytes "${bytes}")
file(WRITE "${OUT}" "// Generated from calibration.proto by cmake/embed_descriptor.cmake; do not edit.\n"
  "#include <string_view>\n"
  "namespace astrocal {\n"
  "std::string_view CalibrationProtoWithComments() {\n"
  "  static const unsigned char kBytes[] = {\n    ${bytes}};\n"
  "  return {reinterpret_cast<const char*>(kBytes), sizeof(kBytes)};\n"
  "}\n"
  "}  // namespace astrocal\n")
