// Who feeds a session (issue 24, item 7): one strategy for a server alone on its database (SQLite, or any
// storage that is not shared), one for servers that share a PostgreSQL, each holding its sessions by a lease
// (postgres_storage.h). The session layer asks the strategy, never the storage's kind; chosen once, when the
// session layer is made (`Ownership::For`).
#pragma once

#include <memory>

#include "astrocal/core/status.h"
#include "storage.h"

namespace astrocal::server {

class Ownership {
 public:
  virtual ~Ownership() = default;
  static std::unique_ptr<Ownership> For(Storage& storage);

  // Whether a session as read from the storage is this server's to feed (alone: always; shared: only once
  // it has claimed it).
  virtual bool HeldWhenRead() const = 0;
  // At start, an OPEN session as stored: the record this server replays and feeds (claimed, when shared), or
  // why not (HELD_ELSEWHERE: another server lives and holds it; it is shown as stored).
  virtual Result<SessionRecord> TakeAtStart(const SessionRecord& stored) = 0;
  // Whether the sessions kept for repair are tried again at start (alone only: on a shared database another
  // server may hold them, or be trying them).
  virtual bool RetriesRepairsAtStart() const = 0;
  // Whether an OPEN session this server does not hold may be fed by another one meanwhile (its reads then go
  // to the storage, not to what this server last saw).
  virtual bool OthersMayFeed() const = 0;
  // Whether the background's ownership rounds run (the sessions taken over by others, the orphans of servers
  // that are gone: SessionManager::DropTakenOver, AbandonOrphans).
  virtual bool HasRounds() const = 0;
};

}  // namespace astrocal::server
