// The JSON document of a stored calibration (issue 26): the one rendering of v1::Calibration (and of the
// messages inside it), made from the message's descriptor and the `astrocal.v1.rendering` option of each
// field (calibration.proto, message Rendering). `astrocal solve --json`, the REST answers of FinishSession,
// GetCalibration and ListCalibrations and Calibration.calibration_json are all this rendering; the reader
// below is its inverse (a document read back is the message it was rendered from), and reads the documents
// that earlier servers stored (schema 2) when the database is migrated.
#pragma once

#include <google/protobuf/message.h>

#include <nlohmann/json.hpp>
#include <string>
#include <string_view>

#include "astrocal/core/status.h"
#include "astrocal/v1/calibration.pb.h"

namespace astrocal::adapter {

// The calibration document's schema_version (Calibration.schema_version): 3, the first rendered from the
// proto (1 and 2 were the server's storage schemas of the same keys).
inline constexpr int kDocumentSchemaVersion = 3;

// The message as a document: every field by its proto name in declaration order, with the rules of
// calibration.proto's Rendering (matrices nested, an unset message null, 64-bit integers as strings unless
// int64_number, enums by name, a double that is not finite null).
nlohmann::ordered_json RenderDocument(const google::protobuf::Message& message);
// The same as text (UTF-8; a string that is not UTF-8 has its bad bytes replaced); indent < 0: one line.
std::string DocumentJson(const google::protobuf::Message& message, int indent = -1);

struct DocumentReadOptions {
  // Keys that are not fields (the documents of older servers may carry keys since retired) are skipped and
  // listed in *skipped rather than refused.
  bool skip_unknown_keys = false;
  std::string* skipped = nullptr;  // "paper.summary, …" when skipping
};
// Reads a document into `message` (cleared first): keys by proto name (or lowerCamelCase json_name), the
// shapes and nulls of RenderDocument. INVALID_ARGUMENT naming the key's path
// ($.validation.residuals[3].f_arcsec) and what is wrong.
Status ReadDocument(const nlohmann::json& document, google::protobuf::Message* message,
                    const DocumentReadOptions& options = {});
Status ReadDocument(std::string_view text, google::protobuf::Message* message,
                    const DocumentReadOptions& options = {});

}  // namespace astrocal::adapter
