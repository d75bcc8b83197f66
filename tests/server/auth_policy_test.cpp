// The policy of issue 12 alone: the tokens file, the bearer header, the digest and the role table, each
// against a value written out by hand (the FIPS 180-2 vector, the table of the issue).
#include <gtest/gtest.h>

#include "auth.h"

namespace astrocal::server {
namespace {

TEST(Tokens, TheDigestIsSha256) {
  // FIPS 180-2, appendix B.1.
  EXPECT_EQ(Sha256Hex("abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
}

std::string File(const std::string& entries) {
  return R"({"tokens": [)" + entries + "]}";
}
std::string Entry(const std::string& name, const std::string& role, const std::string& token) {
  return R"({"name": ")" + name + R"(", "role": ")" + role + R"(", "sha256": ")" + Sha256Hex(token) + R"("})";
}

TEST(Tokens, AKnownBearerTokenNamesItsCallerAndRole) {
  auto r = TokenRegistry::Parse(
      File(Entry("line-3-station-1", "station", "s3cret-1") + "," + Entry("shift-lead", "operator", "op-2") +
           "," + Entry("root", "admin", "adm-3")),
      "tokens.json");
  ASSERT_TRUE(r.ok()) << r.status().message();
  auto c = (*r)->Authenticate("Bearer s3cret-1", "CN=station-1");
  ASSERT_TRUE(c.ok());
  EXPECT_EQ(c->token, "line-3-station-1");
  EXPECT_EQ(c->role, Role::kStation);
  EXPECT_EQ(c->certificate_subject, "CN=station-1");
  EXPECT_EQ((*r)->Authenticate("Bearer op-2", "")->role, Role::kOperator);
  EXPECT_EQ((*r)->Authenticate("Bearer adm-3", "")->role, Role::kAdmin);

  for (const char* bad : {"Bearer nope", "Bearer ", "bearer s3cret-1", "Basic czNjcmV0LTE=", "s3cret-1",
                          "Bearer s3cret-1 ", "Bearer s3cret-"}) {
    auto denied = (*r)->Authenticate(std::string_view(bad), "");
    EXPECT_EQ(denied.status().code(), StatusCode::kUnauthenticated) << bad;
  }
  auto none = (*r)->Authenticate(std::nullopt, "");
  EXPECT_EQ(none.status().code(), StatusCode::kUnauthenticated);
  EXPECT_NE(none.status().message().find("authorization: Bearer"), std::string::npos);
}

TEST(Tokens, AWrongFileSaysWhichEntryAndField) {
  const std::string digest(64, 'a');
  const struct {
    std::string text, says;
  } cases[] = {
      {"not json", "not JSON"},
      {R"({"token": []})", "wants an object"},
      {File(R"("x")"), "tokens[0] is not an object"},
      {File(R"({"name": "a", "role": "station"})"), "tokens[0].sha256 is missing"},
      {File(R"({"name": "a", "role": "pilot", "sha256": ")" + digest + R"("})"), "tokens[0].role"},
      {File(R"({"name": "a", "role": "station", "sha256": "abc"})"), "tokens[0].sha256 is not 64 hex"},
      {File(R"({"name": "", "role": "station", "sha256": ")" + digest + R"("})"), "tokens[0].name"},
      {File(R"({"name": "anonymous", "role": "admin", "sha256": ")" + digest + R"("})"), "tokens[0].name"},
      {File(R"({"name": "a", "role": "station", "sha256": ")" + digest + R"(", "token": "x"})"),
       "unknown key \"token\""},
      {File(Entry("a", "station", "t1") + "," + Entry("a", "operator", "t2")), "tokens[1]: the name \"a\""},
      {File(Entry("a", "station", "t1") + "," + Entry("b", "operator", "t1")), "tokens[1]: the same token"},
  };
  for (const auto& c : cases) {
    auto r = TokenRegistry::Parse(c.text, "/etc/astrocal/tokens.json");
    ASSERT_FALSE(r.ok()) << c.text;
    EXPECT_NE(r.status().message().find(c.says), std::string::npos) << r.status().message();
    EXPECT_NE(r.status().message().find("/etc/astrocal/tokens.json"), std::string::npos);
  }
}

TEST(Tokens, WithoutATokensFileEveryCallerIsTheAnonymousAdmin) {
  Authenticator none;
  EXPECT_FALSE(none.enabled());
  auto c = none.Authenticate(std::nullopt, "CN=bench");
  ASSERT_TRUE(c.ok());
  EXPECT_EQ(c->token, "anonymous");
  EXPECT_EQ(c->role, Role::kAdmin);
  EXPECT_EQ(c->certificate_subject, "CN=bench");
}

// The table of issue 12, written out: for each role, whether it may do each action on its own session, on
// another station's session, and where no session is concerned.
TEST(Policy, TheRoleTableOfTheIssue) {
  const Caller station{"line-3-station-1", "", Role::kStation};
  const Caller op{"shift-lead", "", Role::kOperator};
  const Caller admin{"root", "", Role::kAdmin};
  const std::string own = "line-3-station-1", other = "line-3-station-2", legacy;
  enum On { kNone, kOwn, kOther, kLegacy };
  const struct {
    Action action;
    On on;
    bool station, op, admin;
  } table[] = {
      {Action::kOpenSession, kNone, true, false, true},  // a new key
      {Action::kOpenSession, kOwn, true, false, true},   // a known key: a retry
      {Action::kOpenSession, kOther, false, false, true},
      {Action::kIngest, kOwn, true, false, true},
      {Action::kIngest, kOther, false, false, true},
      {Action::kIngest, kLegacy, false, false, true},  // a session stored before tokens
      {Action::kFinish, kOwn, true, false, true},
      {Action::kFinish, kOther, false, false, true},
      {Action::kCancel, kOwn, true, false, true},
      {Action::kCancel, kOther, false, false, true},
      {Action::kReadSession, kOwn, true, true, true},
      {Action::kReadSession, kOther, false, true, true},
      {Action::kListSessions, kNone, true, true, true},
      {Action::kReadCalibrations, kNone, false, true, true},
      {Action::kReadMetrics, kNone, false, true, true},
  };
  for (const auto& row : table) {
    const std::string* owner = row.on == kNone    ? nullptr
                               : row.on == kOwn   ? &own
                               : row.on == kOther ? &other
                                                  : &legacy;
    SCOPED_TRACE(std::string(ActionName(row.action)) + " on " + std::to_string(row.on));
    for (const auto& [caller, allowed] :
         {std::pair{station, row.station}, std::pair{op, row.op}, std::pair{admin, row.admin}}) {
      const Status st = Permit(caller, row.action, owner);
      EXPECT_EQ(st.ok(), allowed) << RoleName(caller.role) << ": " << st.message();
      if (!st.ok()) {
        EXPECT_EQ(st.code(), StatusCode::kPermissionDenied);
        EXPECT_NE(st.message().find(caller.token), std::string::npos) << st.message();
      }
    }
  }
  EXPECT_TRUE(MaySee(station, own));
  EXPECT_FALSE(MaySee(station, other));
  EXPECT_FALSE(MaySee(station, legacy));
  EXPECT_TRUE(MaySee(op, other));
  EXPECT_TRUE(MaySee(admin, legacy));
}

}  // namespace
}  // namespace astrocal::server
