#include "openapi.h"

#include <fmt/format.h>
#include <google/protobuf/descriptor.pb.h>

#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>

#include "astrocal/core/version.h"
#include "astrocal/v1/calibration.pb.h"

namespace astrocal {
// calibration.proto's FileDescriptorSet (the one file) with its source info (its comments), built into
// astrocal_proto at build time (proto/CMakeLists.txt, cmake/embed_descriptor.cmake).
std::string_view CalibrationProtoWithComments();
}  // namespace astrocal

namespace astrocal::server {

namespace {

using google::protobuf::Descriptor;
using google::protobuf::EnumDescriptor;
using google::protobuf::FieldDescriptor;
using google::protobuf::FileDescriptor;
using google::protobuf::FileDescriptorProto;
using google::protobuf::SourceLocation;
using Json = nlohmann::ordered_json;

// A comment as a description: its lines trimmed and joined into one paragraph (the proto's comments are
// wrapped prose).
std::string Clean(const std::string& comment) {
  std::istringstream in(comment);
  std::string out, line;
  while (std::getline(in, line)) {
    const size_t first = line.find_first_not_of(" \t");
    const size_t last = line.find_last_not_of(" \t\r");
    if (first == std::string::npos) continue;
    if (!out.empty()) out += ' ';
    out += line.substr(first, last - first + 1);
  }
  return out;
}

// The first sentence of a description: up to its first ". " (or all of it).
std::string FirstSentence(const std::string& description) {
  const size_t end = description.find(". ");
  return end == std::string::npos ? description : description.substr(0, end + 1);
}

// The proto's comments, found by the full name of a message, field, enum, enum value or method: a pool of its
// own, built from the embedded file with source info over the generated pool's copies of its imports.
class Comments {
 public:
  Comments() {
    google::protobuf::FileDescriptorSet set;  // protoc's --descriptor_set_out: the one file
    const std::string_view bytes = CalibrationProtoWithComments();
    if (!set.ParseFromArray(bytes.data(), static_cast<int>(bytes.size())) || set.file_size() != 1) return;
    const FileDescriptorProto& file = set.file(0);
    for (const std::string& dependency : file.dependency()) Add(dependency);
    file_ = pool_.BuildFile(file);
  }

  // Leading and trailing comments of the element named `name` (a field: "astrocal.v1.Site.height_m").
  std::string Of(const std::string& name) const {
    if (file_ == nullptr) return {};
    SourceLocation loc;
    bool found = false;
    if (const auto* m = pool_.FindMessageTypeByName(name))
      found = m->GetSourceLocation(&loc);
    else if (const auto* f = pool_.FindFieldByName(name))
      found = f->GetSourceLocation(&loc);
    else if (const auto* e = pool_.FindEnumTypeByName(name))
      found = e->GetSourceLocation(&loc);
    else if (const auto* v = pool_.FindEnumValueByName(name))
      found = v->GetSourceLocation(&loc);
    else if (const auto* r = pool_.FindMethodByName(name))
      found = r->GetSourceLocation(&loc);
    else if (const auto* s = pool_.FindServiceByName(name))
      found = s->GetSourceLocation(&loc);
    if (!found) return {};
    const std::string leading = Clean(loc.leading_comments), trailing = Clean(loc.trailing_comments);
    if (leading.empty()) return trailing;
    return trailing.empty() ? leading : leading + ' ' + trailing;
  }

  bool loaded() const { return file_ != nullptr; }

 private:
  void Add(const std::string& name) {
    if (pool_.FindFileByName(name) != nullptr) return;
    const FileDescriptor* generated =
        google::protobuf::DescriptorPool::generated_pool()->FindFileByName(name);
    if (generated == nullptr) return;
    for (int i = 0; i < generated->dependency_count(); ++i) Add(generated->dependency(i)->name());
    FileDescriptorProto copy;
    generated->CopyTo(&copy);
    pool_.BuildFile(copy);
  }

