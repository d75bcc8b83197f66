// A session's estimates over its course (SPEC §17, issue 25; GetSessionHistory, GET
// /v1/sessions/{id}/history): from memory while the server holds the session, else from its stored
// calibration's history.
#include <fmt/format.h>

#include "session_manager.h"
#include "session_support.h"

namespace astrocal::server {

v1::SessionHistory SessionManager::HistoryOf(const Session& s) {
  v1::SessionHistory h;
  h.set_session_id(s.id());
  std::lock_guard<std::mutex> lock(s.history_mutex);
  for (const v1::Estimate& e : s.history) *h.add_estimates() = e;
  h.set_note(s.history_note);
  if (s.history.empty() && s.history_note.empty())
    h.set_note(
        "no estimate is kept for this session on this server: its condition has not held yet, it ended "
        "without a calibration before this server started, or another server holds it");
  return h;
}

void SessionManager::HistoryAsync(const Caller& caller, const std::string& id,
                                  Reply<v1::SessionHistory> reply) {
  WithSession(caller, Action::kReadSession, id,
              [this, reply = std::move(reply)](Result<std::shared_ptr<Session>> found) mutable {
                if (!found.ok()) return reply(found.status());
                std::shared_ptr<Session> s = *found;
                // Read without the session's strand (under its history's leaf lock): a history read never
                // waits behind a commit or a final solve, and nothing waits behind it (docs/DESIGN.md).
                v1::SessionHistory h = HistoryOf(*s);
                const PublishedProgress now = s->published();
                if (h.estimates_size() > 0 || !now.progress || now.progress->state() != v1::CALIBRATED)
                  return reply(std::move(h));
                ++in_flight_;  // finished before this server started (or by another): from storage
                requests_.Post([this, s, reply] {
                  reply(StoredHistory(s->id()));
                  --in_flight_;
                });
              });
}

Result<v1::SessionHistory> SessionManager::StoredHistory(const std::string& id) {
  auto stored = storage_.GetCalibrationOfSession(id);
  if (!stored.ok())
    return StorageFailure(stored.status(), "session " + id + " is calibrated but its calibration", "");
  v1::SessionHistory h;
  v1::Calibration c;
  if (!c.ParseFromString(stored->calibration)) {
    h.set_note("the stored history could not be read (the database may be damaged)");
  } else if (c.has_history()) {
    h = c.history();
  } else {
    h.set_note(fmt::format("calibrated before histories were kept (version {} of unit {})", stored->version,
                           stored->serial));
  }
  h.set_session_id(id);
  return h;
}

}  // namespace astrocal::server
