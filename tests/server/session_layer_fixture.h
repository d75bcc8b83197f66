// The session layer in process on the in-memory Storage, for the tests that drive it (session_layer_test,
// verdict_history_test): a manager started with given limits, opens and packets of scripted sessions.
#pragma once

#include <gtest/gtest.h>
#include <spdlog/spdlog.h>

#include "memory_storage.h"
#include "model_sessions.h"
#include "session_manager.h"

namespace astrocal::server {

// The session layer without a tokens file: every caller is the anonymous admin (auth_test covers the roles).
const Caller kCaller = AnonymousCaller();

using testing::MakeScriptedSession;
using testing::ScriptedSession;

class SessionLayer : public ::testing::Test {
 protected:
  SessionLayer() { spdlog::set_level(spdlog::level::warn); }
  void Start(Limits limits = {}, AcceptanceLimits acceptance = {}) {
    ServerConfig config;
    config.limits = limits;
    config.acceptance = acceptance;
    manager_ = std::make_unique<SessionManager>(storage_, config, metrics_);
    ASSERT_TRUE(manager_->Recover().ok());
  }
  std::string Open(const ScriptedSession& s, const std::string& key, StatusCode expected = StatusCode::kOk) {
    v1::OpenSessionRequest req;
    *req.mutable_header() = s.header;
    req.set_session_key(key);
    auto r = manager_->Open(kCaller, req);
    EXPECT_EQ(r.status().code(), expected) << r.status().message();
    return r.ok() ? r->session_id() : "";
  }
  Status Send(const ScriptedSession& s, const std::string& id, size_t from, size_t to) {
    for (size_t i = from; i < to && i < s.packets.size(); ++i) {
      v1::IngestRequest p = s.packets[i];
      p.set_session_id(id);
      auto r = manager_->Ingest(kCaller, p);
      if (!r.ok()) return r.status();
    }
    return Status::Ok();
  }
  MemoryStorage storage_;
  Metrics metrics_;
  std::unique_ptr<SessionManager> manager_;
};

}  // namespace astrocal::server
