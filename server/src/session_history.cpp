// A session's estimates over its course (SPEC §17, issue 25; GetSessionHistory, GET
// /v1/sessions/{id}/history): from memory while the server holds the session, else from its stored
// calibration document's "history".
#include <fmt/format.h>
#include <google/protobuf/util/json_util.h>

#include <nlohmann/json.hpp>

#include "session_manager.h"
#include "session_support.h"

namespace astrocal::server {

v1::SessionHistory SessionManager::HistoryOf(const Session& s) {
  v1::SessionHistory h;
  h.set_session_id(s.id());
  for (const LiveEstimate& e : s.history) ToProto(e, h.add_estimates());
  h.set_note(s.history_note);
  return h;
}

nlohmann::ordered_json SessionManager::HistoryJson(const Session& s) {
  v1::SessionHistory h = HistoryOf(s);
  h.clear_session_id();
  google::protobuf::util::JsonPrintOptions options;
  options.preserve_proto_field_names = true;
  std::string text;
  (void)google::protobuf::util::MessageToJsonString(h, &text, options);
  return nlohmann::ordered_json::parse(text, nullptr, false);
}

void SessionManager::HistoryAsync(const Caller& caller, const std::string& id,
                                  Reply<v1::SessionHistory> reply) {
  WithSession(
      caller, Action::kReadSession, id,
      [this, reply = std::move(reply)](Result<std::shared_ptr<Session>> found) mutable {
        if (!found.ok()) return reply(found.status());
        std::shared_ptr<Session> s = *found;
        Exclusive(s, [this, s, reply] {
          if (!s->history.empty() || s->record.state != kStateCalibrated) return reply(HistoryOf(*s));
          // Finished before this server started (or by another): its stored document has it.
          auto stored = storage_.GetCalibrationOfSession(s->id());
          if (!stored.ok())
            return reply(StorageFailure(stored.status(),
                                        "session " + s->id() + " is calibrated but its calibration", ""));
          v1::SessionHistory h;
          const auto body = nlohmann::json::parse(stored->body, nullptr, false);
          if (body.is_object() && body.contains("history") && body["history"].is_object()) {
            google::protobuf::util::JsonParseOptions options;
            options.ignore_unknown_fields = true;
            if (!google::protobuf::util::JsonStringToMessage(body["history"].dump(), &h, options).ok())
              h.set_note("the stored history could not be read (the database may be damaged)");
          } else {
            h.set_note(fmt::format("calibrated before histories were kept (version {} of unit {})",
                                   stored->version, stored->serial));
          }
          h.set_session_id(s->id());
          reply(std::move(h));
        });
      });
}

}  // namespace astrocal::server
