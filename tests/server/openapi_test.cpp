// The OpenAPI description (issue 26) in process: every route of the proto's annotations (walked here from the
// descriptors, additional bindings too) is in it with its path parameters, query parameters and body; every
// $ref resolves; the JSON mapping's shapes (64-bit integers as strings, enums by name, repeated as arrays);
// the descriptions are the proto's comments (read here from calibration.proto's text, not from protoc's
// source info); and a route without a description stops the server's start. The live checks (every described
// route answered, its answers against their schemas, the README's routes) are
// tests/server/openapi_api_test.cpp.
#include "openapi.h"

#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>
#include <set>
#include <sstream>

#include "astrocal/v1/calibration.pb.h"
#include "google/api/annotations.pb.h"

namespace astrocal::server {
namespace {

using nlohmann::json;

json Description() {
  auto routes = ServedRoutes();
  EXPECT_TRUE(routes.ok()) << routes.status().message();
  if (!routes.ok()) return json::object();
  auto text = OpenApiJson(*routes);
  EXPECT_TRUE(text.ok()) << text.status().message();
  return json::parse(text.ok() ? *text : std::string("{}"));
}

// Every "$ref" under `node`.
void Refs(const json& node, std::vector<std::string>* out) {
  if (node.is_object()) {
    for (const auto& [key, value] : node.items()) {
      if (key == "$ref" && value.is_string()) out->push_back(value);
      Refs(value, out);
    }
  } else if (node.is_array()) {
    for (const json& v : node) Refs(v, out);
  }
}

std::string MethodOf(const google::api::HttpRule& rule, std::string* path) {
  if (!rule.get().empty()) return *path = rule.get(), "get";
  if (!rule.post().empty()) return *path = rule.post(), "post";
  if (!rule.put().empty()) return *path = rule.put(), "put";
  if (!rule.patch().empty()) return *path = rule.patch(), "patch";
  if (!rule.delete_().empty()) return *path = rule.delete_(), "delete";
  return "";
}

TEST(OpenApi, EveryAnnotatedRpcIsAnOperationWithItsParametersAndBody) {
  const json doc = Description();
  ASSERT_EQ(doc.value("openapi", ""), "3.0.3");
  const google::protobuf::ServiceDescriptor& service = *v1::Calibration::descriptor()->file()->service(0);
  int bindings = 0;
  for (int i = 0; i < service.method_count(); ++i) {
    const google::protobuf::MethodDescriptor& rpc = *service.method(i);
    ASSERT_TRUE(rpc.options().HasExtension(google::api::http)) << rpc.name();
    const google::api::HttpRule& rule = rpc.options().GetExtension(google::api::http);
    std::vector<const google::api::HttpRule*> rules = {&rule};
    for (const auto& more : rule.additional_bindings()) rules.push_back(&more);
    for (const google::api::HttpRule* r : rules) {
      ++bindings;
      std::string path;
      const std::string method = MethodOf(*r, &path);
      SCOPED_TRACE(method + " " + path);
      ASSERT_TRUE(doc["paths"].contains(path));
      ASSERT_TRUE(doc["paths"][path].contains(method));
      const json& op = doc["paths"][path][method];
      EXPECT_EQ(op["operationId"].get<std::string>().rfind("CalibrationService_" + rpc.name(), 0), 0u);
      // Each {variable} of the template is a required path parameter; a GET's other fields are its query.
      std::set<std::string> in_path, in_query;
      for (const json& p : op.value("parameters", json::array())) {
        (p["in"] == "path" ? in_path : in_query).insert(p["name"].get<std::string>());
        if (p["in"] == "path") {
          EXPECT_TRUE(p["required"].get<bool>());
        }
      }
      std::set<std::string> variables;
      const std::regex variable(R"(\{([a-z_]+)\})");
      for (auto it = std::sregex_iterator(path.begin(), path.end(), variable); it != std::sregex_iterator();
           ++it)
        variables.insert((*it)[1]);
      EXPECT_EQ(in_path, variables);
      if (r->body() == "*") {
        EXPECT_TRUE(in_query.empty());
        EXPECT_EQ(op["requestBody"]["content"]["application/json"]["schema"]["$ref"],
                  "#/components/schemas/" + rpc.input_type()->full_name());
      } else {
        EXPECT_FALSE(op.contains("requestBody"));
        std::set<std::string> others;
        for (int f = 0; f < rpc.input_type()->field_count(); ++f)
          if (!variables.contains(rpc.input_type()->field(f)->name()))
            others.insert(rpc.input_type()->field(f)->name());
        EXPECT_EQ(in_query, others);
      }
      EXPECT_TRUE(op["responses"].contains("200"));
      EXPECT_EQ(op["responses"]["default"]["content"]["application/json"]["schema"]["$ref"],
                "#/components/schemas/Error");
      EXPECT_EQ(op["security"], json::parse(R"([{"bearer": []}])"));
    }
  }
  // The REST answers of a calibration are its document, described from the proto's rendering options
  // (issue 26): the message's own schema, with matrices as 3 rows of 3 numbers; a watch is an event stream.
  EXPECT_EQ(doc["paths"]["/v1/calibrations/{serial}"]["get"]["responses"]["200"]["content"]
               ["application/json"]["schema"]["$ref"],
            "#/components/schemas/astrocal.v1.Calibration");
  const json& calibration = doc["components"]["schemas"]["astrocal.v1.Calibration"]["properties"];
  const json row = {{"type", "array"},
                    {"items", {{"type", "number"}, {"format", "double"}}},
                    {"minItems", 3},
                    {"maxItems", 3}};
  const json& p_beta = calibration["P_beta_rad2"];
  EXPECT_EQ(p_beta["type"], "array");
  EXPECT_EQ(p_beta["nullable"], true);  // a matrix a calibration stored before it was kept has not
  EXPECT_EQ(p_beta["minItems"], 3);
  EXPECT_EQ(p_beta["maxItems"], 3);
  EXPECT_EQ(p_beta["items"], row) << p_beta.dump();
  EXPECT_EQ(calibration["P_mfa_rad2"]["items"]["items"], row);    // a list of matrices
  EXPECT_EQ(calibration["beta_deg"]["items"]["type"], "number");  // a vector stays flat
  EXPECT_EQ(calibration["paper"]["nullable"], true);              // null when it was not made
  EXPECT_FALSE(calibration["model_check"].contains("nullable"));  // left out when there is none
  EXPECT_EQ(calibration["imu_samples"]["type"], "integer");       // a count, as a number
  EXPECT_FALSE(calibration.contains("calibration_json"));         // gRPC's copy of the document only
  EXPECT_EQ(doc["components"]["schemas"]["astrocal.v1.Acceptance"]["properties"]["sigma_total_arcsec"]
               ["items"]["nullable"],
            true);  // null: no limit for that angle
  EXPECT_EQ(doc["paths"]["/v1/calibrations/{serial}/versions"]["get"]["responses"]["200"]["content"]
               ["application/json"]["schema"]["$ref"],
            "#/components/schemas/astrocal.v1.ListCalibrationsResponse");
  EXPECT_TRUE(doc["paths"]["/v1/sessions/{session_id}:watch"]["get"]["responses"]["200"]["content"].contains(
      "text/event-stream"));
  // And no operation that is neither an annotation nor a route beside the proto.
  size_t operations = 0;
  for (const auto& [path, item] : doc["paths"].items()) operations += item.size();
  EXPECT_EQ(operations, static_cast<size_t>(bindings) + BesideRoutes().size());
}

TEST(OpenApi, EveryReferenceResolvesAndTheJsonMappingsShapesAreDescribed) {
  const json doc = Description();
  std::vector<std::string> refs;
  Refs(doc, &refs);
  ASSERT_GT(refs.size(), 50u);
  for (const std::string& ref : refs) {
    ASSERT_EQ(ref.rfind("#/components/schemas/", 0), 0u) << ref;
    EXPECT_TRUE(doc["components"]["schemas"].contains(ref.substr(21))) << ref;
  }
  const json& schemas = doc["components"]["schemas"];
  // Every message reached from a route, with every one of its fields (by its proto name).
  for (const google::protobuf::Descriptor* d :
       {v1::OpenSessionRequest::descriptor(), v1::IngestRequest::descriptor(), v1::Progress::descriptor(),
        v1::ListSessionsResponse::descriptor(), v1::SessionHistory::descriptor()}) {
    ASSERT_TRUE(schemas.contains(d->full_name())) << d->full_name();
    const json& s = schemas[d->full_name()];
    EXPECT_EQ(s["properties"].size(), static_cast<size_t>(d->field_count())) << d->full_name();
    EXPECT_EQ(s["additionalProperties"], false);
  }
  // 64-bit integers are strings in the proto3 JSON mapping; 32-bit ones numbers; repeated ones arrays.
  const json& ack = schemas["astrocal.v1.IngestResponse"]["properties"];
  EXPECT_EQ(ack["acknowledged_sequence"]["type"], "string");
  EXPECT_EQ(ack["acknowledged_sequence"]["format"], "int64");
  const json& calibration = schemas["astrocal.v1.Calibration"]["properties"];
  EXPECT_EQ(calibration["version"]["type"], "integer");
  EXPECT_EQ(calibration["beta_deg"]["type"], "array");
  EXPECT_EQ(calibration["beta_deg"]["items"]["type"], "number");
  // An enum by its names, as the descriptor has them; a query parameter without the zero value.
  json names = json::array();
  for (int i = 0; i < v1::SessionState_descriptor()->value_count(); ++i)
    names.push_back(v1::SessionState_descriptor()->value(i)->name());
  EXPECT_EQ(schemas["astrocal.v1.SessionState"]["enum"], names);
  for (const json& p : doc["paths"]["/v1/sessions"]["get"]["parameters"])
    if (p["name"] == "state") {
      names.erase(names.begin());
      EXPECT_EQ(p["schema"]["enum"], names);
    }
  // A proto3 optional says so.
  EXPECT_NE(schemas["astrocal.v1.Star"]["properties"]["sigma_rad"].value("description", "").find("Optional"),
            std::string::npos);
}

// The comment above `rpc <name>(` in calibration.proto's text, its lines joined.
std::string CommentAbove(const std::string& proto_text, const std::string& rpc) {
  std::istringstream in(proto_text);
  std::vector<std::string> lines;
  for (std::string line; std::getline(in, line);) lines.push_back(line);
  for (size_t i = 0; i < lines.size(); ++i) {
    if (lines[i].find("rpc " + rpc + "(") == std::string::npos) continue;
    std::vector<std::string> comment;
    for (size_t j = i; j-- > 0;) {
      const size_t slash = lines[j].find("// ");
      if (slash == std::string::npos) break;
      comment.insert(comment.begin(), lines[j].substr(slash + 3));
    }
    std::string out;
    for (const std::string& c : comment) out += (out.empty() ? "" : " ") + c;
    return out;
  }
  return "";
}

TEST(OpenApi, TheDescriptionsAreTheProtosComments) {
  std::ifstream in(std::string(ASTROCAL_SOURCE_DIR) + "/proto/astrocal/v1/calibration.proto");
  ASSERT_TRUE(in) << "calibration.proto";
  std::stringstream text;
  text << in.rdbuf();
  const json doc = Description();
  const std::vector<std::tuple<std::string, std::string, std::string>> rpcs = {
      {"OpenSession", "/v1/sessions", "post"},
      {"Ingest", "/v1/sessions/{session_id}:ingest", "post"},
      {"ListSessions", "/v1/sessions", "get"},
      {"GetCalibration", "/v1/calibrations/{serial}/versions/{version}", "get"}};
  for (const auto& [rpc, path, method] : rpcs) {
    const std::string comment = CommentAbove(text.str(), rpc);
    ASSERT_GT(comment.size(), 20u) << rpc;
    EXPECT_EQ(doc["paths"][path][method]["description"], comment) << rpc;
    const std::string summary = doc["paths"][path][method]["summary"];
    EXPECT_EQ(comment.rfind(summary, 0), 0u) << rpc;  // its first sentence
    EXPECT_EQ(summary.back(), '.') << rpc;
  }
  // A field's trailing comment.
  EXPECT_EQ(
      doc["components"]["schemas"]["astrocal.v1.OpenSessionResponse"]["properties"]["created"]["description"],
      "false when the key was already known");
  // The routes beside the proto: their summaries, and no token for the page, the health and this.
  EXPECT_EQ(doc["paths"]["/openapi.json"]["get"]["security"], json::array());
  EXPECT_EQ(doc["paths"]["/healthz"]["get"]["security"], json::array());
  EXPECT_EQ(doc["paths"]["/metrics"]["get"]["security"], json::parse(R"([{"bearer": []}])"));
  EXPECT_TRUE(doc["paths"]["/"]["get"]["responses"]["200"]["content"].contains("text/html"));
  // A report takes the bearer token or its cookie; a version in a path is 1 or more.
  EXPECT_EQ(doc["paths"]["/v1/calibrations/{serial}/report"]["get"]["security"],
            json::parse(R"([{"bearer": []}, {"reportCookie": []}])"));
  for (const json& p : doc["paths"]["/v1/calibrations/{serial}/versions/{version}"]["get"]["parameters"])
    if (p["name"] == "version") {
      EXPECT_EQ(p["schema"]["minimum"], 1);
    }
}

TEST(OpenApi, ARouteWithoutADescriptionOrASchemaStopsTheStart) {
  auto routes = ServedRoutes();
  ASSERT_TRUE(routes.ok());
  std::vector<RestRoute> with_undeclared = *routes;
  with_undeclared.push_back(BesideRoute("GET", "/v1/stands"));  // not in BesideRoutes: no summary
  auto r = OpenApiJson(with_undeclared);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), StatusCode::kInternal);
  EXPECT_NE(r.status().message().find("GET /v1/stands has no description"), std::string::npos)
      << r.status().message();
  std::vector<RestRoute> unknown_answer = *routes;
  RestRoute healthz = BesideRoute("GET", "/healthz");
  healthz.path = "/v1/stands";
  healthz.answer_schema = "astrocal.v1.Stands";
  unknown_answer.push_back(healthz);
  r = OpenApiJson(unknown_answer);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("answers astrocal.v1.Stands, which has no schema"), std::string::npos)
      << r.status().message();
  std::vector<RestRoute> twice = *routes;
  twice.push_back(twice.front());
  r = OpenApiJson(twice);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("declared twice"), std::string::npos) << r.status().message();
}

}  // namespace
}  // namespace astrocal::server
