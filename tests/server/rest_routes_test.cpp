// The REST routes declared once (issue 26): the table read from the proto's google.api.http annotations
// against the routes the README documents, the template matching against std::regex on the pattern made for
// cpp-httplib, the binding of path and query into the request, and the rules the server refuses to route.
#include "rest_routes.h"

#include <google/protobuf/descriptor.pb.h>
#include <google/protobuf/text_format.h>
#include <gtest/gtest.h>

#include <regex>
#include <set>
#include <tuple>

#include "astrocal/v1/calibration.grpc.pb.h"
#include "google/api/annotations.pb.h"

namespace astrocal::server {
namespace {

const RestRoute* Find(const std::vector<RestRoute>& routes, const std::string& method,
                      const std::string& path) {
  for (const RestRoute& r : routes)
    if (r.method == method && r.path == path) return &r;
  return nullptr;
}

TEST(RestRoutes, TheAnnotationsGiveTheRoutesTheReadmeDocuments) {
  const auto routes = AnnotatedRoutes(CalibrationServiceDescriptor());
  ASSERT_TRUE(routes.ok()) << routes.status().message();
  // README "The service": method, path, the RPC it answers, whether the body is the request.
  const std::set<std::tuple<std::string, std::string, std::string, bool>> expected = {
      {"POST", "/v1/sessions", "OpenSession", true},
      {"POST", "/v1/sessions/{session_id}:ingest", "Ingest", true},
      {"POST", "/v1/sessions/{session_id}:finish", "FinishSession", true},
      {"POST", "/v1/sessions/{session_id}:cancel", "CancelSession", true},
      {"GET", "/v1/sessions/{session_id}:watch", "WatchSession", false},
      {"GET", "/v1/sessions/{session_id}", "GetSession", false},
      {"GET", "/v1/sessions/{session_id}/history", "GetSessionHistory", false},
      {"GET", "/v1/calibrations/{serial}", "GetCalibration", false},
      {"GET", "/v1/calibrations/{serial}/versions/{version}", "GetCalibration", false},
      {"GET", "/v1/calibrations/{serial}/versions", "ListCalibrations", false},
      {"GET", "/v1/sessions", "ListSessions", false},
      {"GET", "/v1/types/{unit_type}/statistics", "GetTypeStatistics", false},
  };
  std::set<std::tuple<std::string, std::string, std::string, bool>> got;
  for (const RestRoute& r : *routes) {
    ASSERT_NE(r.rpc, nullptr);
    got.emplace(r.method, r.path, r.rpc->name(), r.body == "*");
  }
  EXPECT_EQ(got, expected);
  EXPECT_EQ(routes->size(), expected.size());  // no route twice
  // Every RPC is served over REST too.
  const google::protobuf::ServiceDescriptor& service = CalibrationServiceDescriptor();
  for (int i = 0; i < service.method_count(); ++i) {
    bool routed = false;
    for (const RestRoute& r : *routes) routed = routed || r.rpc == service.method(i);
    EXPECT_TRUE(routed) << service.method(i)->name();
  }
  const RestRoute* version = Find(*routes, "GET", "/v1/calibrations/{serial}/versions/{version}");
  ASSERT_NE(version, nullptr);
  EXPECT_EQ(version->fields, (std::vector<std::string>{"serial", "version"}));
}

TEST(RestRoutes, ATemplateMatchesWhatItsPatternMatchesAndNoMore) {
  const std::vector<std::string> templates = {"/v1/sessions",
                                              "/v1/sessions/{session_id}",
                                              "/v1/sessions/{session_id}:ingest",
                                              "/v1/sessions:watch",
                                              "/v1/calibrations/{serial}/versions/{version}",
                                              "/v1/sessions/{id}/history",
                                              "/",
                                              "/metrics"};
  const std::vector<std::string> paths = {"/v1/sessions",
                                          "/v1/sessions/",
                                          "/v1/sessions/s-1",
                                          "/v1/sessions/s-1:ingest",
                                          "/v1/sessions/s-1:finish",
                                          "/v1/sessions:watch",
                                          "/v1/sessions/s-1/history",
                                          "/v1/sessions/s-1/history/x",
                                          "/v1/calibrations/U-1",
                                          "/v1/calibrations/U-1/versions/2",
                                          "/v1/calibrations/U-1/versions/",
                                          "/v1/calibrations/U:1/versions/2",
                                          "/",
                                          "",
                                          "/metrics",
                                          "/metricsx",
                                          "/v1/sessions/a.b_c-d",
                                          "/v1/sessions/s-1:ingestx",
                                          "/v1.sessions"};
  for (const std::string& t : templates) {
    const std::regex pattern(RoutePattern(t));
    for (const std::string& p : paths)
      EXPECT_EQ(MatchesTemplate(p, t), std::regex_match(p, pattern)) << t << " against " << p;
  }
  EXPECT_TRUE(MatchesTemplate("/v1/sessions/s-1:ingest", "/v1/sessions/{session_id}:ingest"));
  EXPECT_FALSE(MatchesTemplate("/v1/sessions/s-1:ingest", "/v1/sessions/{session_id}"));
  EXPECT_FALSE(MatchesTemplate("/v1/sessions/", "/v1/sessions/{session_id}"));
  EXPECT_EQ(RoutePattern("/v1/a.b/{x}:do"), R"(/v1/a\.b/([^/:]+):do)");
}

TEST(RestRoutes, PathAndQueryAreBoundIntoTheRequestAndBadOnesAreRefusedNamingThem) {
  const auto routes = AnnotatedRoutes(CalibrationServiceDescriptor());
  ASSERT_TRUE(routes.ok());
  const RestRoute& version = *Find(*routes, "GET", "/v1/calibrations/{serial}/versions/{version}");
  v1::GetCalibrationRequest get;
  ASSERT_TRUE(BindRequest(version, {"UNIT-7", "3"}, {}, &get).ok());
  EXPECT_EQ(get.serial(), "UNIT-7");
  EXPECT_EQ(get.version(), 3);
  v1::GetCalibrationRequest bad;
  Status st = BindRequest(version, {"UNIT-7", "three"}, {}, &bad);
  EXPECT_EQ(st.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("version in the path is \"three\""), std::string::npos) << st.message();

  const RestRoute& list = *Find(*routes, "GET", "/v1/sessions");
  v1::ListSessionsRequest q;
  ASSERT_TRUE(BindRequest(list, {},
                          {{"page_size", "5"}, {"state", "OPEN"}, {"serial", "U-1"}, {"page_token", "t"}}, &q)
                  .ok());
  EXPECT_EQ(q.page_size(), 5);
  EXPECT_EQ(q.state(), v1::OPEN);
  EXPECT_EQ(q.serial(), "U-1");
  EXPECT_EQ(q.page_token(), "t");
  const auto refusal = [&](const std::multimap<std::string, std::string>& query) {
    v1::ListSessionsRequest r;
    const Status s = BindRequest(list, {}, query, &r);
    EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
    return s.message();
  };
  EXPECT_NE(refusal({{"state", "SLEEPING"}}).find("OPEN, CALIBRATED, CANCELLED, ABANDONED, NEEDS_REPAIR"),
            std::string::npos);
  EXPECT_NE(refusal({{"state", "SESSION_STATE_UNSPECIFIED"}}).find("not one of"), std::string::npos);
  EXPECT_NE(refusal({{"page_size", "5x"}}).find("page_size is \"5x\": not a whole number"),
            std::string::npos);
  EXPECT_NE(refusal({{"page_size", "1"}, {"page_size", "2"}}).find("given more than once"),
            std::string::npos);
  const std::string unknown = refusal({{"colour", "red"}});
  EXPECT_NE(
      unknown.find("\"colour\" is not a query parameter of GET /v1/sessions (page_size, page_token, state, "
                   "serial)"),
      std::string::npos)
      << unknown;
  // A GET with a path field takes no query parameter by that name, nor any other the request lacks.
  const RestRoute& get_session = *Find(*routes, "GET", "/v1/sessions/{session_id}");
  v1::GetSessionRequest g;
  Status s = BindRequest(get_session, {"s-1"}, {{"session_id", "s-2"}}, &g);
  EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("(it takes none)"), std::string::npos) << s.message();

