// The OpenAPI description against a real server (issue 26): GET /openapi.json is the file the build wrote
// (astrocal-server --openapi); every operation in it is called here as a station, an MES client and the
// console call it, and each answer is checked against its described status, media type and schema (a
// validator of the schema subset the description uses, below); every route the server answers is in it (the
// routes its 404 lists, the methods its 405 allows), and the README documents the same routes, no more and no
// fewer. The description itself is validated against the OpenAPI 3.0 schema by
// tests/tools/validate_openapi.py (CTest OpenApi.TheDescriptionIsValidOpenApi).
#include <google/protobuf/util/json_util.h>
#include <gtest/gtest.h>

#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <regex>
#include <set>
#include <sstream>

#include "server_process.h"
#include "station_fixture.h"
// clang-format off
#include <httplib.h>
// clang-format on

namespace astrocal::testing {
namespace {

using nlohmann::json;

std::string ReadFile(const std::string& path) {
  std::ifstream in(path);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

// The errors of `value` against `schema`, in the part of OpenAPI 3.0's Schema Object the description uses:
// $ref, allOf, type, format int64/uint64, enum, properties, required, additionalProperties, items, minItems,
// maxItems, minimum. `where` is the JSON path of `value`, for the message.
void Check(const json& doc, const json& schema, const json& value, const std::string& where,
           std::vector<std::string>* errors) {
  const auto fail = [&](const std::string& what) { errors->push_back(where + ": " + what); };
  if (value.is_null() && schema.value("nullable", false)) return;  // OpenAPI 3.0's null
  if (schema.contains("$ref")) {
    const std::string ref = schema["$ref"];
    const std::string name = ref.substr(std::string("#/components/schemas/").size());
    if (!doc["components"]["schemas"].contains(name)) return fail("no schema " + ref);
    return Check(doc, doc["components"]["schemas"][name], value, where, errors);
  }
  for (const json& part : schema.value("allOf", json::array())) Check(doc, part, value, where, errors);
  const std::string type = schema.value("type", "");
  if (type == "object" && !value.is_object()) return fail("not an object: " + value.dump());
  if (type == "array" && !value.is_array()) return fail("not an array: " + value.dump());
  if (type == "string" && !value.is_string()) return fail("not a string: " + value.dump());
  if (type == "integer" && !value.is_number_integer()) return fail("not an integer: " + value.dump());
  if (type == "number" && !value.is_number()) return fail("not a number: " + value.dump());
  if (type == "boolean" && !value.is_boolean()) return fail("not a boolean: " + value.dump());
  const std::string format = schema.value("format", "");
  if ((format == "int64" || format == "uint64") && value.is_string() &&
      !std::regex_match(value.get<std::string>(), std::regex(format == "int64" ? "-?[0-9]+" : "[0-9]+")))
    fail("not a " + format + " in a string: " + value.dump());
  if (schema.contains("enum") &&
      std::find(schema["enum"].begin(), schema["enum"].end(), value) == schema["enum"].end())
    fail("not one of " + schema["enum"].dump() + ": " + value.dump());
  if (schema.contains("minimum") && value.is_number() &&
      value.get<double>() < schema["minimum"].get<double>())
    fail("below the minimum: " + value.dump());
  if (value.is_object()) {
    const json properties = schema.value("properties", json::object());
    for (const auto& [key, v] : value.items()) {
      if (properties.contains(key))
        Check(doc, properties[key], v, where + "." + key, errors);
      else if (schema.value("additionalProperties", json(true)) == json(false))
        fail("an undescribed key " + key);
    }
    for (const json& key : schema.value("required", json::array()))
      if (!value.contains(key.get<std::string>())) fail("no " + key.get<std::string>());
  }
  if (value.is_array()) {
    if (schema.contains("minItems") && value.size() < schema["minItems"].get<size_t>()) fail("too few items");
    if (schema.contains("maxItems") && value.size() > schema["maxItems"].get<size_t>())
      fail("too many items");
    if (schema.contains("items"))
      for (size_t i = 0; i < value.size(); ++i)
        Check(doc, schema["items"], value[i], where + "[" + std::to_string(i) + "]", errors);
  }
}

// The calls of the test, by operation: each answer checked against the operation's description.
class Described {
 public:
  explicit Described(json doc) : doc_(std::move(doc)) {}

  // The answer `res` of `method` on the route `path_template` has the status given and, when it is 200, the
  // described media type and (JSON) a body of the described schema; an error answer has the Error schema.
  void Answered(const std::string& method, const std::string& path_template, const httplib::Result& res,
                int status = 200) {
    SCOPED_TRACE(method + " " + path_template);
    ASSERT_TRUE(res);
    ASSERT_EQ(res->status, status) << res->body.substr(0, 400);
    std::string m = method;
    std::transform(m.begin(), m.end(), m.begin(), [](unsigned char c) { return std::tolower(c); });
    const json& paths = doc_.at("paths");  // read only (at): nothing is added to the description
    ASSERT_TRUE(paths.contains(path_template)) << "not described";
    ASSERT_TRUE(paths.at(path_template).contains(m)) << "not described";
    const json& responses = paths.at(path_template).at(m).at("responses");
    const json& response = responses.contains(std::to_string(status)) ? responses.at(std::to_string(status))
                                                                      : responses.at("default");
    const json& contents = response["content"];  // one media type to an answer
    const std::string media = contents.begin().key();
    const json& content = contents.begin().value();
    EXPECT_EQ(res->get_header_value("Content-Type").rfind(media, 0), 0u)
        << res->get_header_value("Content-Type") << " is not " << media;
    if (media == "application/json") CheckBody(content["schema"], res->body);
    if (status == 200) answered_.insert(method + " " + path_template);
  }

  // An event stream's first event: its data against the schema its route names (Server-Sent Events of one
  // message each).
  void FirstEvent(const std::string& path_template, const std::string& data, const std::string& schema) {
    SCOPED_TRACE("GET " + path_template);
    const json& doc = doc_;  // read only: nothing is added to the description
    const std::string described = doc.at("paths")
                                      .at(path_template)
                                      .at("get")
                                      .at("responses")
                                      .at("200")
                                      .at("content")
                                      .at("text/event-stream")
                                      .at("schema")
                                      .value("description", "");
    EXPECT_NE(described.find("each event's data is one " + schema), std::string::npos) << described;
    CheckBody(json{{"$ref", "#/components/schemas/" + schema}}, data);
    answered_.insert("GET " + path_template);
  }

  void CheckBody(const json& schema, const std::string& body) {
    const json value = json::parse(body, nullptr, false);
    ASSERT_FALSE(value.is_discarded()) << "not JSON: " << body.substr(0, 200);
    std::vector<std::string> errors;
    Check(doc_, schema, value, "$", &errors);
    for (const std::string& e : errors) ADD_FAILURE() << e;
  }

  // Every operation of the description, as "METHOD /template".
  std::set<std::string> Operations() const {
    std::set<std::string> out;
    for (const auto& [path, item] : doc_["paths"].items())
      for (const auto& [method, op] : item.items()) {
        std::string m = method;
        std::transform(m.begin(), m.end(), m.begin(), [](unsigned char c) { return std::toupper(c); });
        out.insert(m + " " + path);
      }
    return out;
  }
  const std::set<std::string>& answered() const { return answered_; }
  const json& doc() const { return doc_; }

 private:
  json doc_;
  std::set<std::string> answered_;
};

// The first event of a Server-Sent Events stream (its data), or "" when none came within the read timeout.
std::string FirstEventData(httplib::Client& http, const std::string& path, std::string* content_type) {
  std::string buffer, data;
  http.Get(
      path, httplib::Headers{{"Accept", "text/event-stream"}},
      [&](const httplib::Response& res) {
        *content_type = res.get_header_value("Content-Type");
        return res.status == 200;
      },
      [&](const char* bytes, size_t n) {
        buffer.append(bytes, n);
        for (size_t end; (end = buffer.find("\n\n")) != std::string::npos;) {
          const std::string block = buffer.substr(0, end);
          buffer.erase(0, end + 2);
          if (block.rfind("data: ", 0) == 0) {
            data = block.substr(6);
            return false;  // one is enough
          }
        }
        return true;
      });
  return data;
}

std::string JsonOf(const google::protobuf::Message& m) {
  google::protobuf::util::JsonPrintOptions options;
  options.preserve_proto_field_names = true;
  std::string out;
  EXPECT_TRUE(google::protobuf::util::MessageToJsonString(m, &out, options).ok());
  return out;
}

TEST(OpenApiApi, EveryDescribedRouteIsAnsweredAsDescribedAndNoOther) {
  ServerProcess server({.db = (TestTempDir() / "openapi.db").string()});
  ASSERT_TRUE(server.ok());
  httplib::Client http("127.0.0.1", server.http_port());
  http.set_read_timeout(30, 0);

  // The description served is the one the build wrote.
  auto res = http.Get("/openapi.json");
  ASSERT_TRUE(res);
  ASSERT_EQ(res->status, 200);
  const json built = json::parse(ReadFile(ASTROCAL_OPENAPI_JSON), nullptr, false);
  ASSERT_FALSE(built.is_discarded()) << ASTROCAL_OPENAPI_JSON;
  EXPECT_EQ(json::parse(res->body), built);
  Described d(built);
  d.Answered("GET", "/openapi.json", res);
  d.Answered("GET", "/", http.Get("/"));
  d.Answered("GET", "/healthz", http.Get("/healthz"));

  // A station's session over REST: open, every packet, its progress, its history, the list, the watches.
  Station s = MakeStation(sim::Scenario::kPaper, 3, "UNIT-OAS", 20000);
  s.file.device.unit_type = "OAS type";  // (its type's statistics below)
  res = http.Post("/v1/sessions", JsonOf(OpenRequest(s, "oas-1")), "application/json");
  d.Answered("POST", "/v1/sessions", res);
  ASSERT_TRUE(res && res->status == 200);
  const std::string id = json::parse(res->body)["session_id"];
  for (const v1::IngestRequest& p : s.packets)
    d.Answered("POST", "/v1/sessions/{session_id}:ingest",
               http.Post("/v1/sessions/" + id + ":ingest", JsonOf(p), "application/json"));
  d.Answered("GET", "/v1/sessions/{session_id}", http.Get("/v1/sessions/" + id));
  d.Answered("GET", "/v1/sessions/{session_id}/history", http.Get("/v1/sessions/" + id + "/history"));
  res = http.Get("/v1/sessions?state=OPEN&serial=UNIT-OAS&page_size=10");
  d.Answered("GET", "/v1/sessions", res);
  ASSERT_TRUE(res && res->status == 200);
  EXPECT_EQ(json::parse(res->body)["sessions"][0]["session_id"], id);
  std::string type;
  const std::string one = FirstEventData(http, "/v1/sessions/" + id + ":watch", &type);
  EXPECT_EQ(type.rfind("text/event-stream", 0), 0u) << type;
  d.FirstEvent("/v1/sessions/{session_id}:watch", one, "astrocal.v1.Progress");
  const std::string any = FirstEventData(http, "/v1/sessions:watch", &type);
  EXPECT_EQ(type.rfind("text/event-stream", 0), 0u) << type;
  d.FirstEvent("/v1/sessions:watch", any, "astrocal.v1.Progress");

  // Its calibration, as the line's MES reads it, and the reports.
  d.Answered("POST", "/v1/sessions/{session_id}:finish",
             http.Post("/v1/sessions/" + id + ":finish", "", "application/json"));
  d.Answered("GET", "/v1/calibrations/{serial}", http.Get("/v1/calibrations/UNIT-OAS"));
  d.Answered("GET", "/v1/calibrations/{serial}/versions/{version}",
             http.Get("/v1/calibrations/UNIT-OAS/versions/1"));
  d.Answered("GET", "/v1/calibrations/{serial}/versions", http.Get("/v1/calibrations/UNIT-OAS/versions"));
  d.Answered("GET", "/v1/types/{unit_type}/statistics", http.Get("/v1/types/OAS%20type/statistics"));
  d.Answered("GET", "/v1/calibrations/{serial}/report", http.Get("/v1/calibrations/UNIT-OAS/report"));
  d.Answered("GET", "/v1/calibrations/{serial}/versions/{version}/report",
             http.Get("/v1/calibrations/UNIT-OAS/versions/1/report"));
  d.Answered("GET", "/metrics", http.Get("/metrics"));

  // A second session, cancelled.
  res = http.Post("/v1/sessions", JsonOf(OpenRequest(s, "oas-2")), "application/json");
  ASSERT_TRUE(res && res->status == 200);
  const std::string second = json::parse(res->body)["session_id"];
  d.Answered("POST", "/v1/sessions/{session_id}:cancel",
             http.Post("/v1/sessions/" + second + ":cancel", R"({"reason": "the stand was bumped"})",
                       "application/json"));

  // Errors have the Error schema.
  d.Answered("GET", "/v1/sessions/{session_id}", http.Get("/v1/sessions/s-nobody"), 404);
  d.Answered("GET", "/v1/sessions", http.Get("/v1/sessions?state=SLEEPING"), 400);
  res = http.Post("/v1/sessions", R"({"header": 5})", "application/json");
  d.Answered("POST", "/v1/sessions", res, 400);
  ASSERT_TRUE(res && res->status == 400);
  // A field's fault names the field (google.rpc.BadRequest), as a query's does.
  EXPECT_EQ(json::parse(res->body)["error"]["details"][0]["fieldViolations"][0]["field"], "header")
      << res->body;
  res = http.Get("/v1/sessions?page_size=many");
  ASSERT_TRUE(res && res->status == 400);
  EXPECT_EQ(json::parse(res->body)["error"]["details"][0]["fieldViolations"][0]["field"], "page_size")
      << res->body;
  res = http.Get("/v1/calibrations/UNIT-OAS/versions/0");  // a path's fault names its field too
  ASSERT_TRUE(res && res->status == 400);
  EXPECT_EQ(json::parse(res->body)["error"]["details"][0]["fieldViolations"][0]["field"], "version")
      << res->body;

  // Every operation described was answered here.
  EXPECT_EQ(d.answered(), d.Operations());

  // And the server answers no route that is not described: the routes its 404 lists are the description's,
  // and a method a path does not have is 405 with the described ones allowed.
  res = http.Get("/v1/stands");
  ASSERT_TRUE(res);
  ASSERT_EQ(res->status, 404);
  const std::string message = json::parse(res->body)["error"]["message"];
  const size_t list = message.find("the routes are ");
  ASSERT_NE(list, std::string::npos) << message;
  std::set<std::string> listed;
  std::stringstream routes(message.substr(list + 15));
  for (std::string r; std::getline(routes, r, ',');) listed.insert(r.substr(r.find_first_not_of(' ')));
  EXPECT_EQ(listed, d.Operations());
  std::map<std::string, std::set<std::string>> methods;
  for (const std::string& op : d.Operations())
    methods[op.substr(op.find(' ') + 1)].insert(op.substr(0, op.find(' ')));
  for (const auto& [path_template, allowed] : methods) {
    const std::string path = std::regex_replace(path_template, std::regex(R"(\{version\})"), "1");
    const std::string filled = std::regex_replace(path, std::regex(R"(\{[a-z_]+\})"), "x-1");
    auto r = http.Delete(filled);
    ASSERT_TRUE(r) << filled;
    EXPECT_EQ(r->status, 405) << filled;
    std::set<std::string> allow;
    std::stringstream header(r->get_header_value("Allow"));
    for (std::string m; std::getline(header, m, ',');) allow.insert(m.substr(m.find_first_not_of(' ')));
    EXPECT_EQ(allow, allowed) << filled;
  }

  // The README's routes are the described ones.
  const std::string readme = ReadFile(std::string(ASTROCAL_SOURCE_DIR) + "/README.md");
  std::set<std::string> documented;
  const std::regex route(R"(\b(GET|POST|PUT|PATCH|DELETE) (/[^ `|),]*))");
  for (auto it = std::sregex_iterator(readme.begin(), readme.end(), route); it != std::sregex_iterator();
       ++it)
    documented.insert((*it)[1].str() + " " + (*it)[2].str());
  EXPECT_EQ(documented, d.Operations());
}

}  // namespace
}  // namespace astrocal::testing
