#include "rest_json.h"

#include <fmt/format.h>

#include "astrocal/v1/calibration.pb.h"
#include "proto_json.h"
#include "status_map.h"

namespace astrocal::server {

size_t FirstInvalidUtf8(std::string_view s) {
  size_t i = 0;
  while (i < s.size()) {
    const auto c = static_cast<unsigned char>(s[i]);
    if (c < 0x80) {
      ++i;
      continue;
    }
    size_t n = 0;  // continuation bytes
    uint32_t cp = 0;
    if ((c & 0xe0) == 0xc0) {
      n = 1;
      cp = c & 0x1fu;
    } else if ((c & 0xf0) == 0xe0) {
      n = 2;
      cp = c & 0x0fu;
    } else if ((c & 0xf8) == 0xf0) {
      n = 3;
      cp = c & 0x07u;
    } else {
      return i;
    }
    if (i + n >= s.size()) return i;
    for (size_t k = 1; k <= n; ++k) {
      const auto d = static_cast<unsigned char>(s[i + k]);
      if ((d & 0xc0) != 0x80) return i;
      cp = (cp << 6) | (d & 0x3fu);
    }
    // Overlong forms, surrogates and code points past U+10FFFF are not UTF-8.
    if ((n == 1 && cp < 0x80) || (n == 2 && cp < 0x800) || (n == 3 && cp < 0x10000) || cp > 0x10ffff ||
        (cp >= 0xd800 && cp <= 0xdfff))
      return i;
    i += n + 1;
  }
  return std::string::npos;
}

Status ParseRequestBody(std::string_view body, google::protobuf::Message* message) {
  if (const size_t bad = FirstInvalidUtf8(body); bad != std::string::npos)
    return InvalidArgument(
        fmt::format("the request body is not valid UTF-8 (byte {}): JSON is UTF-8 text", bad));
  if (body.empty()) return Status::Ok();  // every field at its default
  if (Status st = ReadProtoJson(body, message); !st.ok())
    return InvalidArgument("the request body is not a valid " + message->GetTypeName() +
                           " in JSON: " + st.message())
        .WithField(st.field());
  return Status::Ok();
}

}  // namespace astrocal::server