  google::protobuf::DescriptorPool pool_;
  const FileDescriptor* file_ = nullptr;
};

const Comments& ProtoComments() {
  static const Comments comments;
  return comments;
}

std::string Ref(const std::string& schema) {
  return "#/components/schemas/" + schema;
}

void Describe(Json& schema, const std::string& description) {
  if (!description.empty()) schema["description"] = description;
}

// The schemas of messages and enums, as the proto3 JSON mapping renders them and, where a field's
// `astrocal.v1.rendering` says so, as the calibration document renders them (adapter/document_json.h: the
// REST answers of Calibration and ListCalibrations), gathered from the routes' types. The two renderings of a
// message differ only where one may leave a key out that the other gives or give null: both fit its schema.
class Schemas {
 public:
  // The name of a message's schema, added with every message and enum it holds.
  std::string Message(const Descriptor& d) {
    const std::string name = d.full_name();
    if (schemas_.contains(name)) return name;
    schemas_[name] = Json::object();  // before its fields: a message that holds itself
    Json schema = {{"type", "object"}};
    Describe(schema, ProtoComments().Of(name));
    Json properties = Json::object();
    for (int i = 0; i < d.field_count(); ++i) {
      const FieldDescriptor& f = *d.field(i);
      if (f.options().GetExtension(v1::rendering).hidden()) continue;  // gRPC only
      properties[f.name()] = Field(f);
    }
    schema["properties"] = std::move(properties);
    schema["additionalProperties"] = false;  // the JSON mapping renders the proto's fields, no other key
    schemas_[name] = std::move(schema);
    return name;
  }

  // A field's schema: repeated as an array of its values; a document's matrix as 3 rows of 3, a list of
  // them, or a list of [x, y, z].
  Json Field(const FieldDescriptor& f) {
    const v1::Rendering& r = f.options().GetExtension(v1::rendering);
    Json value = Scalar(f);
    if (r.int64_number()) value = {{"type", "integer"}, {"format", "int64"}};
    if (r.zero_is_null() || r.nullable()) value["nullable"] = true;
    std::string description = ProtoComments().Of(f.full_name());
    if (f.has_presence() && f.containing_oneof() != nullptr && f.real_containing_oneof() == nullptr)
      description += std::string(description.empty() ? "" : " ") + "Optional: absent when not given.";
    const auto array = [](Json items, int n) {
      Json a = {{"type", "array"}, {"items", std::move(items)}};
      if (n > 0) a["minItems"] = a["maxItems"] = n;
      return a;
    };
    Json schema;
    if (r.shape() == "3x3" || r.shape() == "3x3 list")
      schema = array(array(value, 3), 3);
    else if (r.shape() == "3 list")
      schema = array(value, 3);
    if (r.shape().find("list") != std::string::npos) schema = array(std::move(schema), 0);
    if (schema.is_null()) schema = f.is_repeated() ? array(std::move(value), 0) : std::move(value);
    if (schema.contains("$ref"))
      schema = Json{{"allOf", Json::array({schema})}};  // 3.0: $ref has no siblings
    // A document gives null for a message that is not set, for an empty list that says so, and for a matrix
    // that is not there (a calibration stored before it was kept).
    const bool null_when_absent = r.absent() == v1::Rendering::ABSENT_DEFAULT && !f.is_repeated() &&
                                  f.cpp_type() == FieldDescriptor::CPPTYPE_MESSAGE;
    const bool null_when_empty =
        f.is_repeated() && (r.absent() == v1::Rendering::ABSENT_NULL || r.shape() == "3x3");
    if (null_when_absent || null_when_empty) schema["nullable"] = true;
    Describe(schema, description);
    return schema;
  }

  // A path or query parameter's schema (a string, an integer or an enum field): an enum by the names a URL
  // takes, all but its zero value (not given is the zero value; BindRequest refuses its name).
  Json Parameter(const FieldDescriptor& f) {
    if (f.type() != FieldDescriptor::TYPE_ENUM) return Scalar(f);
    Json names = Json::array();
    for (int i = 0; i < f.enum_type()->value_count(); ++i)
      if (f.enum_type()->value(i)->number() != 0) names.push_back(f.enum_type()->value(i)->name());
    return {{"type", "string"}, {"enum", std::move(names)}};
  }