  // A body's session_id must be the path's; absent, it is the path's.
  const RestRoute& finish = *Find(*routes, "POST", "/v1/sessions/{session_id}:finish");
  v1::FinishSessionRequest f;
  ASSERT_TRUE(BindRequest(finish, {"s-1"}, {}, &f).ok());
  EXPECT_EQ(f.session_id(), "s-1");
  f.set_session_id("s-2");
  s = BindRequest(finish, {"s-1"}, {}, &f);
  EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("session_id \"s-2\" in the body is not the path's (\"s-1\")"), std::string::npos)
      << s.message();
  // A route with a body takes its fields from the body, not the query.
  v1::FinishSessionRequest h;
  EXPECT_TRUE(BindRequest(finish, {"s-1"}, {{"session_id", "s-9"}}, &h).ok());
  EXPECT_EQ(h.session_id(), "s-1");
}

// A service of its own, built at run time with one annotated RPC, to see which rules are refused.
Status RouteOfRule(const google::api::HttpRule& rule) {
  google::protobuf::FileDescriptorProto file;
  file.set_name("rules.proto");
  file.set_package("rules");
  file.set_syntax("proto3");
  file.add_dependency("google/api/annotations.proto");
  auto* m = file.add_message_type();
  m->set_name("Req");
  auto* f = m->add_field();
  f->set_name("name");
  f->set_number(1);
  f->set_type(google::protobuf::FieldDescriptorProto::TYPE_STRING);
  f->set_label(google::protobuf::FieldDescriptorProto::LABEL_OPTIONAL);
  auto* e = m->add_field();
  e->set_name("tags");
  e->set_number(2);
  e->set_type(google::protobuf::FieldDescriptorProto::TYPE_STRING);
  e->set_label(google::protobuf::FieldDescriptorProto::LABEL_REPEATED);
  auto* s = file.add_service();
  s->set_name("Rules");
  auto* rpc = s->add_method();
  rpc->set_name("Do");
  rpc->set_input_type(".rules.Req");
  rpc->set_output_type(".rules.Req");
  *rpc->mutable_options()->MutableExtension(google::api::http) = rule;
  google::protobuf::DescriptorPool pool(
      google::protobuf::DescriptorPool::generated_pool());  // its own each time
  const google::protobuf::FileDescriptor* built = pool.BuildFile(file);
  if (built == nullptr) return InvalidArgument("the test's proto does not build");
  return AnnotatedRoutes(*built->service(0)).status();
}