  void Add(const std::string& name, Json schema) { schemas_[name] = std::move(schema); }
  bool Has(const std::string& name) const { return schemas_.contains(name); }
  Json Take() {
    Json out = Json::object();
    for (auto& [name, schema] : schemas_) out[name] = std::move(schema);
    return out;
  }

 private:
  std::string Enum(const EnumDescriptor& e) {
    const std::string name = e.full_name();
    if (schemas_.contains(name)) return name;
    Json names = Json::array();
    std::string description = ProtoComments().Of(name);
    for (int i = 0; i < e.value_count(); ++i) {
      names.push_back(e.value(i)->name());
      if (const std::string v = ProtoComments().Of(e.value(i)->full_name()); !v.empty())
        description += fmt::format("\n- {}: {}", e.value(i)->name(), v);  // a Markdown list
    }
    Json schema = {{"type", "string"}, {"enum", std::move(names)}};
    Describe(schema, description);
    schemas_[name] = std::move(schema);
    return name;
  }

  // One value of the field, by the proto3 JSON mapping: 64-bit integers are strings, bytes base64.
  Json Scalar(const FieldDescriptor& f) {
    switch (f.type()) {
      case FieldDescriptor::TYPE_DOUBLE:
        return {{"type", "number"}, {"format", "double"}};
      case FieldDescriptor::TYPE_FLOAT:
        return {{"type", "number"}, {"format", "float"}};
      case FieldDescriptor::TYPE_INT64:
      case FieldDescriptor::TYPE_SINT64:
      case FieldDescriptor::TYPE_SFIXED64:
        return {{"type", "string"}, {"format", "int64"}};
      case FieldDescriptor::TYPE_UINT64:
      case FieldDescriptor::TYPE_FIXED64:
        return {{"type", "string"}, {"format", "uint64"}};
      case FieldDescriptor::TYPE_INT32:
      case FieldDescriptor::TYPE_SINT32:
      case FieldDescriptor::TYPE_SFIXED32:
        return {{"type", "integer"}, {"format", "int32"}};
      case FieldDescriptor::TYPE_UINT32:
      case FieldDescriptor::TYPE_FIXED32:
        return {{"type", "integer"}, {"format", "int64"}, {"minimum", 0}};
      case FieldDescriptor::TYPE_BOOL:
        return {{"type", "boolean"}};
      case FieldDescriptor::TYPE_STRING:
        return {{"type", "string"}};
      case FieldDescriptor::TYPE_BYTES:
        return {{"type", "string"}, {"format", "byte"}};
      case FieldDescriptor::TYPE_ENUM:
        return {{"$ref", Ref(Enum(*f.enum_type()))}};
      case FieldDescriptor::TYPE_MESSAGE:
      case FieldDescriptor::TYPE_GROUP:
        return {{"$ref", Ref(Message(*f.message_type()))}};
    }
    return Json::object();
  }

  std::map<std::string, Json> schemas_;
};

// The schemas the routes beside the proto answer, and the error body: declared here, where they are
// rendered from nothing in the proto.
void AddBesideSchemas(Schemas& schemas) {
  schemas.Add(
      "Error",
      {{"type", "object"},
       {"description",
        "Every error answer (Google's JSON error format, AIP-193; README \"Errors\"). The status line is "
        "error.code."},
       {"required", Json::array({"error"})},
       {"properties",
        {{"error",
          {{"type", "object"},
           {"required", Json::array({"code", "status", "message", "details"})},
           {"properties",
            {{"code", {{"type", "integer"}, {"description", "The HTTP status of the answer."}}},
             {"status",
              {{"type", "string"},
               {"description", "The gRPC code's name: INVALID_ARGUMENT, NOT_FOUND, UNAVAILABLE, …"}}},
             {"message", {{"type", "string"}, {"description", "What happened and what to do, for people."}}},
             {"details",
              {{"type", "array"},
               {"description",
                "google.rpc.ErrorInfo (reason, domain astrocal.v1), google.rpc.RetryInfo and, for a "
                "fault of one field of the request, google.rpc.BadRequest (fieldViolations: field, "
                "description), as the Protobuf JSON mapping renders them."},
               {"items",
                {{"type", "object"},
                 {"properties", {{"@type", {{"type", "string"}}}}},
                 {"additionalProperties", true}}}}},
             {"reason",
              {{"type", "string"},
               {"description", "The ErrorInfo's reason (STORAGE_UNAVAILABLE, OVERLOADED, …), if any."}}},
             {"retry_after_s",
              {{"type", "number"},
               {"description", "When to try again, with a Retry-After header beside it."}}}}}}}}}});
  schemas.Add("Health",
              {{"type", "object"},
               {"required", Json::array({"status"})},
               {"properties",
                {{"status", {{"type", "string"}, {"enum", Json::array({"SERVING", "NOT_SERVING"})}}},
                 {"reason",
                  {{"type", "string"},
                   {"description", "Why the database cannot be written (NOT_SERVING only)."}}}}}});
}

// A route's operation: its parameters, body and answers.
Result<Json> Operation(const RestRoute& r, Schemas& schemas, std::map<std::string, int>& operation_ids) {
  Json op = Json::object();
  const Descriptor* request = r.rpc != nullptr ? r.rpc->input_type() : nullptr;
  std::string id = r.rpc != nullptr ? "CalibrationService_" + r.rpc->name() : r.operation_id;
  if (const int n = ++operation_ids[id]; n > 1) id += std::to_string(n);  // an additional binding
  op["operationId"] = id;
  op["tags"] = Json::array({r.rpc != nullptr ? "CalibrationService" : "Beside the proto"});
  const std::string description = r.rpc != nullptr ? ProtoComments().Of(r.rpc->full_name()) : r.summary;
  if (description.empty())
    return Status(StatusCode::kInternal, fmt::format("the route {} {} has no description", r.method, r.path));
  op["summary"] = FirstSentence(description);
  op["description"] = description;

  Json parameters = Json::array();
  for (const std::string& name : r.fields) {
    Json p = {{"name", name}, {"in", "path"}, {"required", true}};
    if (request != nullptr) {
      const FieldDescriptor* f = request->FindFieldByName(name);
      if (f == nullptr)
        return Status(StatusCode::kInternal,
                      fmt::format("{} of {} is not a field of {}", name, r.path, request->full_name()));
      p["schema"] = schemas.Parameter(*f);
      if (name == "version") p["schema"]["minimum"] = 1;  // a version in a path is 1, 2, … (rest_gateway.cpp)
      Describe(p, ProtoComments().Of(f->full_name()));
    } else {
      p["schema"] = name == "version" ? Json{{"type", "integer"}, {"minimum", 1}} : Json{{"type", "string"}};
    }
    parameters.push_back(std::move(p));
  }
  if (request != nullptr && r.body.empty()) {
    for (int i = 0; i < request->field_count(); ++i) {
      const FieldDescriptor& f = *request->field(i);
      if (!UrlBindable(f) || std::find(r.fields.begin(), r.fields.end(), f.name()) != r.fields.end())
        continue;
      Json p = {{"name", f.name()}, {"in", "query"}, {"required", false}, {"schema", schemas.Parameter(f)}};
      Describe(p, ProtoComments().Of(f.full_name()));
      parameters.push_back(std::move(p));
    }
  }
  if (!parameters.empty()) op["parameters"] = std::move(parameters);
  if (request != nullptr && r.body == "*")
    op["requestBody"] = {
        {"required", false},  // an empty body is the request message with every field at its default
        {"content", {{"application/json", {{"schema", {{"$ref", Ref(schemas.Message(*request))}}}}}}}};

  // The answer's schema: the route's own, else the RPC's response message; an event stream carries it in each
  // event's data.
  std::string answer = r.answer_schema;
  if (answer.empty() && r.rpc != nullptr) answer = schemas.Message(*r.rpc->output_type());
  if (!answer.empty() && !schemas.Has(answer))  // a message of the proto named by a route beside it
    if (const Descriptor* d =
            google::protobuf::DescriptorPool::generated_pool()->FindMessageTypeByName(answer))
      schemas.Message(*d);
  if (!answer.empty() && !schemas.Has(answer))
    return Status(StatusCode::kInternal,
                  fmt::format("the route {} {} answers {}, which has no schema", r.method, r.path, answer));
  Json body;
  if (r.media_type == "text/event-stream") {
    body = {{"type", "string"},
            {"description",
             fmt::format("Server-Sent Events: each event's data is one {} in JSON; a last `event: error` "
                         "carries an Error body when the stream ends in one.",
                         answer)}};
  } else if (!answer.empty()) {
    body = {{"$ref", Ref(answer)}};
  } else if (r.media_type == "application/json") {
    body = {{"type", "object"}};
  } else {
    body = {{"type", "string"}};
  }
  Json responses = {{"200", {{"description", "OK"}, {"content", {{r.media_type, {{"schema", body}}}}}}}};
  for (const auto& [status, meaning] : r.other_answers)
    responses[std::to_string(status)] = {{"description", meaning},
                                         {"content", {{r.media_type, {{"schema", body}}}}}};
  responses["default"] = {{"description", "An error (README \"Errors\")"},
                          {"content", {{"application/json", {{"schema", {{"$ref", Ref("Error")}}}}}}}};
  op["responses"] = std::move(responses);
  Json security = Json::array();
  if (r.needs_caller) security.push_back({{"bearer", Json::array()}});
  if (r.takes_report_cookie) security.push_back({{"reportCookie", Json::array()}});
  op["security"] = std::move(security);
  return op;
}

}  // namespace

Result<std::string> OpenApiJson(const std::vector<RestRoute>& routes) {
  if (!ProtoComments().loaded())
    return Status(StatusCode::kInternal,
                  "calibration.proto's descriptor built into the server cannot be read");
  Schemas schemas;
  AddBesideSchemas(schemas);
  Json paths = Json::object();
  std::map<std::string, int> operation_ids;
  for (const RestRoute& r : routes) {
    auto op = Operation(r, schemas, operation_ids);
    if (!op.ok()) return op.status();
    std::string method = r.method;
    std::transform(method.begin(), method.end(), method.begin(),
                   [](unsigned char c) { return std::tolower(c); });
    Json& item = paths[r.path];
    if (item.contains(method))
      return Status(StatusCode::kInternal,
                    fmt::format("the route {} {} is declared twice", r.method, r.path));
    item[method] = *std::move(op);
  }
  const std::string service = ProtoComments().Of(CalibrationServiceDescriptor().full_name());
  Json doc = {
      {"openapi", "3.0.3"},
      {"info",
       {{"title", "astrocal-server"},
        {"version", kVersion},
        {"description",
         "The calibration service of strapdown astro-inertial units: stations stream a session's star epochs "
         "and IMU packets, the server solves it and stores each unit's calibration in versions. Bodies and "
         "answers are the Protobuf JSON mapping with the proto's field names; the server also reads the "
         "lowerCamelCase names, 64-bit integers as numbers and \"NaN\"/\"Infinity\", which the schemas, "
         "describing what it writes, do not list.\n\n" +
             service}}},
      {"servers", Json::array({{{"url", "/"}}})},
      {"paths", std::move(paths)},
      {"components",
       {{"schemas", schemas.Take()},
        {"securitySchemes",
         {{"bearer",
           {{"type", "http"},
            {"scheme", "bearer"},
            {"description",
             "A token of the server's auth.tokens (README \"Access\"); a server started without tokens takes "
             "every caller, and one with a client CA may take the client certificate instead."}}},
          {"reportCookie",
           {{"type", "apiKey"},
            {"in", "cookie"},
            {"name", kReportTokenCookie},
            {"description",
             "The report routes, and only they, take the token from this cookie when the request has no "
             "Authorization header (the console sets it for the one report it links)."}}}}}}},
  };
  return doc.dump(2, ' ', false, Json::error_handler_t::replace);
}

}  // namespace astrocal::server