TEST(RestRoutes, RulesTheServerCannotRouteAreRefusedNamingTheRpc) {
  const auto refused = [](const std::string& text, const std::string& what) {
    google::api::HttpRule rule;
    EXPECT_TRUE(google::protobuf::TextFormat::ParseFromString(text, &rule)) << text;
    const Status st = RouteOfRule(rule);
    EXPECT_EQ(st.code(), StatusCode::kInvalidArgument) << text;
    EXPECT_NE(st.message().find("rules.Rules.Do"), std::string::npos) << st.message();
    EXPECT_NE(st.message().find(what), std::string::npos) << text << ": " << st.message();
  };
  refused(R"(get: "/v1/{name=shelves/*}")", "only {field}, one segment, is routed");
  refused(R"(get: "/v1/{shelf}")", "\"shelf\" of the path is not a string or integer field of rules.Req");
  refused(R"(get: "/v1/{tags}")", "\"tags\" of the path is not a string or integer field");
  refused(R"(post: "/v1/x" body: "name")", "only \"*\" (the request) or none is routed");
  refused(R"(custom {kind: "HEAD" path: "/v1/x"})", "no GET, POST, PUT, PATCH or DELETE path");
  refused(R"(get: "v1/x")", "does not start with '/'");
  refused(R"(get: "/v1/{name}/{name}")", "has the variable \"name\" twice");
  refused(R"(get: "/v1/x" response_body: "name")", "only the whole response is served");
  refused(R"(get: "/v1/x" additional_bindings {get: "/v1/x"})",
          "GET /v1/x is a route of this service already");
  refused(R"(get: "/v1/x" additional_bindings {get: "/v1/{name"})", "without its '}'");
  google::api::HttpRule fine;
  ASSERT_TRUE(google::protobuf::TextFormat::ParseFromString(R"(get: "/v1/{name}:look")", &fine));
  EXPECT_TRUE(RouteOfRule(fine).ok());
}

}  // namespace
}  // namespace astrocal::server
